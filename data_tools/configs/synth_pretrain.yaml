# The synthetic pre-training world: 50 NTU-like everyday single-person actions, 20 subjects (about
# one in ten left-handed), 14 takes per class each seen by three cameras at -45 / 0 / +45 degrees
# (camera 1 on the subject's left, as NTU's, sees the left hand best; camera 3 the right) =
# 2100 recordings of 32-48 frames at 10 FPS. Sized so that pre-training one network on 2 CPU cores
# takes minutes. Splits xsub / xview / thesis / thesis_left come from subject and camera ids.
#   python -m data_tools.synthesize data_tools/configs/synth_pretrain.yaml   # -> data/synthetic/pretrain_wholebody.h5
world: pretrain
seed: 0
subjects: 20
left_handed: []
left_handed_fraction: 0.1
takes_per_class: 14
camera:
  distance: [2.5, 3.5]
  height: [0.9, 1.5]
  views_deg: [-45.0, 0.0, 45.0]
  azimuth_jitter_deg: 5.0
  fps: 10.0
  duration: [3.2, 4.8]
missing:
  one_hand_poor: 0.3
  both_hands_poor: 0.03
  right_poor_share: 0.5
  view_bias: 1.5
