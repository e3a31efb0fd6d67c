# Baseline: SB3's TD3 + HerReplayBuffer with rl-baselines3-zoo's usual HER settings (its Fetch/Panda
# entries: future strategy with 4 goals, buffer 1e6, batch 256, gamma 0.95, lr 1e-3, tau 0.05,
# 1000 learning starts, one gradient step per env step, VecNormalize on observations) and the paper's
# network (3 hidden layers of 256 = 4 fully connected layers). Used by benchmarks/time_to_solve.py.
SpaceRobotDualArm-v0:
  n_timesteps: !!float 3e5
  policy: 'MultiInputPolicy'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost', 'e1', 'e2'))"
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.95
  learning_rate: !!float 1e-3
  tau: 0.05
  learning_starts: 1000
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256, 256])"
