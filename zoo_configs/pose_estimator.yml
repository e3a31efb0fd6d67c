# The shipped relative-rotation network (Module II): the siamese PointNet with the invariant
# soft-correspondence branch plus 4 learned alignment iterations (soft matching on descriptors and the
# current pose, with a slack for points the other view does not show; sb3_cher.perception.pointnet
# refine_alignment), trained on LiDAR-like partial views (sb3_cher.perception.views) mixed with
# full-surface pairs. Initialised from the full-surface network of
# zoo_configs/ablations/pose_estimator_full_surface (shipped as pose_estimator_full_surface.pt), whose
# encoder and descriptors it fine-tunes. Trained by
#   python -m sb3_cher.perception.train --config zoo_configs/pose_estimator.yml --seed 0 --output runs/pose
# Keys are sb3_cher.perception.train.TrainConfig fields.
steps: 3000
batch_size: 32
learning_rate: 0.0005
final_learning_rate: 0.00001
classification_weight: 0.1
num_points: 128
noise_std: [0.0, 0.02]          # range noise per pair, in object RMS radii
# Half the pairs in the tracking regime (0.5-3 rad/s at dt = 0.05 s is 1.4-8.6 deg per frame).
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
views: partial
partial_fraction: 0.75
view:
  distance: 4.0                 # sensor distance in bounding-sphere radii
  grid: 28                      # 28 x 28 rays over the object's bounding cone
init_weights: "pretrained:pose_estimator_full_surface.pt"
refine_loss_starts: 2
first_loss_weight: 0.5
model:
  encoder_channels: [64, 128, 256]
  latent_dims: [256, 256]
  head_hidden: 128
  dropout: 0.3
  correspondence: true          # invariant soft-correspondence branch (false = the paper's branch only)
  neighbors: 12
  descriptor_channels: [32, 128, 64]
  refine_iterations: 4
  refine_hypotheses: 3
