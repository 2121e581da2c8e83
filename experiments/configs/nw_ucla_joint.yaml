# NW-UCLA cross-view, the joint stream (the coordinates themselves).
# One of the four networks of the 4-stream Shift-GCN ensemble (experiments/configs/fusion_nw_ucla.yaml).
# The recipe of experiments/configs/nw_ucla.yaml (SGD lr 0.1, momentum 0.9, nesterov, per-name weight
# decay, batch 16 as CTR-GCN's NW-UCLA config, 65 epochs with lr x0.1 at 30 and 50), with one change that
# keeps it general: the network is validated, and best.ckpt chosen, on the split's held-out tenth of the
# training views (xview_val: val), never on the test view. No constant here was tuned on view 3.
# No augmentation: the CTR-GCN family's ranges were tried on the joint stream, gained 2 of the 102
# validation samples (within their noise) and underfit in 65 epochs; with 195 epochs they fit, and the
# held-out top-1 stayed where it was (docs/results.md).
# Input: data/nw_ucla.h5 (python -m data_tools.build data_tools/configs/nw_ucla.yaml), T = 52, kinect_v1.
#   python -m experiments.pretrain experiments/configs/nw_ucla_joint.yaml --run-dir runs/nw_ucla_joint
#   python -m experiments.evaluate runs/nw_ucla_joint/best.ckpt data/nw_ucla.h5 --split xview_val --subset test \
#       --out results/nw_ucla_joint/test
#   python -m experiments.evaluate runs/nw_ucla_joint/best.ckpt data/nw_ucla.h5 --split xview_val --subset val \
#       --out results/nw_ucla_joint/val
data:
  path: data/nw_ucla.h5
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
