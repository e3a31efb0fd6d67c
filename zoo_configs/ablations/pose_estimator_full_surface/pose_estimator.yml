# The full-surface PointNet relative-rotation estimator (Module II) shipped until 2026-12-15 as
# pose_estimator.pt and kept as sb3_cher/pretrained/pose_estimator_full_surface.pt: the initial network
# that zoo_configs/pose_estimator.yml fine-tunes on partial views. Encoder 64-128-256 and latent 256-256
# (instead of the 64-128-512 and 512-256 of ablations/pose_estimator_wide), every frame sampling the whole
# surface (the paper's idealised setting), no alignment iterations. Trained by
#   python -m sb3_cher.perception.train \
#     --config zoo_configs/ablations/pose_estimator_full_surface/pose_estimator.yml --seed 0 --output runs/pose
# (the weights were trained from this file under its first name, zoo_configs/pose_estimator_small.yml,
# then zoo_configs/pose_estimator.yml; record: sb3_cher/pretrained/pose_estimator_full_surface.md).
# Keys are sb3_cher.perception.train.TrainConfig fields.
steps: 3000
batch_size: 32
learning_rate: 0.001
final_learning_rate: 0.00001
classification_weight: 0.1
num_points: 128
noise_std: [0.0, 0.02]          # point noise per pair, in object RMS radii
# Half the pairs in the tracking regime (0.5-2.5 rad/s at dt = 0.05 s is 1.4-7.2 deg per frame).
rotation_weights: [0.5, 0.25, 0.25]
rotation_max_deg: [12.0, 60.0, 180.0]   # 180 = uniform over SO(3)
n_random_train: 100
n_random_test: 40
named_test: [bunny, mug, stone]
eval_pairs: 256
eval_every: 250
checkpoint_every: 250
log_every: 50
num_threads: 1
model:
  encoder_channels: [64, 128, 256]
  latent_dims: [256, 256]
  head_hidden: 128
  dropout: 0.3
  correspondence: true          # invariant soft-correspondence branch (false = the paper's branch only)
  neighbors: 12
  descriptor_channels: [32, 128, 64]
