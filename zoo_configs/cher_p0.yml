# CHER-P with lambda_p = 0 (Table 1): the cost critic is learned but does not act on the actor.
# Train:  sb3-cher train --algo cher --env SpaceRobotDualArm-v0 --conf-file zoo_configs/cher_p0.yml --seed 0
#
# Every other setting is CHER-P's (zoo_configs/cher.yml, lambda_p = 0.5, including its threshold
# curriculum), so the constrained rows of Table 1 differ only in how the cost enters
# (tests/test_experiments.py checks that they stay in step with cher.yml).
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
  penalty_coef: 0.0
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

# The fast constrained goal env shipped for tests and quick experiments.
ConstrainedPointGoal-v0:
  n_timesteps: !!float 3e4
  policy: 'MultiInputPolicy'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost'))"
  learning_starts: 500
  batch_size: 256
  train_freq: [1, 'episode']
  gradient_steps: 10
  cost_method: 'penalty'
  penalty_coef: 0.0
  policy_kwargs: "dict(net_arch=[64, 64], share_cost_trunk=False)"
