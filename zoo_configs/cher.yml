# CHER hyperparameters in rl-baselines3-zoo's format, keyed by env ID.
# Train:  sb3-cher train --algo cher --env SpaceRobotDualArm-v0 --conf-file zoo_configs/cher.yml --seed 0
#
# SpaceRobotDualArm-v0 is CHER-P (penalty, lambda_p = 0.5), the paper's best variant.
# Choices and why (measurements in docs/guides/training.md):
# - 2 episodes then 40 gradient steps (0.2 updates per env step), batch 256: training time is bound by
#   gradient steps on this CPU, and OpenAI HER's ratio learns reaching with few updates.
# - A threshold curriculum (sb3_cher.training.ThresholdCurriculumCallback): the reward's U_e of Eq. 7
#   starts at the paper's 0.05 m and tightens by x0.8 each time 80 % of the last 50 training episodes
#   succeed, down to 0.015 m. A sparse reward at 0.05 m gives no reason to get closer than ~0.03 m
#   (measured on a prototype of this env, docs/envs/space_robot_dual_arm.md); starting tight is a sparser signal. Evaluation (EvalCallback, `sb3-cher eval`)
#   uses the env's default 0.05 m success test, as the paper reports.
# - share_cost_trunk=False: the paper's separate cost network (Table 1, Fig. 3 and the shipped cher-p
#   use it). CHER's default, cost heads on the reward trunks, is cheaper per update and learned as well
#   on this task (docs/algorithms/cher.md); pinned here so these results keep their architecture.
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
  mode: 'td3'
  cost_method: 'penalty'
  penalty_coef: 0.5
  policy_kwargs: "dict(net_arch=[256, 256, 256], share_cost_trunk=False)"
  # the full lambda_p from the first update, as the paper and as these results (Table 1, the
  # shipped cher-p) were trained; CHER's default 0.5 ramps it in with the training success rate
  penalty_ramp_success: null
  # OpenAI HER's action L2 penalty, with which these results were trained; CHER's default is 0 since
  # 2026-12-24 (measured on the constrained goal envs, docs/algorithms/cher.md)
  action_l2: 1.0
  # a constant lambda_p from the first update, as these results were trained; CHER's default weighs the
  # cost by at least 1 for the first two thirds of training (docs/algorithms/cher.md)
  penalty_warm_start: null
  callback:
    - sb3_cher.training.ThresholdCurriculumCallback:
        initial: 0.05
        final: 0.015
        factor: 0.8
        success_rate: 0.8
        window: 50

# The fast constrained goal env shipped for tests and quick experiments. 30 000 steps: CHER's default
# penalty_warm_start trains at weight 1 for the first 20 000 of them, which the way round the disc
# needs (at 20 000 steps in all the warm start did not close CHER-P's cost gap, docs/algorithms/cher.md).
ConstrainedPointGoal-v0:
  n_timesteps: !!float 3e4
  policy: 'MultiInputPolicy'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost'))"
  learning_starts: 500
  batch_size: 256
  train_freq: [1, 'episode']
  gradient_steps: 10
  cost_method: 'penalty'
  penalty_coef: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], share_cost_trunk=False)"
