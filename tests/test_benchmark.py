"""The benchmark's measurements and report on a tiny case (speed is reported, never asserted)."""

from __future__ import annotations

import json
import os
import threading

import pytest

from experiments import benchmark
from experiments.benchmark import Case

TINY = Case("hand", 12, 1, 8, 18)


def test_measurements_and_report_round_trip(tmp_path) -> None:
    measurements = [benchmark.measure_train(TINY, 2, repeats=2), benchmark.measure_eval(TINY, 2, repeats=2)]
    for m, mode, factor in zip(measurements, ("train", "eval"), (benchmark.TRAIN_FLOP_FACTOR, 1.0)):
        assert (m.mode, m.batch_size, m.repeats, m.frames) == (mode, 2, 2, 8)
        assert 0 < m.best_ms_per_batch <= m.median_ms_per_batch
        assert m.gflop_per_batch == 2e-9 * factor * benchmark.forward_macs(TINY) * 2
    json_path, md_path = benchmark.write_report(measurements, [100.0, 200.0], benchmark.environment(), tmp_path)
    rows = json.loads(json_path.read_text())["results"]
    assert [row["mode"] for row in rows] == ["train", "eval"]
    # Fractions are taken against the larger of the peaks measured before and after.
    assert rows[1]["fraction_of_matmul_peak"] == rows[1]["gflop_per_s"] / 200.0
    assert rows[0]["speedup_over_original"] is None  # the original has a train figure at batch 16 only
    assert md_path.read_text().count("| hand | 12 | 1 | 8 |") == 2


def test_steal_is_read_from_proc_stat_and_reported(tmp_path) -> None:
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 0 50 800 10 0 5 35 7 0\ncpu0 50 0 25 400 5 0 2 18 3 0\n")
    assert benchmark.cpu_jiffies(stat) == (35, 1000)  # guest time is inside user already: not added
    stat.write_text("cpu  100 0 50 800 10 0 5\n")  # a kernel without the steal column
    assert benchmark.cpu_jiffies(stat) is None
    assert benchmark.cpu_jiffies(tmp_path / "missing") is None
    assert benchmark.steal_percent((35, 1000), (85, 1200)) == 25.0
    assert benchmark.steal_percent(None, (85, 1200)) is None
    assert benchmark.steal_percent((35, 1000), (35, 1000)) is None  # no ticks in between: unknown, not 0
    # A hand-made measurement: the report's steal column needs no model run.
    m = benchmark.Measurement(
        case=TINY.name, mode="eval", num_joints=TINY.num_joints, num_persons=TINY.num_persons, frames=TINY.frames,
        batch_size=1, compile_s=1.0, median_ms_per_batch=2.0, best_ms_per_batch=1.5, cpu_ms_per_batch=3.0,
        repeats=1, gflop_per_batch=0.1, peak_rss_mib=100.0, load_before=[0.5], load_after=[0.6], steal_percent=12.345,
    )
    _, md_path = benchmark.write_report([m], [100.0], benchmark.environment(), tmp_path)
    assert md_path.read_text().splitlines()[-1].endswith("| 12.3 % |")


def test_spread_bound_is_the_even_share_or_the_longest_program() -> None:
    assert benchmark.spread_bound_ms([4.0, 3.0, 3.0], 2) == 5.0
    assert benchmark.spread_bound_ms([4.0, 3.0, 3.0], 4) == 4.0  # the longest program runs on one core
    assert benchmark.spread_bound_ms([4.0, 6.0], 1) == 10.0


@pytest.mark.skipif(not benchmark.can_pin_threads(), reason="thread affinity needs Linux")
def test_threads_pinned_covers_every_thread_and_restores_it() -> None:
    original = os.sched_getaffinity(0)
    if len(original) < 2:
        pytest.skip("needs two CPUs to tell pinned from unpinned")
    target = {min(original)}
    release, seen = threading.Event(), {}
    worker = threading.Thread(target=release.wait)
    worker.start()
    try:
        with benchmark.threads_pinned(target):
            seen["main"] = os.sched_getaffinity(0)
            seen["worker"] = os.sched_getaffinity(worker.native_id)
        after = {"main": os.sched_getaffinity(0), "worker": os.sched_getaffinity(worker.native_id)}
    finally:
        release.set()
        worker.join()
    assert seen == {"main": target, "worker": target}
    assert after == {"main": original, "worker": original}


def test_serial_programs_are_measured_per_program_and_reported() -> None:
    from test_realtime import _split_decider, _windows

    decider = _split_decider()
    modes = [False, True] if benchmark.can_pin_threads() else [False]
    measured = [benchmark.measure_programs_serial(decider, _windows(6), 3, TINY, 0.01, one_core=one_core)
                for one_core in modes]
    for m in measured:
        assert m.repeats == 3 and m.batch_size == 1
        program_ms = m.extra["program_ms"]
        assert list(program_ms) == [label for label, _ in decider.stages]
        assert all(ms > 0 for ms in program_ms.values())
        # Each call's time is the sum of its programs' times, so their medians add up to about the median.
        assert 0.5 * m.median_ms_per_batch <= sum(program_ms.values()) <= 2 * m.median_ms_per_batch
    if len(measured) == 2:
        one_core = measured[1]
        assert (one_core.mode, one_core.extra["spread_bound_ms"]) == (
            "ensemble-one-core", benchmark.spread_bound_ms(list(one_core.extra["program_ms"].values()),
                                                           one_core.extra["cores"]))
        decision = benchmark.Measurement(**{**one_core.__dict__, "mode": "ensemble",
                                            "median_ms_per_batch": 2 * one_core.extra["spread_bound_ms"]})
        line = benchmark.ensemble_bound_lines([decision, *measured])[-1]
        assert "is 2.00x that estimate." in line and "Unpinned, one after another" in line
        assert "overstated" not in line
        assert f"{one_core.extra['cores']} cores" in line
        faster = benchmark.Measurement(**{**decision.__dict__,
                                          "median_ms_per_batch": 0.5 * one_core.extra["spread_bound_ms"]})
        line = benchmark.ensemble_bound_lines([faster, *measured])[-1]
        assert "is 0.50x that estimate." in line and "the one-core times overstated the work" in line
    assert benchmark.ensemble_bound_lines(measured) == []  # no decision measured: nothing to compare
