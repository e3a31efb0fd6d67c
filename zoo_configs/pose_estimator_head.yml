# Head-only training of a class head on P_c (class of the object, 109 training classes; the head of
# the file shipped 11:43-14:55 UTC 2026-12-15, since replaced by zoo_configs/pose_estimator_head_pooled.yml's):
# every other part of sb3_cher/pretrained/pose_estimator.pt is frozen (weights, batch-norm statistics,
# eval mode), so its rotation outputs stay bitwise what they were; the run checks
# that on its unseen evaluation set before it writes the weights. The head is learned anew
# (init_exclude), so starting from any file with this rotation path gives the same head for a seed.
# Trained by
#   python -m sb3_cher.perception.train --config zoo_configs/pose_estimator_head.yml --seed 1 \
#       --output runs/pose_head
# Keys are sb3_cher.perception.train.TrainConfig fields.
init_weights: pretrained
trainable: [classifier]
init_exclude: [classifier]
# P_c of 40,960 pairs drawn and encoded once (the frozen network makes it a fixed function of the pair);
# each step draws its batch from this pool.
head_pool_pairs: 40960
views: partial
# 80 % full-surface pairs (the paper's setting), 20 % LiDAR-like partial views: a head trained on
# full-surface pairs alone fell to about 21 % on partial views (59 % before).
partial_fraction: 0.2
view:
  distance: 4.0
  grid: 28
steps: 12000
batch_size: 128
learning_rate: 0.003
final_learning_rate: 0.00001
classification_weight: 1.0
label_smoothing: 0.0
num_points: 128
noise_std: [0.0, 0.02]
rotation_weights: [0.5, 0.25, 0.25]
rotation_max_deg: [12.0, 60.0, 180.0]
n_random_train: 100
n_random_test: 40
named_test: [bunny, mug, stone]
eval_pairs: 512
eval_every: 1000
checkpoint_every: 1000
log_every: 100
num_threads: 1
model:                          # the shipped architecture (zoo_configs/pose_estimator.yml)
  encoder_channels: [64, 128, 256]
  latent_dims: [256, 256]
  head_hidden: 128
  dropout: 0.1                  # the class head's only regulariser (0.3 in the shipped run)
  correspondence: true
  neighbors: 12
  descriptor_channels: [32, 128, 64]
  refine_iterations: 4
  refine_hypotheses: 3
