# A small pre-training world for the quick reproduction preset: the 50 classes of synth_pretrain.yaml,
# 10 subjects, 4 takes per class x 3 cameras = 600 recordings. Writes the same file name as the full
# config (pretrain_wholebody.h5) so the rest of the pipeline is unchanged: use --out to keep both.
#   python -m data_tools.synthesize data_tools/configs/synth_pretrain_quick.yaml
world: pretrain
seed: 0
subjects: 10
left_handed: []
left_handed_fraction: 0.1
takes_per_class: 4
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
