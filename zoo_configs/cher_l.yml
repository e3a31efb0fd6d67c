# CHER-L (Lagrangian, Eqs. 13-15, Table 1): a learned multiplier on the episodic cost budget.
# cost_limit 18 per episode: the model-based JacobianController's measured mean episodic cost
# (18.3 +- 6.3 over 1000 episodes, benchmarks/results/reachability.md), i.e. the constraint asks the
# policy to disturb the base no more than the model-based reference does. The multiplier follows
# the episodic cost (CHER's default, docs/algorithms/cher.md) with CHER's default step 0.01.
# ConstrainedPointGoal-v0: a budget of 1 step inside the costly disc per episode.
# Train:  sb3-cher train --algo cher --env SpaceRobotDualArm-v0 --conf-file zoo_configs/cher_l.yml --seed 0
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
  cost_method: 'lagrangian'
  cost_limit: 18.0
  policy_kwargs: "dict(net_arch=[256, 256, 256], share_cost_trunk=False)"
  # pinned with the other Table 1 configs (the Lagrangian and cost_method 'none' ignore it)
  penalty_ramp_success: null
  # OpenAI HER's action L2 penalty, with which these results were trained; CHER's default is 0 since
  # 2026-12-24 (measured on the constrained goal envs, docs/algorithms/cher.md)
  action_l2: 1.0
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
  cost_method: 'lagrangian'
  cost_limit: 1.0
  policy_kwargs: "dict(net_arch=[64, 64], share_cost_trunk=False)"
