data:
  path: results/partial_nw_ucla/data/gap_filling_kinect_v1.h5
  split: xview_val
  train_subset: train
  val_subset: val
  batch_size: 16
  val_batch_size: 64
  drop_last: true
  prefetch: 2
  stream: joint
  validity_channel: false
epochs: 65
seed: 1
optim:
  lr: 0.1
  momentum: 0.9
  nesterov: true
  weight_decay:
    '*Linear_weight': 0.001
    '*Feature_Mask': 0.0
  default_weight_decay: 0.0001
  steps:
  - 30
  - 50
  gamma: 0.1
  warmup_epochs: 0
model:
  shift_gradient: reference
augment:
  enabled: false
  rotation_deg: 0.0
  scale:
  - 1.0
  - 1.0
  crop:
  - 1.0
  - 1.0
  vertical_axis: 2
  missing_joints: 0.0
transfer: null
parallel:
  devices: 0
  distributed: false
  coordinator_address: null
  num_processes: null
  process_id: null
progress: false
