"""The multiply-add cost of a Shift-GCN forward, for the benchmark's fraction of the matmul peak and
the live decider's split of a network between two devices."""

from __future__ import annotations

from jaxshift.model import FEATURE_CHANNELS, ModelConfig, block_specs


def block_macs(config: ModelConfig, frames: int) -> tuple[int, ...]:
    """Multiply-adds per sample of each block (l1..l10) for ``frames`` input frames: its 1x1
    convolutions and gcn linear maps (:func:`forward_macs` without the fc)."""
    joints = config.num_joints * config.num_persons
    macs = []
    for spec in block_specs(config.in_channels):
        C, D = spec.in_channels, spec.out_channels
        frames_out = frames // spec.stride
        total = C * D * joints * frames  # gcn Linear_weight
        if spec.has_down:
            total += C * D * joints * frames  # gcn down 1x1 conv
        total += D * D * joints * frames  # tcn temporal_linear (before the strided shift)
        if spec.residual == "conv":
            total += C * D * joints * frames_out
        macs.append(total)
        frames = frames_out
    return tuple(macs)


def forward_macs(config: ModelConfig, frames: int) -> int:
    """Multiply-adds per sample of the 1x1 convolutions, gcn linear maps and fc for ``frames`` input
    frames. Shift and batch-norm work is not counted."""
    return sum(block_macs(config, frames)) + FEATURE_CHANNELS * config.num_classes
