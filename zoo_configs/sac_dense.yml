# SAC-D (the paper's third baseline): SAC with the dense distance reward of Wang et al.
# Train:  sb3-cher train --algo sac --env SpaceRobotDualArmDense-v0 --conf-file zoo_configs/sac_dense.yml --seed 0
#
# Same network, budget, update ratio and batch as CHER-P (zoo_configs/cher.yml): 4 fully connected
# layers of 256 (ReLU; SAC squashes its Gaussian with tanh), 3e5 env steps, 2 episodes then 40
# gradient steps, batch 256; entropy coefficient learned (SB3's 'auto').
SpaceRobotDualArmDense-v0:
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
  ent_coef: 'auto'
  policy_kwargs: "dict(net_arch=[256, 256, 256])"

ConstrainedPointGoal-v0:
  n_timesteps: !!float 2e4
  policy: 'MultiInputPolicy'
  env_kwargs:
    reward_type: 'dense'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost'))"
  learning_starts: 500
  batch_size: 256
  train_freq: [1, 'episode']
  gradient_steps: 10
  policy_kwargs: "dict(net_arch=[64, 64])"
