# Baseline for benchmarks/time_to_solve.py: sb3-contrib's TQC + HerReplayBuffer with rl-baselines3-zoo's
# own settings for its reach task (rl_zoo3/hyperparams/tqc.yml, PandaReach-v1, copied as they are: one
# gradient step per env step, batch 256, gamma 0.95, lr 1e-3, 1000 learning starts, VecNormalize, HER
# 'future' with 4 goals, 2 hidden layers of 64 and one critic).
SpaceRobotDualArm-v0:
  n_timesteps: !!float 3e5
  policy: 'MultiInputPolicy'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost', 'e1', 'e2'))"
  buffer_size: 1000000
  ent_coef: 'auto'
  batch_size: 256
  gamma: 0.95
  learning_rate: 0.001
  learning_starts: 1000
  normalize: True
  replay_buffer_class: HerReplayBuffer
  replay_buffer_kwargs: "dict(goal_selection_strategy='future', n_sampled_goal=4)"
  policy_kwargs: "dict(net_arch=[64, 64], n_critics=1)"
