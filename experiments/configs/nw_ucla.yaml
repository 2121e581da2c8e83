# NW-UCLA cross-view (train views 1, 2; test view 3) with the original Shift-GCN recipe adapted to
# a 1,020-sequence set: SGD lr 0.1, momentum 0.9, nesterov, per-name weight decay, batch 16 (as
# CTR-GCN's NW-UCLA config), 65 epochs with lr x0.1 at 30 and 50 (the original's 140-epoch schedule
# scaled to the shorter run), evaluation on view 3 after every epoch. Input: data/nw_ucla.h5
# (python -m data_tools.build data_tools/configs/nw_ucla.yaml), T = 52, kinect_v1 layout (V = 20).
#   python -m experiments.pretrain experiments/configs/nw_ucla.yaml --run-dir runs/nw_ucla
data:
  path: data/nw_ucla.h5
  split: xview
  train_subset: train
  val_subset: test
  batch_size: 16
  val_batch_size: 64
epochs: 65
seed: 1
optim:
  lr: 0.1
  momentum: 0.9
  nesterov: true
  steps: [30, 50]
