# Wang's method (Wang et al. 2022, "improved PPO" for multiple targets; the paper's second baseline).
# Train:  sb3-cher train --algo ppo --env SpaceRobotDualArmDense-v0 --conf-file zoo_configs/wang_ppo_dense.yml --seed 0
#
# The improvements over plain PPO that the paper's description supports, and only those:
# - a dense distance reward -(e1 + e2) (the paper: SAC-D "applied the similar reward function" of Wang);
# - desired joint velocities as actions, tracked by a velocity servo (the paper cites Wang for this
#   choice; it is the env's action space for every algorithm);
# - goals resampled every episode over the whole workspace (multi-target training: the env does it);
# - running observation normalisation (VecNormalize, observations only), the standard remedy for
#   inputs of mixed scale (angles, speeds, metres) in multi-target PPO.
# Same network as every row (4 fully connected layers of 256, ReLU, separate actor and critic) and the
# same budget of 3e5 env steps. PPO's Gaussian mean has no tanh (SB3 clips actions to [-1, 1]).
# The rest is SB3/rl-zoo's usual PPO for continuous control: 4 envs x 512 steps per update,
# 10 epochs of minibatch 256, GAE lambda 0.95, clip 0.2.
SpaceRobotDualArmDense-v0:
  n_timesteps: !!float 3e5
  policy: 'MultiInputPolicy'
  n_envs: 4
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost', 'e1', 'e2'))"
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256, 256], vf=[256, 256, 256]), activation_fn=nn.ReLU)"

ConstrainedPointGoal-v0:
  n_timesteps: !!float 2e4
  policy: 'MultiInputPolicy'
  n_envs: 4
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_kwargs:
    reward_type: 'dense'
  monitor_kwargs: "dict(info_keywords=('is_success', 'cost'))"
  n_steps: 128
  batch_size: 128
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.98
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.ReLU)"
