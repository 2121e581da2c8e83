"""The benchmark's plumbing and reports on tiny cases: a benchmark is not a test, so speed is reported
and never asserted; what is tested is what gets measured, how the idle gate decides, and what the
reports hold (no ratio to PyTorch unless it was measured in the same run)."""

from __future__ import annotations

import json
import os
import threading

import jax
import numpy as np
import pytest

from experiments import benchmark, side_by_side
from jaxshift import inference
from experiments.benchmark import Case

TINY = Case("hand", 12, 1, 8, 18)


def test_measurements_and_report_round_trip(tmp_path) -> None:
    measurements = [benchmark.measure_train(TINY, 2, repeats=2), benchmark.measure_eval(TINY, 2, repeats=2)]
    for m, mode in zip(measurements, ("train", "eval")):
        assert (m.mode, m.batch_size, m.repeats, m.frames, m.num_joints) == (mode, 2, 2, 8, 12)
        assert m.compile_s > 0 and m.cpu_ms_per_batch > 0
    # A train step is counted as three forwards of the same batch.
    assert measurements[0].gflop_per_batch == pytest.approx(3 * measurements[1].gflop_per_batch)
    json_path, md_path = benchmark.write_report(measurements, [100.0, 200.0], benchmark.environment(), tmp_path)
    rows = json.loads(json_path.read_text())["results"]
    assert [row["mode"] for row in rows] == ["train", "eval"]
    # Fractions are taken against the larger of the peaks measured before and after.
    assert rows[1]["fraction_of_matmul_peak"] == rows[1]["gflop_per_s"] / 200.0
    assert md_path.read_text().count("| hand | 12 | 1 | 8 |") == 2


def test_both_eval_forms_give_the_scores_of_the_plain_forward() -> None:
    config, params, state = benchmark.benchmark_network(TINY)
    x, _ = benchmark.inputs(TINY, 2, 0)
    plain = jax.nn.softmax(inference.apply(config, params, state, x), axis=-1)
    for form in benchmark.EVAL_FORMS:
        call, lower = benchmark.eval_call(TINY, 2, form=form)
        np.testing.assert_allclose(np.asarray(call()), np.asarray(plain), rtol=1e-5, atol=1e-6, err_msg=form)
        assert lower().out_info.shape == (2, TINY.num_classes)
    with pytest.raises(ValueError, match="unknown eval form 'eager'; known: scoring, live"):
        benchmark.eval_call(TINY, 2, form="eager")


def test_without_torch_no_ratio_is_printed(tmp_path, monkeypatch, capsys) -> None:
    """The single-process report has no ratio to PyTorch, and --against torch without torch is an error."""
    m = benchmark.Measurement(
        case=TINY.name, mode="eval", num_joints=TINY.num_joints, num_persons=TINY.num_persons, frames=TINY.frames,
        batch_size=1, compile_s=1.0, median_ms_per_batch=2.0, best_ms_per_batch=1.5, cpu_ms_per_batch=3.0,
        repeats=1, gflop_per_batch=0.1, peak_rss_mib=100.0, load_before=[0.5], load_after=[0.6],
    )
    json_path, md_path = benchmark.write_report([m], [100.0], benchmark.environment(), tmp_path)
    row = json.loads(json_path.read_text())["results"][0]
    assert not [key for key in row if "original" in key or "ratio" in key or "speedup" in key]
    table = [line for line in md_path.read_text().splitlines() if line.startswith("|")]
    assert len(table) == 3 and not [line for line in table if "original" in line or "torch" in line.lower()
                                    or "x |" in line]
    monkeypatch.setattr(benchmark, "_torch_version", lambda: None)
    with pytest.raises(SystemExit):
        benchmark.main(["--against", "torch", "--out", str(tmp_path / "none")])
    assert "needs PyTorch" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_against_torch_refuses_single_process_options(monkeypatch, capsys) -> None:
    monkeypatch.setattr(benchmark, "_torch_version", lambda: "2.13.0")
    with pytest.raises(SystemExit):
        benchmark.main(["--against", "torch", "--modes", "eval"])
    assert "--modes and --batch-sizes" in capsys.readouterr().err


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
    from test_realtime import random_windows, split_decider

    decider = split_decider()
    modes = [False, True] if benchmark.can_pin_threads() else [False]
    measured = [benchmark.measure_programs_serial(decider, random_windows(6), 3, TINY, 0.01, one_core=one_core)
                for one_core in modes]
    for m in measured:
        assert m.repeats == 3 and m.batch_size == 1
        program_ms = m.extra["program_ms"]
        assert list(program_ms) == [label for label, _ in decider.stages]
        assert all(ms > 0 for ms in program_ms.values())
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


# --- the side-by-side comparison (experiments.side_by_side) -----------------------------------

def _proc(tmp_path, machine: str, processes: dict[int, tuple[int, int]]):
    stat = tmp_path / "stat"
    stat.write_text(f"cpu  {machine}\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    for pid, (utime, stime) in processes.items():
        folder = tmp_path / str(pid)
        folder.mkdir(exist_ok=True)
        # The command name may hold spaces and parentheses: fields are counted after the last ')'.
        (folder / "stat").write_text(f"{pid} (python (x) y) S 1 2 3 4 5 6 7 8 9 10 {utime} {stime} 0 0 20 0 4\n")
    return stat


def test_cpu_accounting_from_proc(tmp_path) -> None:
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat = _proc(tmp_path, "100 5 50 800 10 3 2 30 7 0", {11: (40, 9), 12: (7, 1)})
    ticks = side_by_side.machine_ticks(stat)
    assert ticks == side_by_side.MachineTicks(busy=160, steal=30, total=1000)
    assert side_by_side.process_ticks(11, tmp_path) == 49
    assert side_by_side.process_ticks(99, tmp_path) is None
    stat.write_text("cpu  100 0 50 800 10 0 5\n")  # no steal column
    assert side_by_side.machine_ticks(stat) is None
    assert side_by_side.snapshot([11], stat, tmp_path) is None


def test_interference_counts_everything_but_the_timed_worker_and_the_parent(tmp_path) -> None:
    before = side_by_side.snapshot([1, 2, 3], _proc(tmp_path, "100 0 0 1000 0 0 0 10", {1: (5, 0), 2: (50, 0), 3: (20, 0)}),
                                   tmp_path)
    # 90 busy ticks in all: the parent (pid 1) 1, the timed worker (2) 60, the waiting worker (3) 4.
    after = side_by_side.snapshot([1, 2, 3], _proc(tmp_path, "190 0 0 1100 0 0 0 16", {1: (6, 0), 2: (110, 0), 3: (24, 0)}),
                                  tmp_path)
    load = side_by_side.interference(before, after, ours=[1, 2])
    assert (load.others, load.steal, load.capacity, load.waiting_worker) == (29, 6, 196, 4)
    assert load.percent == pytest.approx(100 * 35 / 196)
    assert not load.idle(0.05)  # 35 > 2 + 9.8
    assert load.idle(0.17)  # 35 <= 2 + 33.3


def _snapshots(loads: list[int]):
    """A read() whose consecutive (before, after) pairs show ``loads[i]`` ticks of other processes."""
    states = []
    for index, load in enumerate(loads):  # 100 ticks of capacity per sample
        states.append(side_by_side.Snapshot(side_by_side.MachineTicks(1000 * index, 0, 1000 * index), {7: 0}))
        states.append(side_by_side.Snapshot(side_by_side.MachineTicks(1000 * index + load, 0, 1000 * index + 100),
                                            {7: 0}))
    return iter(states).__next__


def test_gated_sample_retries_while_busy_and_marks_what_stayed_busy() -> None:
    runs, pauses = [], []

    def run():
        runs.append(len(runs))
        return 0.5, 0.9, 4

    sample = side_by_side.gated_sample(run, _snapshots([50, 40, 0]), [7], retries=3, threshold=0.05,
                                       sleep=pauses.append)
    assert (sample.attempts, sample.idle, len(runs), len(pauses)) == (3, True, 3, 2)
    assert (sample.wall_s, sample.calls) == (0.5, 4) and sample.interference_percent == 0.0
    runs.clear()
    sample = side_by_side.gated_sample(run, _snapshots([50, 40]), [7], retries=1, threshold=0.05, sleep=pauses.append)
    assert (sample.attempts, sample.idle, len(runs)) == (2, False, 2)
    assert sample.interference_percent == pytest.approx(40.0)
    sample = side_by_side.gated_sample(run, lambda: None, [7], retries=3, threshold=0.05, sleep=pauses.append)
    assert (sample.attempts, sample.idle, sample.interference_percent) == (1, None, None)  # nothing to read: unknown


def _comparison(rates: dict[str, float], busy: dict[str, int], mode: str = "train") -> side_by_side.Comparison:
    samples = {}
    for variant, rate in rates.items():
        samples[variant] = [side_by_side.Sample(wall_s=2 * 16 / rate, cpu_s=1.0, calls=2, attempts=1,
                                                idle=index >= busy.get(variant, 0), interference_percent=1.0 + index)
                            for index in range(3)]
    return side_by_side.Comparison("ntu", 25, 2, 64, mode, 16, {v: 1.0 for v in rates}, samples)


def test_side_by_side_report_has_both_sides_the_ratios_the_peak_and_the_gate(tmp_path) -> None:
    result = _comparison({"jaxshift": 6.0, "torch-2tap": 3.0, "torch-4tap": 2.0}, {"torch-4tap": 1})
    assert result.ratio("torch-2tap") == pytest.approx(2.0) and result.ratio("torch-4tap") == pytest.approx(3.0)
    evaluated = _comparison({"jaxshift": 6.0, "jaxshift-live": 7.5, "torch-2tap": 3.0, "torch-4tap": 2.0}, {}, "eval")
    assert evaluated.jax_variants == ("jaxshift", "jaxshift-live")
    facts = {"threads": 2, "cpus": [0, 1], "matmul_peak_gflops": {"jax": [107.0, 103.0], "torch": [99.0, 98.0]},
             "host_memory": {"jax": "huge pages", "torch": "huge pages"}, "repeats": 3, "retries": 3,
             "idle_threshold": 0.05, "idle_ticks_allowed": 2, "min_sample_s": 0.3}
    env = {**benchmark.environment(), "torch": "2.13.0"}
    json_path, md_path = side_by_side.write_report([result, evaluated], facts, env, tmp_path)
    row, evaluated_row = json.loads(json_path.read_text())["results"]
    assert row["samples_per_s"] == pytest.approx({"jaxshift": 6.0, "torch-2tap": 3.0, "torch-4tap": 2.0})
    assert row["ratio"] == pytest.approx({"jaxshift/torch-2tap": 2.0, "jaxshift/torch-4tap": 3.0})
    assert row["busy_samples"] == {"jaxshift": 0, "torch-2tap": 0, "torch-4tap": 1}
    assert len(row["samples"]["torch-4tap"]) == 3
    assert evaluated_row["ratio"] == pytest.approx({"jaxshift/torch-2tap": 2.0, "jaxshift/torch-4tap": 3.0,
                                                    "jaxshift-live/torch-2tap": 2.5, "jaxshift-live/torch-4tap": 3.75})
    text = md_path.read_text()
    assert "jax 107 / 103, torch 99 / 98 GFLOP/s" in text
    # Train has no live form: its columns say so rather than repeating another figure.
    assert text.splitlines()[-2:] == [
        "| ntu | 25 | 2 | 64 | train | 16 | 6.0 | - | 3.0 | 2.0 | 2.00x (2.00-2.00) | 3.00x (3.00-3.00) | - | - "
        "| busy 1/9 | 3.0 |",
        "| ntu | 25 | 2 | 64 | eval | 16 | 6.0 | 7.5 | 3.0 | 2.0 | 2.00x (2.00-2.00) | 3.00x (3.00-3.00) "
        "| 2.50x (2.50-2.50) | 3.75x (3.75-3.75) | idle | 3.0 |",
    ]


def test_round_ratios_pair_the_samples_of_one_round() -> None:
    # The host slows down over the first two rounds, both sides alike, so their ratio stays 2; in the
    # third only jaxshift is slow, which the medians' ratio hides and the range shows.
    result = _comparison({"jaxshift": 6.0, "torch-2tap": 3.0, "torch-4tap": 2.0}, {})
    for variant, rates in (("jaxshift", (8.0, 6.0, 2.0)), ("torch-2tap", (4.0, 3.0, 2.0))):
        result.samples[variant] = [side_by_side.Sample(wall_s=2 * 16 / rate, cpu_s=1.0, calls=2, attempts=1, idle=True,
                                                       interference_percent=0.0) for rate in rates]
    assert result.round_ratios("torch-2tap") == pytest.approx([2.0, 2.0, 1.0])
    assert result.ratio("torch-2tap") == pytest.approx(2.0)
    assert result.ratio_text("torch-2tap") == "2.00x (1.00-2.00)"


@pytest.mark.heavy
def test_side_by_side_workers_end_to_end() -> None:
    """Real workers on two tiny eval cases: the same request reaches both, every variant is sampled,
    and each layout gets fresh workers."""
    pytest.importorskip("torch", reason="the torch side needs torch (pip install -e '.[torch]')")
    lines = []
    other = Case("hand", 12, 1, 4, 18)
    results, facts = side_by_side.compare([TINY, other], [("eval", 1)], repeats=2, threads=1, retries=0,
                                          threshold=0.05, min_sample_s=0.0, progress=lines.append)
    result, later = results
    assert later.frames == 4 and set(later.worker_pids) == {"jax", "torch"}
    assert not set(result.worker_pids.values()) & set(later.worker_pids.values())
    assert result.variants == ("jaxshift", "jaxshift-live", "torch-2tap", "torch-4tap")
    assert all(len(samples) == 2 and samples[0].calls == 1 for samples in result.samples.values())
    assert all(result.samples_per_s(variant) > 0 for variant in result.variants)
    assert facts["threads"] == 1 and len(facts["cpus"]) == 1
    assert all(len(peaks) == 2 for peaks in facts["matmul_peak_gflops"].values())
    assert "jaxshift =" in lines[1] and "jaxshift-live =" in lines[1] and "torch-4tap" in lines[1]


def test_the_stream_mode_replays_a_complete_wholebody_take_and_reports_its_tail(tmp_path) -> None:
    frames = benchmark.stream_frames(0)
    times = [frame.timestamp for frame in frames]
    # More frames than the recogniser's window, increasing time, every joint seen (the three-network path).
    assert len(frames) > benchmark.STREAM_CASE.frames and all(b > a for a, b in zip(times, times[1:]))
    assert all(frame.joints.shape == (39, 3) and frame.confidence.min() == 1.0 for frame in frames)
    case = benchmark.STREAM_CASE
    m = benchmark.Measurement(
        case=case.name, mode="stream", num_joints=case.num_joints, num_persons=1, frames=case.frames, batch_size=1,
        compile_s=3.0, median_ms_per_batch=4.5, best_ms_per_batch=3.9, cpu_ms_per_batch=float("nan"), repeats=200,
        gflop_per_batch=0.5, peak_rss_mib=900.0, load_before=[0.1], load_after=[0.2],
        extra={"p99_ms": 7.25, "preprocess_median_ms": 1.125},
    )
    _, md_path = benchmark.write_report([m], [100.0], benchmark.environment(), tmp_path)
    assert ("frame to decision median 4.50 ms, p99 7.25 ms, of which preprocessing 1.12 ms (median), over 200 "
            "frames") in md_path.read_text()
