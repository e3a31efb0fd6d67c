# Stage 2 of the shipped CHER-P policy: continue training the stage-1 model (zoo_configs/cher.yml) from
# random initial joint configurations, so the policy is robust to the start state (the paper's
# Section 6.2 robustness test). Same hyperparameters as stage 1; the curriculum stays at its final
# 0.015 m. Resume with rl_zoo3's --trained-agent (it also loads the stage-1 replay buffer):
#   sb3-cher train --algo cher --env SpaceRobotDualArm-v0 --conf-file zoo_configs/cher_random_start.yml \
#       --trained-agent logs/cher/SpaceRobotDualArm-v0_1/SpaceRobotDualArm-v0.zip --seed 1
SpaceRobotDualArm-v0:
  n_timesteps: !!float 1e5
  policy: 'MultiInputPolicy'
  env_kwargs:
    random_start: True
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
        initial: 0.015
        final: 0.015
        factor: 0.8
        success_rate: 0.8
        window: 50

