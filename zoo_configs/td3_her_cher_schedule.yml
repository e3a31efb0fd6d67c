# Baseline for benchmarks/time_to_solve.py: SB3's TD3 + HerReplayBuffer with CHER-P's update schedule and
# sizes (zoo_configs/cher.yml's SpaceRobotDualArm-v0 entry: 40 gradient steps every 2 episodes, batch 256,
# the paper's network of 3 hidden layers of 256, gamma 0.98, lr 1e-3, tau 0.05, 2000 learning starts, HER
# 'future' with 4 goals), VecNormalize on the observations (rl-zoo's way) and CHER's Gaussian exploration
# noise (std 0.2). What it lacks of CHER-P: the random actions, the action L2 penalty, the cost critic, the
# threshold curriculum and CHER's own normaliser (the ingredients the benchmark's ablation measures).
SpaceRobotDualArm-v0:
  n_timesteps: !!float 3e5
  policy: 'MultiInputPolicy'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost', 'e1', 'e2'))"
  buffer_size: 1000000
  learning_starts: 2000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.98
  tau: 0.05
  train_freq: [2, 'episode']
  gradient_steps: 40
  noise_type: 'normal'
  noise_std: 0.2
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256, 256])"
