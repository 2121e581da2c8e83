# Pre-training the 'left_hand' network from scratch (thesis Section 6.5) with the original Shift-GCN
# recipe (reference section 6): SGD lr 0.1, momentum 0.9, nesterov, per-name weight decay,
# lr x0.1 at epochs 60/80/100, 140 epochs, batch 64, evaluation after every epoch.
# Split `thesis_left`: the thesis's merged pre-training split ("train" / "test").
# The left-hand variant of the merged split (camera 2 tests), thesis Section 6.5.
#   python -m experiments.pretrain experiments/configs/pretrain_left_hand.yaml --run-dir runs/pretrain_left_hand
data:
  path: data/pretrain_left_hand.h5
  split: thesis_left
  train_subset: train
  val_subset: test
  batch_size: 64
  val_batch_size: 64
epochs: 140
seed: 1
optim:
  lr: 0.1
  momentum: 0.9
  nesterov: true
  steps: [60, 80, 100]
