# Score-level fusion of the five fine-tuned networks on the validation subject (thesis Section 6.6):
# Tables 6.6 (single networks), 6.7 (body+hands) and 6.8 (body+left+right, Algorithm 1).
#   python -m experiments.fusion_search experiments/configs/fusion_hrc.yaml
# Expects the fine-tuning runs of experiments/configs/finetune_<group>.yaml in runs/finetune_<group>/
# and the group datasets of data_tools/configs/hrc_groups.yaml in data/.
networks:                       # name -> checkpoint + dataset (or `scores: FILE.npz`); table order
  wholebody: {checkpoint: runs/finetune_wholebody/best.ckpt, dataset: data/hrc_wholebody.h5}
  body: {checkpoint: runs/finetune_body/best.ckpt, dataset: data/hrc_body.h5}
  hands: {checkpoint: runs/finetune_hands/best.ckpt, dataset: data/hrc_hands.h5}
  left_hand: {checkpoint: runs/finetune_left_hand/best.ckpt, dataset: data/hrc_left_hand.h5}
  right_hand: {checkpoint: runs/finetune_right_hand/best.ckpt, dataset: data/hrc_right_hand.h5}
split: subjects                 # subjects 1-5 train, subject 6 validates
subset: val
batch_size: 64
report_k: 3                     # Top3, as the thesis reports for 18 classes
body_hands:                     # Table 6.7, on valid body ∩ valid hands
  body: body
  hands: hands
  weights: [0.5, 0.5]
body_left_right:                # Table 6.8, Algorithm 1, on body valid and at least one hand valid
  body: body
  left: left_hand
  right: right_hand
  rest_class: REST
  no_hand_valid: exclude        # "body": keep such samples with the body scores alone (not in the thesis)
  weights:                      # Algorithm 1's weights, (body, hand[s]) per combination
    body_left: [0.6, 0.4]
    body_right: [0.5, 0.5]
    body_left_right: [0.358, 0.284, 0.358]
search:                         # grid search over the weight simplex, per ensemble / combination
  enabled: true
  step: 0.01
  secondary_k: 3                # ties in top-1 broken by top-3, then by the most even weights
out_dir: results/fusion_hrc
title: "Score-level fusion on the collaborative set (validation subject)"
