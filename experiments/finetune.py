"""Transfer a pre-trained Shift-GCN to new classes with frozen blocks (thesis Section 6.6).

    python -m experiments.finetune experiments/configs/finetune_body.yaml --run-dir runs/finetune_body
    python -m experiments.finetune experiments/configs/finetune_body.yaml \\
        --set transfer.checkpoint=runs/pretrain_body/best.ckpt --set transfer.frozen_bn=update

The config's ``transfer`` section names the pre-trained checkpoint and the learnable blocks
(``learnable: [l9, l10, fc]`` or ``train_last: 2``); the classifier is replaced by a fresh one for
the dataset's classes. Same options and exit codes as experiments.pretrain.
"""

from __future__ import annotations

import sys
from typing import Sequence

from experiments.pretrain import run


def main(argv: Sequence[str] | None = None) -> int:
    return run(argv, description="Fine-tune a pre-trained Shift-GCN with frozen blocks.", require_transfer=True)


if __name__ == "__main__":
    from experiments import cli

    sys.exit(cli.run(main))
