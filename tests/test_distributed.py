"""Multi-process data parallelism for real: two OS processes joined by jax.distributed over localhost.

Each process has one CPU device; the two devices form the ("batch",) mesh, every process feeds its
half of each global batch and the all-reduces go through gloo (TCP), as on two hosts. The run is
test_train's tiny fine-tuning (hand layout, V=12, T=8, global batch 4, learnable l10 + fc, 2 epochs
of 3 steps, lr 0.01: at its 0.05 the first steps overshoot, losses jump 4 -> 36, and any float
difference grows 100-fold), compared with the same config in one process on one device.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import yaml

from experiments.distributed_check import WorkerFailed, compare, relative_differences
from test_train import config_dict, write_hand_dataset, write_pretrained

pytestmark = pytest.mark.heavy  # three training processes, each compiling the tiny train and eval steps

# The 2-process run computes what one process computes on a 2-device mesh bit for bit (gloo adds the
# same two partial sums); against one device, the float32 sums of the batch (loss, gradients and the
# global batch-norm statistics) go in another order, ~1e-7 relative at step 1, amplified by the SGD
# steps that follow: up to 2e-5 over these 6 steps at lr 0.01 (experiments.distributed_check prints
# the table). 1e-4 leaves 5x margin while anything really wrong (a process training on the wrong
# rows, per-process batch-norm statistics, gradients summed instead of averaged) is off by > 1e-2.
LOSS_RTOL = 1e-4


def _gloo_available() -> str | None:
    try:
        from jax._src.lib import _jax
    except ImportError:
        return None  # another JAX layout: let the run say what is missing
    return None if hasattr(_jax, "make_gloo_tcp_collectives") else "this jaxlib has no gloo CPU collectives"


def test_two_processes_follow_the_one_process_trajectory(tmp_path):
    reason = _gloo_available()
    if reason:
        pytest.skip(reason)
    world = {"data": write_hand_dataset(tmp_path / "hand.h5"), "pretrained": write_pretrained(tmp_path / "pre.ckpt")}
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(config_dict(world, optim={"lr": 0.01})))
    runs = tmp_path / "runs"
    runs.mkdir()
    started = time.perf_counter()
    try:
        outcome = compare(config, runs, processes=2, timeout=240)
    except WorkerFailed as error:
        pytest.fail(str(error))
    wall = time.perf_counter() - started
    single, multi = outcome["single"], outcome["multi"]

    assert [(r["process_index"], r["process_count"], r["devices"]) for r in multi.reports] == [(0, 2, 2), (1, 2, 2)]
    assert single.reports[0]["devices"] == 1
    one = single.step_losses
    assert len(one) == 6 and len(set(one)) == 6  # 2 epochs x 3 steps, and the weights really move
    for report in multi.reports:
        difference = relative_differences(one, report["step_losses"]).max()
        assert difference <= LOSS_RTOL, (
            f"process {report['process_index']}: losses {report['step_losses']} vs one process {one} "
            f"(max relative difference {difference:.1e})")
    # Every process computed the very same validation metrics (replicated outputs of one all-reduce),
    # hence the same best epoch; they match the one-process run's to float tolerance.
    first = multi.reports[0]
    assert len(first["epoch_val"]) == 2
    assert all(report["epoch_val"] == first["epoch_val"] for report in multi.reports)
    assert len({(report["best_epoch"], report["best_val_top1"]) for report in multi.reports}) == 1
    for theirs, ours in zip(single.reports[0]["epoch_val"], first["epoch_val"]):
        assert theirs.keys() == ours.keys()
        np.testing.assert_allclose([ours[key] for key in sorted(ours)], [theirs[key] for key in sorted(theirs)],
                                   rtol=LOSS_RTOL)
    # Only process 0 wrote: its run folder is complete, process 1's was never created.
    assert sorted(path.name for path in (runs / "multi_0").iterdir()) == sorted(
        path.name for path in (runs / "single").iterdir())
    assert {"config.yaml", "metrics.jsonl", "best.ckpt", "last.ckpt", "summary.json"} <= {
        path.name for path in (runs / "multi_0").iterdir()}
    assert not (runs / "multi_1").exists()
    assert outcome["written_by"] == ["multi_0"]
    assert wall < 240
