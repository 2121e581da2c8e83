"""Evaluation metrics on hand-computed cases, Scores integrity, saving/loading, confusion plots."""

from __future__ import annotations

import csv
import io
import json
import sys

import numpy as np
import pytest

from jaxshift import plots
from jaxshift.evaluate import (
    Scores,
    ScoresError,
    compute_metrics,
    load_scores,
    save_scores,
    write_metrics_json,
    write_scores_csv,
)
from jaxshift.train_config import TrainingError

CLASSES = ("A", "B", "C", "D")


def _scores(rows: list[list[float]], labels: list[int], name: str = "net") -> Scores:
    return Scores([f"s{i}" for i in range(len(rows))], labels, np.array(rows, np.float32), CLASSES, name)


def test_metrics_hand_computed() -> None:
    # s0: label A, A best -> rank 0.   s1: label B, order C > B -> rank 1.
    # s2: label C, order A > D > C -> rank 2.   s3: label D, D ties with A (A wins the tie) -> rank 1.
    # s4: label A, order B > C > D > A -> rank 3.
    scores = _scores(
        [
            [0.7, 0.1, 0.1, 0.1],
            [0.1, 0.3, 0.5, 0.1],
            [0.4, 0.05, 0.25, 0.3],
            [0.4, 0.1, 0.1, 0.4],
            [0.1, 0.4, 0.3, 0.2],
        ],
        [0, 1, 2, 3, 0],
    )
    metrics = compute_metrics(scores, topk=(1, 2, 3, 4, 5))
    assert metrics.num_samples == 5
    assert metrics.topk == {1: 1 / 5, 2: 3 / 5, 3: 4 / 5, 4: 1.0, 5: 1.0}
    expected = np.zeros((4, 4), np.int64)
    for true, predicted in [(0, 0), (1, 2), (2, 0), (3, 0), (0, 1)]:
        expected[true, predicted] += 1
    np.testing.assert_array_equal(metrics.confusion, expected)
    np.testing.assert_allclose(metrics.per_class_accuracy, [0.5, 0.0, 0.0, 0.0])
    assert metrics.mean_class_accuracy == pytest.approx(0.125)
    # The tie rule of top-k is argmax's: top-1 hits are exactly the confusion diagonal.
    assert metrics.top1 * metrics.num_samples == np.trace(metrics.confusion)
    # Per class: predicted A 3 times (1 right), B once, C once, D never; supports 2, 1, 1, 1.
    np.testing.assert_array_equal(metrics.support, [2, 1, 1, 1])
    np.testing.assert_allclose(metrics.precision, [1 / 3, 0.0, 0.0, np.nan])
    np.testing.assert_allclose(metrics.recall, [0.5, 0.0, 0.0, 0.0])
    # F1 = 2 TP / (2 TP + FP + FN): A = 2 / (2 + 2 + 1); D has a sample but no prediction: 0, not NaN.
    np.testing.assert_allclose(metrics.f1, [0.4, 0.0, 0.0, 0.0])
    assert metrics.to_dict()["per_class"]["A"] == {"support": 2, "precision": pytest.approx(1 / 3), "recall": 0.5,
                                                   "f1": pytest.approx(0.4)}
    assert metrics.to_dict()["per_class"]["D"]["precision"] is None


def test_per_class_accuracy_is_nan_for_absent_class_and_mean_skips_it() -> None:
    scores = _scores([[0.9, 0.1, 0.0, 0.0], [0.2, 0.8, 0.0, 0.0], [0.6, 0.4, 0.0, 0.0]], [0, 1, 1])
    metrics = compute_metrics(scores)
    assert metrics.per_class_accuracy[0] == 1.0 and metrics.per_class_accuracy[1] == 0.5
    assert np.isnan(metrics.per_class_accuracy[2:]).all()
    assert metrics.mean_class_accuracy == pytest.approx(0.75)
    assert metrics.to_dict()["per_class_accuracy"]["C"] is None
    # C and D are neither true nor predicted anywhere: every per-class figure is undefined.
    assert np.isnan(metrics.precision[2:]).all() and np.isnan(metrics.f1[2:]).all()
    np.testing.assert_allclose(metrics.f1[:2], [2 / 3, 2 / 3])  # A: 2/(2+1+0); B: 2/(2+0+1)
    # K = 4 < 5: top-5 counts every sample.
    assert metrics.top(5) == 1.0
    with pytest.raises(KeyError, match="top-2 was not computed"):
        metrics.top(2)


def test_empty_scores_give_nan_not_a_crash() -> None:
    empty = Scores(np.array([], str), np.array([], np.int64), np.zeros((0, 4), np.float32), CLASSES, "none")
    metrics = compute_metrics(empty)
    assert metrics.num_samples == 0 and np.isnan(metrics.top1)


def test_scores_refuse_bad_input() -> None:
    with pytest.raises(ScoresError, match=r"2 duplicate sample ids: 'a', 'b'"):
        Scores(["a", "b", "a", "b"], [0, 0, 0, 0], np.full((4, 4), 0.25), CLASSES, "dup")
    with pytest.raises(ScoresError, match=r"scores must be \(N, K\) = \(2, 4\), got \(2, 3\)"):
        Scores(["a", "b"], [0, 0], np.full((2, 3), 0.3), CLASSES)
    with pytest.raises(ScoresError, match=r"sample 'b' has label 4; expected 0..3"):
        Scores(["a", "b"], [0, 4], np.full((2, 4), 0.25), CLASSES)
    with pytest.raises(ScoresError, match=r"sample 'a' has non-finite scores"):
        Scores(["a"], [0], np.array([[np.nan, 0, 0, 0]]), CLASSES)


def test_select_reorders_by_id_and_names_missing_ids() -> None:
    scores = _scores([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], [0, 1, 2])
    picked = scores.select(["s2", "s0"])
    np.testing.assert_array_equal(picked.labels, [2, 0])
    np.testing.assert_array_equal(picked.scores[0], [0, 0, 1, 0])
    with pytest.raises(ScoresError, match=r"2 of 3 requested sample ids are missing: 'x', 'y'"):
        scores.select(["s1", "x", "y"])
    np.testing.assert_array_equal(scores.contains(["s1", "zz"]), [True, False])


def test_save_load_and_csv_round_trip(tmp_path) -> None:
    scores = _scores([[0.7, 0.1, 0.1, 0.1], [0.1, 0.3, 0.5, 0.1]], [0, 1], name="body")
    loaded = load_scores(save_scores(scores, tmp_path / "body.npz"))
    assert loaded.name == "body" and loaded.class_names == CLASSES
    np.testing.assert_array_equal(loaded.sample_ids, scores.sample_ids)
    np.testing.assert_array_equal(loaded.scores, scores.scores)
    with open(write_scores_csv(scores, tmp_path / "body.csv")) as handle:
        rows = list(csv.reader(handle))
    assert rows[0][:4] == ["sample_id", "label", "predicted", "correct"]
    assert rows[2][:4] == ["s1", "B", "C", "0"]
    report = json.loads(write_metrics_json(compute_metrics(scores), tmp_path / "m.json").read_text())
    assert report["topk"]["1"] == 0.5
    with pytest.raises(ScoresError, match="no such scores file"):
        load_scores(tmp_path / "absent.npz")
    np.savez(tmp_path / "other.npz", pred_score=np.zeros((1, 4)))
    with pytest.raises(ScoresError, match=r"other.npz: not a jaxshift scores file, missing keys"):
        load_scores(tmp_path / "other.npz")


def test_confusion_csv_and_png_with_matplotlib(tmp_path) -> None:
    pytest.importorskip("matplotlib")
    confusion = np.array([[3, 1, 0, 0], [0, 2, 0, 0], [0, 0, 0, 1], [0, 0, 0, 4]])
    stream = io.StringIO()
    files = plots.save_confusion(confusion, CLASSES, tmp_path / "cm", title="body", notice_stream=stream)
    assert files.png is not None and files.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert stream.getvalue() == ""
    with open(files.csv) as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["true \\ predicted", "A", "B", "C", "D"]
    assert rows[1] == ["A", "3", "1", "0", "0"]


def test_confusion_without_matplotlib_writes_csv_and_one_notice(tmp_path, monkeypatch) -> None:
    # None in sys.modules makes every import of matplotlib raise ImportError, installed or not.
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    stream = io.StringIO()
    files = plots.save_confusion(np.eye(4, dtype=int), CLASSES, tmp_path / "cm", notice_stream=stream)
    assert files.png is None and not (tmp_path / "cm.png").exists()
    assert files.csv.exists()
    assert stream.getvalue() == plots.MATPLOTLIB_NOTICE + "\n"
    with pytest.raises(ValueError, match=r"confusion matrix must be \(4, 4\), got \(3, 3\)"):
        plots.save_confusion(np.eye(3), CLASSES, tmp_path / "bad")


# ---------------------------------------------------------------------------------------------
# score_checkpoint: a real (untrained) Shift-GCN on a small group dataset


@pytest.mark.heavy
def test_score_checkpoint_matches_direct_apply_and_keeps_ids(tmp_path) -> None:
    import dataclasses

    import jax

    from jaxshift import checkpoint, model
    from jaxshift.dataset import DatasetInfo, make_sequence, write_dataset
    from jaxshift.evaluate import ScoresError
    from jaxshift.scoring import score_checkpoint

    rng = np.random.default_rng(0)
    sequences = [
        make_sequence(f"s{subject}_r{i}", rng.normal(size=(8, 1, 12, 3)), label=i % 4, subject=subject)
        for subject in (1, 6) for i in range(5)
    ]
    subjects = ["train" if s.subject == 1 else "val" for s in sequences]
    dataset = write_dataset(tmp_path / "right.h5", sequences, DatasetInfo("right_hand", 1, CLASSES),
                            {"subjects": subjects})
    config = model.ModelConfig(num_classes=4, num_joints=12)
    params, state = model.init(jax.random.key(0), config)
    meta = {"model_config": dataclasses.asdict(config), "class_names": list(CLASSES), "layout": "right_hand"}
    path = checkpoint.save(tmp_path / "best.ckpt", params=params, state=state, meta=meta)

    # batch_size 3 over 5 samples: a full batch and a padded one, through one compiled function.
    scores = score_checkpoint(path, dataset, split="subjects", subset="val", batch_size=3, name="right")
    assert scores.sample_ids.tolist() == [f"s6_r{i}" for i in range(5)]
    np.testing.assert_array_equal(scores.labels, [0, 1, 2, 3, 0])
    x = np.stack([s.joints for s in sequences[5:]]).transpose(0, 2, 1, 3, 4)  # (N, T, M, V, C) -> (N, M, T, V, C)
    # Jitted because op-by-op (eager) Shift-GCN is slower than compiling it.
    apply = jax.jit(model.apply, static_argnums=0, static_argnames="train")
    logits, _ = apply(config, params, state, x, train=False)
    np.testing.assert_allclose(scores.scores, np.asarray(jax.nn.softmax(logits, axis=-1)), rtol=1e-5, atol=1e-6)
    assert len(score_checkpoint(path, dataset, batch_size=3)) == 10  # no split: every sample

    with pytest.raises(ValueError, match="give both split and subset"):
        score_checkpoint(path, dataset, split="subjects")
    other = checkpoint.save(tmp_path / "other.ckpt", params=params, state=state,
                            meta=meta | {"class_names": ["W", "X", "Y", "Z"]})
    with pytest.raises(ScoresError, match=r"other.ckpt on .*: the checkpoint has 4 classes \['W', 'X'"):
        score_checkpoint(other, dataset, split="subjects", subset="val")
    moved = checkpoint.save(tmp_path / "moved.ckpt", params=params, state=state, meta=meta | {"layout": "left_hand"})
    with pytest.raises(ScoresError, match="the checkpoint was trained on layout 'left_hand' but the dataset has layout"):
        score_checkpoint(moved, dataset)


# ----------------------------------------------------------------------------------------------
# Learning curves from a run's metrics.jsonl


def _metrics_run(tmp_path, epochs: int = 3):
    run = tmp_path / "run"
    run.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps({"epoch": e, "train_loss": 2.0 / e, "val_loss": 2.5 / e, "train_top1": 30.0 * e,
                         "val_top1": 25.0 * e}) for e in range(1, epochs + 1)]
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return run


def test_learning_curves_png_with_matplotlib(tmp_path) -> None:
    pytest.importorskip("matplotlib", reason="the plots extra (matplotlib) is not installed")
    run = _metrics_run(tmp_path)
    png = plots.save_learning_curves(run)
    assert png == run / "learning_curves.png" and png.read_bytes()[:4] == b"\x89PNG"


def test_learning_curves_without_matplotlib_one_notice(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(plots, "pyplot", lambda: None)
    run = _metrics_run(tmp_path)
    notices = io.StringIO()
    assert plots.save_learning_curves(run, notice_stream=notices) is None
    assert notices.getvalue() == plots.CURVES_NOTICE + "\n" and not (run / "learning_curves.png").exists()
    assert plots.save_learning_curves(tmp_path / "nothing_here") is None  # no metrics yet: nothing to draw


def test_learning_curves_refuse_a_broken_metrics_file(tmp_path) -> None:
    run = _metrics_run(tmp_path)
    with (run / "metrics.jsonl").open("a") as handle:
        handle.write("{not json\n")
    with pytest.raises(TrainingError, match=r"metrics.jsonl:4: not a JSON line"):
        plots.save_learning_curves(run)


def test_training_entry_points_draw_the_curves(tmp_path, monkeypatch, capsys) -> None:
    """experiments.pretrain (and finetune, which shares its run()) draws the curves after fit()."""
    from pathlib import Path

    from experiments import finetune, pretrain

    def fake_fit(config, run_dir, *, resume=False):
        run = _metrics_run(Path(run_dir).parent)
        (run / "summary.json").write_text(json.dumps({"train_samples_per_s": 10.0}))
        from jaxshift.train import RunResult

        return RunResult(run / "best.ckpt", run / "last.ckpt", 75.0, 3, 75.0, run / "metrics.jsonl",
                         run / "summary.json", ())

    drawn = []
    monkeypatch.setattr(pretrain, "fit", fake_fit)
    monkeypatch.setattr(pretrain, "cli_config", lambda path, overrides: type("C", (), {"transfer": object()})())
    monkeypatch.setattr(plots, "save_learning_curves", lambda run_dir: drawn.append(Path(run_dir)) or None)
    assert pretrain.main(["x.yaml", "--run-dir", str(tmp_path / "run")]) == 0
    assert finetune.main(["x.yaml", "--run-dir", str(tmp_path / "run")]) == 0
    assert drawn == [tmp_path / "run", tmp_path / "run"]
