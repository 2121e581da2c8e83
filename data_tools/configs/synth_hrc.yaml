# The synthetic IAS-Lab-like collaborative set (thesis Section 6.2): 6 subjects (subject 3
# left-handed) x 5 repetitions x 18 actions = 540 raw wholebody recordings of ~32 frames at ~6.5 FPS,
# one RealSense-like camera ~2.5 m in front, placement varied per recording, OpenPose-like missing
# joints calibrated to Table 6.4 (valid: body ~all, left/right hand ~70 %, both hands ~43 %).
#   python -m data_tools.synthesize data_tools/configs/synth_hrc.yaml   # -> data/synthetic/hrc_wholebody.h5
#   python -m data_tools.stats data/synthetic/hrc_wholebody.h5 --split subjects
world: hrc
seed: 0
subjects: 6
left_handed: [3]
repetitions: 5
# One-hand actions are sometimes done with the other hand, as people do (each subject at its own
# rate from this range), so the left-hand network sees gestures of the left hand too.
other_hand_rate: [0.2, 0.5]
camera:
  distance: [2.3, 2.7]
  height: [1.0, 1.4]
  views_deg: [0.0]
  azimuth_jitter_deg: 10.0
  fps: 6.5
  duration: [4.5, 5.5]
missing:
  body_joint: 0.004
  body_lost: 0.002
  one_hand_poor: 0.55
  both_hands_poor: 0.015
  right_poor_share: 0.55
