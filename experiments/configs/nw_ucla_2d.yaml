# NW-UCLA cross-view, the joint stream of 2D keypoints (channels xy): the recipe of nw_ucla_joint.yaml
# unchanged but for the data, for the 2D-vs-3D table. The model's in_channels come from the dataset
# (C = 2 here). No augmentation, as in the 3D joint recipe (the rotation augmentation is 3D only).
# Input: data/nw_ucla_2d.h5 (python -m data_tools.build data_tools/configs/nw_ucla_2d.yaml), T = 52.
#   python -m experiments.pretrain experiments/configs/nw_ucla_2d.yaml --run-dir runs/nw_ucla_2d
#   python -m experiments.evaluate runs/nw_ucla_2d/best.ckpt data/nw_ucla_2d.h5 --split xview_val --subset test \
#       --out results/nw_ucla_2d/test
#   python -m experiments.evaluate runs/nw_ucla_2d/best.ckpt data/nw_ucla_2d.h5 --split xview_val --subset val \
#       --out results/nw_ucla_2d/val
data:
  path: data/nw_ucla_2d.h5
  split: xview_val
  train_subset: train
  val_subset: val
  batch_size: 16
  val_batch_size: 64
  stream: joint
epochs: 65
seed: 1
optim:
  lr: 0.1
  momentum: 0.9
  nesterov: true
  steps: [30, 50]
