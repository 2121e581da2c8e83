# NW-UCLA (Kinect v1, 20 joints, 1,484 sequences) -> one dataset in the kinect_v1 layout with the
# standard cross-view split `xview`: views 1 and 2 train (1,020), view 3 tests (464), and `xview_val`:
# the same, with a seeded tenth of the training samples held out as `val` (918 train, 102 val), for
# model selection and fusion weights that never look at the test view.
# The protocol keeps every sequence, including the single-frame ones: min_complete_frames 1.
# T = 52 is the window CTR-GCN uses for NW-UCLA (and divisible by 4, as Shift-GCN needs).
# The body frame is taken from the first frame (origin and axes), so walking, turning and sitting
# down keep their global motion, as in the original pre-normalisation.
#   python -m data_tools.build data_tools/configs/nw_ucla.yaml
#   python -m data_tools.build data_tools/configs/nw_ucla.yaml --set source.path=/elsewhere/all_sqe
source:
  format: nw_ucla
  path: ../shared/data/nw_ucla/all_sqe
output: data/nw_ucla.h5
groups: [kinect_v1]
preprocess:
  num_frames: 52
  min_complete_frames: 1
  normalize: body_frame
  reference: first_frame
splits:
  xview:
    kind: cross_view
    train_cameras: [1, 2]
  xview_val:
    kind: cross_view
    train_cameras: [1, 2]
    val_fraction: 0.1
    val_seed: 0
