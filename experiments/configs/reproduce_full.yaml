# Full reproduction preset: the thesis's recipes as shipped in experiments/configs (pre-training
# 140 epochs with lr steps 60/80/100 on the 2100-recording pre-training world; fine-tuning 100
# epochs with Table 6.5's per-network batch size, lr steps and learnable blocks), 32 frames.
# Ten training runs: hours on a CPU; meant for a GPU or a long CPU job (resume with --resume).
#   python -m experiments.reproduce --preset full
preset: full
description: "thesis recipes: 140 pre-training / 100 fine-tuning epochs, Table 6.5 hyper-parameters, T=32"
synth_hrc: data_tools/configs/synth_hrc.yaml
synth_pretrain: data_tools/configs/synth_pretrain.yaml
hrc_build: data_tools/configs/hrc_groups.yaml
pretrain_build: data_tools/configs/pretrain_groups.yaml
pretrain:
  config: experiments/configs/pretrain_{group}.yaml
  overrides: {progress: false}
finetune:
  config: experiments/configs/finetune_{group}.yaml
  overrides: {progress: false}
fusion:
  search: {step: 0.01}
partial:                        # the partial-skeleton table (experiments.partial, docs/partial.md)
  config: experiments/configs/partial_hrc.yaml
  overrides: {}
compilation_cache: results/jax_cache
