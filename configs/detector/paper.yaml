# Ci et al.'s detector: Keypoint R-CNN, ResNet50-FPN, SGD lr 0.005 with a x0.1 step,
# batch 8, 30k iterations, the paper's augmentations. The paper removes the 32 and 512 px
# anchors; torchvision's FPN has five levels, so every level gets the sizes 64, 128, 256
# (9 anchors per location with three aspect ratios, a new RPN head).
# The paper starts from COCO weights, which cannot be downloaded here: set
# pretrained_backbone to a local ImageNet/COCO ResNet50 file if you have one.
name: paper
model:
  backbone: resnet50
  pretrained_backbone: null
  trainable_backbone_layers: 5
  fpn_channels: 256
  anchor_sizes: [[64, 128, 256], [64, 128, 256], [64, 128, 256], [64, 128, 256], [64, 128, 256]]
  aspect_ratios: [0.5, 1.0, 2.0]
  min_size: 800
  max_size: 1333
  box_head_dim: 1024
  keypoint_head_layers: [512, 512, 512, 512, 512, 512, 512, 512]
  box_detections_per_img: 100
augment:
  brightness: [0.8, 1.5]
  contrast: [0.6, 1.3]
  saturation: [0.8, 1.4]
  lighting_std: 0.7
  hflip: 0.5
train:
  batch_size: 8
  iterations: 30000
  lr: 0.005
  lr_steps: [20000]
  gamma: 0.1
  warmup_iterations: 500
  checkpoint_every: 1000
  seed: 0
inference:
  keep: most_confident
  score_threshold: 0.5
  depth_range_m: [0.3, 0.9]  # with depth: keep nodes whose N is 0.3-0.9 m away (the paper worked at 50-80 cm; section 4.2: ignore the rows behind)
