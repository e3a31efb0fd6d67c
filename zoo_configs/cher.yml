# CHER hyperparameters in rl-baselines3-zoo's format, keyed by env ID.
# Train:  sb3-cher train --algo cher --env SpaceRobotDualArm-v0 --conf-file zoo_configs/cher.yml --seed 0
#
# SpaceRobotDualArm-v0 is CHER-P (penalty, lambda_p = 0.5), the paper's best variant.
# Choices and why (measurements in docs/guides/training.md):
# - 2 episodes then 40 gradient steps (0.2 updates per env step), batch 256: training time is bound by
#   gradient steps on this CPU, and OpenAI HER's ratio learns reaching with few updates.
# - distance_threshold 0.02 m for training (the reward's U_e of Eq. 7): a sparse reward at 0.05 m gives
#   no reason to get closer than ~0.03 m (FACTS.md section 7); success is still reported at 0.05 m by
#   evaluating with --eval-env-kwargs distance_threshold:0.05 and by `sb3-cher eval`.
SpaceRobotDualArm-v0:
  n_timesteps: !!float 3e5
  policy: 'MultiInputPolicy'
  env_kwargs:
    distance_threshold: 0.02
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost', 'e1', 'e2'))"
  buffer_size: 1000000
  learning_starts: 2000
  batch_size: 256
  learning_rate: !!float 1e-3
  gamma: 0.98
  tau: 0.05
  train_freq: [2, 'episode']
  gradient_steps: 40
  mode: 'td3'
  cost_method: 'penalty'
  penalty_coef: 0.5
  policy_kwargs: "dict(net_arch=[256, 256, 256])"

# The fast constrained goal env shipped for tests and quick experiments.
ConstrainedPointGoal-v0:
  n_timesteps: !!float 2e4
  policy: 'MultiInputPolicy'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost'))"
  learning_starts: 500
  batch_size: 256
  train_freq: [1, 'episode']
  gradient_steps: 10
  cost_method: 'penalty'
  penalty_coef: 0.5
  policy_kwargs: "dict(net_arch=[64, 64])"
