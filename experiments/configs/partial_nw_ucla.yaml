# Partial skeletons on NW-UCLA with joints removed in the HRC world's missing patterns (docs/partial.md).
#   python -m data_tools.synthesize data_tools/configs/synth_hrc.yaml    # once: the patterns
#   python -m data_tools.build data_tools/configs/nw_ucla.yaml --set raw=true --set output=data/nw_ucla_raw.h5
#   python -m experiments.partial experiments/configs/partial_nw_ucla.yaml
# The corrupt step (data_tools.corrupt) writes `raw` from the clean NW-UCLA file first. One group
# (the Kinect body), so the methods decide with one network; the coverage-weighted fusion needs
# several groups and is not a row here.
corrupt:
  source: data/nw_ucla_raw.h5
  patterns: data/synthetic/hrc_wholebody.h5
  output: data/nw_ucla_hrc_missing.h5
  seed: 0
  joint_map:                    # Kinect joints named differently in the HRC world's wholebody layout
    hip_center: pelvis
    spine: pelvis
    shoulder_center: neck
    left_hand: left_hand_wrist  # the hand tracker's wrist: lost with the hand, as in a work cell
    right_hand: right_hand_wrist
    left_foot: left_ankle
    right_foot: right_ankle
raw: data/nw_ucla_hrc_missing.h5
groups: [kinect_v1]
combine: single
split: xview
train_split: xview_val          # the best epoch is picked on a held-out tenth of the training views
val_subset: val
splits:
  xview: {kind: cross_view, train_cameras: [1, 2]}
  xview_val: {kind: cross_view, train_cameras: [1, 2], val_fraction: 0.1, val_seed: 0}
train_subset: train
eval_subset: test
preprocess:                     # nw_ucla.yaml's, with the thesis's 3-frame rule for the discard baseline
  num_frames: 52
  min_complete_frames: 3
  normalize: body_frame
  reference: first_frame
train: experiments/configs/nw_ucla_joint.yaml
train_set: {progress: false}
streams: [joint]
methods:
  discard: {}
  gap_filling:
    gaps: {max_gap: 3, reattach_hands: false}
  mask_aware:
    gaps: {max_gap: 3, reattach_hands: false}
    partial: true
    validity_channel: true
    missing_joints: 0.5
    min_complete_frames: 1      # any usable frame, as nw_ucla.yaml (one test recording has a single frame)
baseline: discard
search: {enabled: true, step: 0.01, secondary_k: 3}
out_dir: results/partial_nw_ucla
title: "Partial skeletons on NW-UCLA with the HRC world's missing patterns (cross-view)"
