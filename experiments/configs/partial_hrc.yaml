# Partial skeletons on the built-in HRC world (docs/partial.md): the thesis's discard rule against
# gap filling, mask-aware networks and the coverage-weighted fusion, by coverage and top-1.
#   python -m data_tools.synthesize data_tools/configs/synth_hrc.yaml    # once: the raw world
#   python -m experiments.partial experiments/configs/partial_hrc.yaml
# Every network (3 groups x 3 trained methods = 9 runs) trains from scratch with the same recipe,
# so the methods differ only in how they treat missing joints.
raw: data/synthetic/hrc_wholebody.h5
groups: [body, left_hand, right_hand]
combine: algorithm1             # the thesis's Algorithm 1 decides for the rule-based methods
hand_rule: {body: body, left: left_hand, right: right_hand, rest_class: REST, no_hand_valid: exclude}
split: subjects
splits:
  subjects: {kind: leave_subjects_out, train_subjects: [1, 2, 3, 4, 5], val_subjects: [6]}
train_subset: train
eval_subset: val
preprocess:                     # hrc_groups.yaml's
  num_frames: 32
  min_complete_frames: 3
  normalize: body_frame
  reference: per_frame
  resample_over: time
train: experiments/configs/finetune_body.yaml   # its recipe (lr 0.1, step 30, batch 12), without transfer
train_set: {transfer: null, progress: false}
streams: [joint]
methods:
  discard: {}                                    # the thesis: >= 3 complete frames or no sample
  gap_filling:
    gaps: {max_gap: 3, reattach_hands: true, max_hand_gap: 6}
  mask_aware:
    gaps: {max_gap: 3, reattach_hands: true, max_hand_gap: 6}
    partial: true
    validity_channel: true
    missing_joints: 0.5
  generalised_fusion: {networks_from: mask_aware, fusion: coverage}
baseline: discard
search: {enabled: true, step: 0.01, secondary_k: 3}
out_dir: results/partial_hrc
title: "Partial skeletons on the HRC world (validation subject)"
