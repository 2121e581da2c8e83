# Pre-training the 'hands' network from scratch (thesis Section 6.5) with the original Shift-GCN
# recipe (reference section 6): SGD lr 0.1, momentum 0.9, nesterov, per-name weight decay,
# lr x0.1 at epochs 60/80/100, 140 epochs, batch 64, evaluation after every epoch.
# Split `thesis`: the thesis's merged pre-training split ("train" / "test").
#   python -m experiments.pretrain experiments/configs/pretrain_hands.yaml --run-dir runs/pretrain_hands
data:
  path: data/pretrain_hands.h5
  split: thesis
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
