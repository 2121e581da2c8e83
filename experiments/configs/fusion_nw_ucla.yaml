# The 4-stream Shift-GCN ensemble on NW-UCLA cross-view: the networks of
# experiments/configs/nw_ucla_{joint,bone,joint_motion,bone_motion}.yaml, fused on the test view.
#   python -m experiments.fusion_search experiments/configs/fusion_nw_ucla.yaml
# Weightings, all reported on the same 464 test samples (xview_val: test = view 3):
#   equal     the four softmax scores with equal weights;
#   shiftgcn  the original's ensemble.py weights 0.6/0.6/0.4/0.4, normalised to sum 1 (the original
#             adds raw logits, jaxshift adds softmax scores);
#   searched  the simplex grid search, run on the held-out tenth of the TRAINING views
#             (search_split/search_subset = xview_val/val, which no network trained on) and then
#             applied unchanged to the test view. No weight is ever searched on the test view.
# Each network is read from the scores files that the two experiments.evaluate commands in its stream
# config write (test view and held-out val), so the committed results/ reproduce the report from a
# clone, and a user's own runs replace them by rerunning those commands. To score checkpoints instead,
# give each network {checkpoint: runs/nw_ucla_<stream>/best.ckpt, dataset: data/nw_ucla.h5} in a copy.
networks:
  joint: {scores: results/nw_ucla_joint/test/scores.npz, search_scores: results/nw_ucla_joint/val/scores.npz}
  bone: {scores: results/nw_ucla_bone/test/scores.npz, search_scores: results/nw_ucla_bone/val/scores.npz}
  joint_motion: {scores: results/nw_ucla_joint_motion/test/scores.npz,
                 search_scores: results/nw_ucla_joint_motion/val/scores.npz}
  bone_motion: {scores: results/nw_ucla_bone_motion/test/scores.npz,
                search_scores: results/nw_ucla_bone_motion/val/scores.npz}
split: xview_val
subset: test
search_split: xview_val
search_subset: val
batch_size: 64
report_k: 5
body_hands: null
body_left_right: null
ensembles:
  four_stream:
    networks: [joint, bone, joint_motion, bone_motion]
    weights:
      equal: [0.25, 0.25, 0.25, 0.25]
      shiftgcn: [0.3, 0.3, 0.2, 0.2]
  two_stream:
    networks: [joint, bone]
    weights:
      equal: [0.5, 0.5]
search:
  enabled: true
  step: 0.05                    # 1,771 weightings of four networks; a finer grid only fits the 102 held-out samples
  secondary_k: 5
out_dir: results/fusion_nw_ucla
title: "NW-UCLA cross-view: 4-stream Shift-GCN ensemble (test view 3)"
