# Head-only training of the pooled-feature class head (zoo_configs/pose_estimator_head_pooled.yml) on a
# pool between the shipped head's and zoo_configs/pose_estimator_head_partial.yml's: 49,152 pairs, a third
# LiDAR-like partial views (16,384; 8,192 in the shipped head's pool, 32,768 in the half-partial one) and
# two thirds full-surface pairs (32,768, as in both), and 20,000 steps. The half-partial pool gained 10.5
# points on partial views but ended 0.02 points below the 93.3 % goal on full-surface pairs
# (sb3_cher/pretrained/pose_estimator.md). Every other part of
# sb3_cher/pretrained/pose_estimator.pt stays frozen, so its rotation outputs stay bitwise what they
# were (the run checks that before it writes the weights). Trained by
#   python -m sb3_cher.perception.train --config zoo_configs/pose_estimator_head_third.yml --seed 1 \
#       --output runs/pose_head_third
# Keys are sb3_cher.perception.train.TrainConfig fields.
init_weights: pretrained
trainable: [classifier]
init_exclude: [classifier]
# The head's input of 49,152 pairs drawn and encoded once (the frozen network makes it a fixed function of the pair);
# each step draws its batch from this pool.
head_pool_pairs: 49152
views: partial
# Two thirds full-surface pairs (the paper's setting; as many as the 80/20 pool of 40,960 had), a third
# LiDAR-like partial views: the 80/20 pool gave 93.8 / 69.0 % on full-surface pairs / partial views, the
# half-partial pool 93.3 / 79.5 %.
partial_fraction: 0.3333333333333333
view:
  distance: 4.0
  grid: 28
steps: 20000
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
  classifier_input: pooled      # the head reads max + mean pooled global features, not P_c
