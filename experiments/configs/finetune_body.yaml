# Fine-tuning the pre-trained 'body' network on the collaborative set (thesis Section 6.6) with
# the best hyper-parameters of thesis Table 6.5: lr 0.1, step [30], momentum 0.9, batch 12,
# learnable blocks l9, l10 (+ the new 18-class fc), 100 epochs; the best-validation
# epoch is kept (best.ckpt; the thesis's best epoch was 47).
#   python -m experiments.finetune experiments/configs/finetune_body.yaml --run-dir runs/finetune_body
data:
  path: data/hrc_body.h5
  split: subjects
  train_subset: train
  val_subset: val
  batch_size: 12
  val_batch_size: 64
epochs: 100
seed: 1
optim:
  lr: 0.1
  momentum: 0.9
  nesterov: true
  steps: [30]
transfer:
  checkpoint: runs/pretrain_body/best.ckpt
  learnable: [l9, l10, fc]
  frozen_bn: freeze
  new_classifier: true
