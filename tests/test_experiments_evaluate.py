"""python -m experiments.evaluate: every file it writes, its numbers against a hand computation."""

from __future__ import annotations

import csv
import dataclasses
import json

import jax
import numpy as np
import pytest

from experiments import evaluate as cli
from jaxshift import checkpoint, fusion, model, plots
from jaxshift.dataset import DatasetInfo, make_sequence, write_dataset
from jaxshift.evaluate import load_scores

CLASSES = ("A", "B", "C", "D")

pytestmark = pytest.mark.heavy  # scores a (tiny, hand-layout) Shift-GCN: one compiled function


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluate")
    rng = np.random.default_rng(3)
    sequences = [make_sequence(f"s{i:02d}", rng.normal(size=(8, 1, 12, 3)), label=i % 4, subject=1 + i % 2)
                 for i in range(10)]
    dataset = write_dataset(root / "hand.h5", sequences, DatasetInfo("hand", 1, CLASSES),
                            {"subjects": ["val" if s.subject == 2 else "train" for s in sequences]})
    config = model.ModelConfig(num_classes=4, num_joints=12)
    params, state = model.init(jax.random.key(0), config)
    # A small classifier keeps the untrained softmax off its saturation, so predictions differ.
    params = {**params, "fc": jax.tree.map(lambda leaf: leaf * 1e-3, params["fc"])}
    meta = {"model_config": dataclasses.asdict(config), "class_names": list(CLASSES), "layout": "hand",
            "stream": "bone_motion"}
    run = root / "run"
    run.mkdir()
    ckpt = checkpoint.save(run / "best.ckpt", params=params, state=state, meta=meta)
    return {"dataset": dataset, "checkpoint": ckpt, "root": root}


def _read_csv(path):
    with path.open(newline="") as handle:
        return list(csv.reader(handle))


def test_evaluate_writes_every_file_with_hand_checked_numbers(world, capsys):
    out = world["root"] / "out"
    assert cli.main([str(world["checkpoint"]), str(world["dataset"]), "--split", "subjects", "--subset", "val",
                     "--out", str(out), "--batch-size", "2"]) == 0
    printed = capsys.readouterr().out
    names = {path.name for path in out.iterdir()}
    expected = {"scores.npz", "scores.csv", "metrics.json", "per_class.csv", "per_class.md", "confusion.csv"}
    assert expected <= names

    scores = load_scores(out / "scores.npz")  # the file fusion reads
    assert scores.sample_ids.tolist() == [f"s{i:02d}" for i in range(1, 10, 2)]
    np.testing.assert_array_equal(scores.labels, [1, 3, 1, 3, 1])
    assert fusion.fuse([scores, scores.renamed("again")], [0.5, 0.5]).scores.shape == (5, 4)

    # The hand computation, from the scores alone, with plain loops.
    predicted = [int(np.argmax(row)) for row in scores.scores]
    truth = [int(label) for label in scores.labels]
    hits = sum(p == t for p, t in zip(predicted, truth))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["topk"]["1"] == pytest.approx(hits / 5)
    assert metrics["topk"]["5"] == 1.0  # K = 4 < 5: every label is among the five best
    confusion = _read_csv(out / "confusion.csv")
    assert confusion[0] == ["true \\ predicted", *CLASSES]
    for row, name in enumerate(CLASSES):
        counts = [sum(1 for p, t in zip(predicted, truth) if t == row and p == column) for column in range(4)]
        assert confusion[row + 1] == [name, *map(str, counts)]
    rows = _read_csv(out / "per_class.csv")
    assert rows[0] == ["class", "support", "precision", "recall", "f1"]
    for k, (name, support, precision, recall, f1) in enumerate(rows[1:]):
        tp = sum(1 for p, t in zip(predicted, truth) if p == t == k)
        n_true, n_predicted = truth.count(k), predicted.count(k)
        assert name == CLASSES[k] and int(support) == n_true
        assert precision == ("" if n_predicted == 0 else f"{tp / n_predicted:.6f}")
        assert recall == ("" if n_true == 0 else f"{tp / n_true:.6f}")
        assert f1 == ("" if n_true + n_predicted == 0 else f"{2 * tp / (n_true + n_predicted):.6f}")
    markdown = (out / "per_class.md").read_text()
    assert "Input stream `bone_motion`, 5 samples" in markdown and "| class | support | precision % |" in markdown
    assert f"top-1 {100 * hits / 5:.2f}%" in printed and "[bone_motion]" in printed
    if plots.pyplot() is not None:
        assert "confusion.png" in names and (out / "confusion.png").read_bytes()[:4] == b"\x89PNG"


def test_evaluate_without_matplotlib_says_why_and_defaults_next_to_the_checkpoint(world, monkeypatch, capsys):
    monkeypatch.setattr(plots, "pyplot", lambda: None)
    assert cli.main([str(world["checkpoint"]), str(world["dataset"]), "--batch-size", "2"]) == 0
    out = world["checkpoint"].parent / "evaluate" / "hand"
    assert not (out / "confusion.png").exists() and (out / "confusion.csv").exists()
    assert len(load_scores(out / "scores.npz")) == 10  # no split: every sample
    assert plots.MATPLOTLIB_NOTICE in capsys.readouterr().err


def test_evaluate_errors_exit_2(world, capsys, tmp_path):
    assert cli.main([str(tmp_path / "missing.ckpt"), str(world["dataset"])]) == 2
    assert "no such checkpoint file" in capsys.readouterr().err
    assert cli.main([str(world["checkpoint"]), str(world["dataset"]), "--split", "xview", "--subset", "test",
                     "--out", str(tmp_path / "o")]) == 2
    assert "xview" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main([str(world["checkpoint"]), str(world["dataset"]), "--split", "subjects"])
