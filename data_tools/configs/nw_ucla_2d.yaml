# NW-UCLA as 2D keypoints: the 3D skeletons of data_tools/configs/nw_ucla.yaml projected to the pixels a
# camera at the Kinect would see, for the 2D-vs-3D comparison (the NW-UCLA skeleton set carries no real 2D).
# Projection: pinhole (u = cx + fx x / z, v = cy - fy y / z; Kinect camera space has y up), not
# orthographic: a pinhole is what the RGB image an OpenPose/HRNet user runs a detector on is, so nearer
# body parts look larger as in real 2D data (z is 2-3.5 m here, enough for that to matter). The
# intrinsics are the nominal Kinect v1 colour camera (640 x 480, f = 525 px), not a calibration: the
# per-frame 2D body frame divides the scale out again, so only the perspective shape depends on them.
# The result has channels xy; normalize: body_frame is the 2D body frame (neck origin, pelvis->neck on
# +y, spine length 1; see docs/data.md), taken from the first frame as in the 3D config.
# Everything else (T = 52, splits xview and xview_val, every sequence kept) is as in nw_ucla.yaml.
#   python -m data_tools.build data_tools/configs/nw_ucla_2d.yaml
source:
  format: nw_ucla
  path: ../shared/data/nw_ucla/all_sqe
output: data/nw_ucla_2d.h5
groups: [kinect_v1]
project:
  intrinsics: [319.5, 239.5, 525.0, 525.0]
  y_up: true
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
