# light with depth as a 4th input channel (issue 19, experiment 1 of notes/s13/plan19.md), fine-tuned
# from the shipped light model on the five sets it was trained on (models/README.md):
#   harvest train light-depth --init models/detector_light.pt \
#       --data data/train-a data/train-b data/train-c data/train-d data/train-e --out runs/light-depth --half-weights
# Every image needs its aligned depth (harvest synth writes it; a CVAT export has none: refused).
# The depth channel is (d - 0.6 m) / 0.3 m clipped to [-2, 4], -3 where there is no depth (and in the batch padding)
# (perception/detector/depth_input.py). --init widens the shipped stem convolution to 4 inputs:
# its RGB weights as shipped, the depth weights at 0, so the run starts as the shipped model
# (same outputs) and only training gives depth a say.
# The model is light's but for input_channels and trainable_stem, so every shipped tensor fits.
# Stages 1-3 stay frozen as in light; the stem trains (trainable_stem), since the depth weights
# live only there. Their gradient needs the backward pass through stages 1-3 at strides 2-8 (input
# gradients only, their weights stay frozen), so an iteration costs more than light's: not
# measured yet (the plan's 2.4 s/it is light's own figure).
# The schedule: a new run from converged weights, so a short warm-up (50) and a small lr: 0.002, twice
# what light-hard ended at (0.001), for the new depth weights to move, x0.1 at 1500, 2000 iterations
# of batch 4 (about 1.3 h at 2.4 s/it, more with the stem's backward), a checkpoint every 50
# (resumable across sessions). Hard negatives as in light-hard (train.negative_images).
# The batch norm stays frozen (--init freezes it): the statistics of the shipped weights.
name: light-depth
model:
  backbone: efficientnet_lite0
  pretrained_backbone: wheel  # (without --init: ImageNet RGB weights, the depth weights at 0)
  trainable_backbone_layers: 4  # stages 4-7 train, as in light; stages 1-3 stay frozen
  trainable_stem: true  # ... but the stem trains: the depth channel's weights start at 0 and learn only here
  input_channels: 4  # RGB + aligned depth
  fpn_channels: 128
  anchor_sizes: [[32], [64], [128], [256]]
  aspect_ratios: [1.0, 2.0, 4.0]
  min_size: 360
  max_size: 640
  rpn_pre_nms_top_n_train: 600
  rpn_pre_nms_top_n_test: 300
  rpn_post_nms_top_n_train: 300
  rpn_post_nms_top_n_test: 100
  rpn_batch_size_per_image: 128
  box_batch_size_per_image: 128
  box_head_dim: 256
  keypoint_head_layers: [128, 128, 128, 128]
  box_score_thresh: 0.05
  box_detections_per_img: 30
augment:  # colour changes touch RGB only; the flip mirrors the depth too
  brightness: [0.8, 1.5]
  contrast: [0.6, 1.3]
  saturation: [0.8, 1.4]
  lighting_std: 0.7
  hflip: 0.5
train:
  batch_size: 4
  iterations: 2000
  lr: 0.002
  lr_steps: [1500]
  gamma: 0.1
  warmup_iterations: 50
  clip_grad_norm: 10.0
  checkpoint_every: 50
  log_every: 10
  seed: 0
  num_workers: 1
  threads: 2
  negative_images: true
inference:
  keep: most_confident
  score_threshold: 0.5
  depth_range_m: [0.3, 0.9]
  flip_test: true  # the mirrored pass mirrors the depth channel too
