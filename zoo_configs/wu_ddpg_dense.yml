# Wu's method (Wu et al. 2020, the paper's first baseline): DDPG with a dense distance reward.
# Train:  sb3-cher train --algo ddpg --env SpaceRobotDualArmDense-v0 --conf-file zoo_configs/wu_ddpg_dense.yml --seed 0
#
# Same network, budget, update ratio and batch as CHER-P (zoo_configs/cher.yml) so the rows of Table 1
# differ by the learning method only: the paper's 4 fully connected layers of 256 (3 hidden + output,
# ReLU, tanh actor output), 3e5 env steps, 2 episodes then 40 gradient steps, batch 256,
# Gaussian exploration noise of std 0.2. No hindsight relabelling; reward -(e1 + e2) every step.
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
  noise_type: 'normal'
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[256, 256, 256])"

# The fast 2-D goal env (tests, --quick): its dense reward is selected by env_kwargs.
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
  noise_type: 'normal'
  noise_std: 0.2
  policy_kwargs: "dict(net_arch=[64, 64])"
