# Smoke preset: every step of thesis Chapter 6 on the synthetic world, as fast as it goes
# (about 3 minutes on 2 CPU cores). The small pre-training world (600 recordings), 16 frames per
# sequence instead of 32, 2 pre-training and 3 fine-tuning epochs, one batch size for every network (so that
# the left- and right-hand networks share compiled programs). The accuracies are those of barely
# trained networks: this preset checks the pipeline; `quick` trains long enough to show the effects.
#   python -m experiments.reproduce --preset smoke
preset: smoke
description: "small pre-training world, T=16, 2 pre-training + 3 fine-tuning epochs"
synth_hrc: data_tools/configs/synth_hrc.yaml
synth_pretrain: data_tools/configs/synth_pretrain_quick.yaml
hrc_build: data_tools/configs/hrc_groups.yaml
pretrain_build: data_tools/configs/pretrain_groups.yaml
build_overrides: ["preprocess.num_frames=16"]
pretrain:
  config: experiments/configs/pretrain_{group}.yaml
  overrides: {epochs: 2, progress: false, data: {batch_size: 32, val_batch_size: 64}}
finetune:
  config: experiments/configs/finetune_{group}.yaml
  overrides: {epochs: 3, progress: false, data: {batch_size: 24, val_batch_size: 64}}
fusion:
  search: {step: 0.01}
compilation_cache: results/jax_cache
