# The synthetic IAS-Lab-like collaborative set (540 raw wholebody sequences) -> the five joint-group
# datasets of the thesis (Section 6.6.1): complete frames only, >= 3 of them, resampled to 32 frames,
# in the body frame. Subjects 1-5 train, subject 6 validates (split `subjects`).
#   python -m data_tools.synthesize data_tools/configs/synth_hrc.yaml   # writes the raw file
#   python -m data_tools.build data_tools/configs/hrc_groups.yaml
source:
  path: data/synthetic/hrc_wholebody.h5
output: data/hrc_{group}.h5
groups: [wholebody, body, hands, left_hand, right_hand]
preprocess:
  num_frames: 32
  min_complete_frames: 3
  normalize: body_frame
  reference: per_frame
  resample_over: time
splits:
  subjects:
    kind: leave_subjects_out
    train_subjects: [1, 2, 3, 4, 5]
    val_subjects: [6]
