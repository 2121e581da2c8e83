# Fine-tuning the pre-trained 'wholebody' network on the collaborative set (thesis Section 6.6) with
# the best hyper-parameters of thesis Table 6.5: lr 0.1, step [], momentum 0.9, batch 24,
# learnable blocks l7, l8, l9, l10 (+ the new 18-class fc), 100 epochs; the best-validation
# epoch is kept (best.ckpt; the thesis's best epoch was 7).
#   python -m experiments.finetune experiments/configs/finetune_wholebody.yaml --run-dir runs/finetune_wholebody
data:
  path: data/hrc_wholebody.h5
  split: subjects
  train_subset: train
  val_subset: val
  batch_size: 24
  val_batch_size: 64
epochs: 100
seed: 1
optim:
  lr: 0.1
  momentum: 0.9
  nesterov: true
  steps: []
transfer:
  checkpoint: runs/pretrain_wholebody/best.ckpt
  learnable: [l7, l8, l9, l10, fc]
  frozen_bn: freeze
  new_classifier: true
