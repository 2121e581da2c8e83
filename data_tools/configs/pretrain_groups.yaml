# The synthetic pre-training world (50 single-person classes, raw wholebody) -> five joint-group
# datasets with the NTU-style splits: xsub (official NTU-60 training subjects), xview (cameras 2, 3
# train), thesis (merged: cameras 2, 3 + camera 1 of the xsub training subjects train, the rest of
# camera 1 tests) and thesis_left (the left-hand variant: camera 2 is the test camera).
#   python -m data_tools.build data_tools/configs/pretrain_groups.yaml
source:
  path: data/synthetic/pretrain_wholebody.h5
output: data/pretrain_{group}.h5
groups: [wholebody, body, hands, left_hand, right_hand]
preprocess:
  num_frames: 32
  min_complete_frames: 3
  normalize: body_frame
splits:
  xsub:
    kind: cross_subject
  xview:
    kind: cross_view
    train_cameras: [2, 3]
  thesis:
    kind: merged
    test_camera: 1
  thesis_left:
    kind: merged
    test_camera: 2
