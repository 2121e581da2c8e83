# NTU RGB+D 120 Kinect v2 skeletons -> the original Shift-GCN input: 25-joint `ntu` layout, 2 persons,
# the original pre-normalisation, and the official splits of NTU-120:
#   xsub: cross-subject, the 53 training subjects below (the official list, as in the original
#         Shift-GCN's data_gen/ntu120_gendata.py; `train_subjects: ntu120` names the same list);
#   xset: cross-setup, even setup ids train, odd ones test.
# The samples of the official missing-skeleton list are skipped. Unlike the original (300 zero/repeat-
# padded frames) every sample is resampled to num_frames.
# The path is the 6 real samples in ../shared; point it at the full set (both NTU-60 and NTU-120 files,
# S001-S032, in one folder):
#   python -m data_tools.build data_tools/configs/ntu120.yaml --set source.path=/data/nturgb+d_skeletons
source:
  format: ntu
  path: ../shared/data/ntu_rgbd_samples/skeletons
  options:
    layout: ntu
    max_persons: 2
    missing_list: ../shared/data/ntu_rgbd_samples/metadata/NTU_RGBD120_samples_with_missing_skeletons.txt
    label_map: ../shared/data/ntu_rgbd_samples/metadata/nturgbd_120_label_map.txt
    num_classes: 120
output: data/ntu120_{group}.h5
groups: [ntu]
preprocess:
  num_frames: 64
  min_complete_frames: 1
  normalize: ntu
splits:
  xsub:
    kind: cross_subject
    train_subjects: [1, 2, 4, 5, 8, 9, 13, 14, 15, 16, 17, 18, 19, 25, 27, 28, 31, 34, 35, 38, 45, 46, 47,
                     49, 50, 52, 53, 54, 55, 56, 57, 58, 59, 70, 74, 78, 80, 81, 82, 83, 84, 85, 86, 89, 91,
                     92, 93, 94, 95, 97, 98, 100, 103]
  xset:
    kind: cross_setup
