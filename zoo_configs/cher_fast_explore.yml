# The 15-minute recipe's third try (issue 14's moonshot; measured in docs/algorithms/cher.md, "A 15-minute
# recipe"): zoo_configs/cher_fast.yml with the exploration shrinking as the curriculum tightens (the
# random-action probability and the action noise times (threshold / 0.05 m)^0.5). Train:
#   sb3-cher train --algo cher --env SpaceRobotDualArm-v0 --conf-file zoo_configs/cher_fast_explore.yml --seed 0 \
#       --eval-freq 40000 --eval-episodes 20 --num-threads 1
SpaceRobotDualArm-v0:
  n_timesteps: !!float 1.6e5
  env_kwargs:
    random_start: True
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
        factor: 0.6
        success_rate: 0.7
        window: 30
        exploration_exponent: 0.5
