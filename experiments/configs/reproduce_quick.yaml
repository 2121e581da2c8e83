# Quick reproduction preset (the README's main job): long enough for the networks to learn and the
# fusions to show their effect, short enough for a few minutes on 2 CPU cores (5-7 min cold).
# The small pre-training world (600 recordings), 16 frames per sequence, 10 pre-training epochs (lr x0.1 at epoch 7) and 25 fine-tuning epochs
# with Table 6.5's batch sizes and learnable blocks.
#   python -m experiments.reproduce --preset quick
preset: quick
description: "small pre-training world, T=16, 10 pre-training + 25 fine-tuning epochs"
synth_hrc: data_tools/configs/synth_hrc.yaml
synth_pretrain: data_tools/configs/synth_pretrain_quick.yaml
hrc_build: data_tools/configs/hrc_groups.yaml
pretrain_build: data_tools/configs/pretrain_groups.yaml
build_overrides: ["preprocess.num_frames=16"]
pretrain:
  config: experiments/configs/pretrain_{group}.yaml
  overrides: {epochs: 10, progress: false, optim: {steps: [7]}, data: {batch_size: 32, val_batch_size: 64}}
finetune:
  config: experiments/configs/finetune_{group}.yaml
  overrides: {epochs: 25, progress: false, data: {val_batch_size: 64}}
fusion:
  search: {step: 0.01}
compilation_cache: results/jax_cache
