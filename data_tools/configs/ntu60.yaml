# NTU RGB+D 60 Kinect v2 skeletons -> the original Shift-GCN input: 25-joint `ntu` layout, 2 persons,
# the original pre-normalisation (spine-centred, hip-spine on z, shoulders on x), official xsub/xview.
# Unlike the original (300 zero/repeat-padded frames) every sample is resampled to num_frames.
# The path is the 6 real samples in ../shared; point it at the full set:
#   python -m data_tools.build data_tools/configs/ntu60.yaml --set source.path=/data/nturgb+d_skeletons
source:
  format: ntu
  path: ../shared/data/ntu_rgbd_samples/skeletons
  options:
    layout: ntu
    max_persons: 2
    missing_list: ../shared/data/ntu_rgbd_samples/metadata/NTU_RGBD_samples_with_missing_skeletons.txt
    label_map: ../shared/data/ntu_rgbd_samples/metadata/nturgbd_120_label_map.txt
    num_classes: 60
output: data/ntu60_{group}.h5
groups: [ntu]
preprocess:
  num_frames: 64
  min_complete_frames: 1
  normalize: ntu
splits:
  xsub:
    kind: cross_subject
  xview:
    kind: cross_view
    train_cameras: [2, 3]
