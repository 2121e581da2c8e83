# The thesis's pre-training set from the real NTU RGB+D 60 Kinect skeletons: the 50 single-person
# classes (mutual actions A051-A060 removed), the 15-joint `body` group in the thesis body frame,
# with the xsub/xview splits and the thesis's merged split (`thesis`) and left-hand variant.
# (The Kinect skeletons have no hands; the thesis re-estimated them with OpenPifPaf.)
#   python -m data_tools.build data_tools/configs/ntu60_single_person.yaml --set source.path=/data/nturgb+d_skeletons
source:
  format: ntu
  path: ../shared/data/ntu_rgbd_samples/skeletons
  options:
    layout: ntu
    max_persons: 1
    missing_list: ../shared/data/ntu_rgbd_samples/metadata/NTU_RGBD_samples_with_missing_skeletons.txt
    label_map: ../shared/data/ntu_rgbd_samples/metadata/nturgbd_120_label_map.txt
    num_classes: 60
output: data/ntu60sp_{group}.h5
groups: [body]
exclude_classes: [A051, A052, A053, A054, A055, A056, A057, A058, A059, A060]
preprocess:
  num_frames: 32
  min_complete_frames: 3
  normalize: body_frame
splits:
  xsub:
    kind: cross_subject
  xview:
    kind: cross_view
  thesis:
    kind: merged
    test_camera: 1
  thesis_left:
    kind: merged
    test_camera: 2
