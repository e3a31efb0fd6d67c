# Baseline for benchmarks/time_to_solve.py: sb3-contrib's TQC + HerReplayBuffer (rl-zoo's algorithm for the
# Panda and Fetch tasks) with CHER-P's update schedule and sizes (as zoo_configs/td3_her_cher_schedule.yml:
# 40 gradient steps every 2 episodes, batch 256, 3 hidden layers of 256, gamma 0.98, lr 1e-3, tau 0.05, 2000
# learning starts, HER 'future' with 4 goals) and VecNormalize on the observations; TQC's own exploration
# (its entropy term, ent_coef 'auto' as rl-zoo sets it) and 2 critics of 25 quantiles (sb3-contrib's default).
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
  ent_coef: 'auto'
  train_freq: [2, 'episode']
  gradient_steps: 40
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[256, 256, 256])"
