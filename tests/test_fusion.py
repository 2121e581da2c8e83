"""Score fusion: the mmaction2 golden files, id alignment, the simplex grid search, Algorithm 1."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_path

from jaxshift import coverage_fusion, fusion, hand_rule
from jaxshift.evaluate import Scores, compute_metrics
from jaxshift.fusion import FusionError
from jaxshift.hand_rule import HandRuleWeights

CLASSES = ("PICK", "PLACE", "WAVE", "REST")
REST = 3


def _load_mmaction2(stream: str) -> Scores:
    data = np.load(shared_path("data", "fusion_scores_mmaction2", f"{stream}_scores.npz"))
    # The two files list the same 60 samples in the same order (one per class, README); the
    # position is their only identity, so it becomes the id here, once, for both streams.
    ids = [f"mmaction2-{row:02d}" for row in range(len(data["gt_label"]))]
    names = tuple(f"ntu120-{k:03d}" for k in range(data["pred_score"].shape[1]))
    return Scores(ids, data["gt_label"], data["pred_score"], names, stream)


def test_mmaction2_equal_weight_joint_bone_fusion_reproduces_documented_accuracy() -> None:
    joint, bone = _load_mmaction2("joint"), _load_mmaction2("bone")
    # mmaction2's --coefficients 1.0 1.0 is the same argmax as our normalised 0.5 / 0.5.
    fused = compute_metrics(fusion.fuse([joint, bone], [0.5, 0.5]))
    assert fused.num_samples == 60
    assert fused.top(1) * 60 == pytest.approx(56)  # documented Top 1 Accuracy: 0.9333
    assert fused.top(5) * 60 == pytest.approx(59)  # documented Top 5 Accuracy: 0.9833
    assert compute_metrics(joint).top(1) * 60 == pytest.approx(55)  # README: joint alone 0.9167
    assert compute_metrics(bone).top(1) * 60 == pytest.approx(56)  # README: bone alone 0.9333
    # Our mean class accuracy averages over the classes that have samples: 56/60.
    assert fused.mean_class_accuracy == pytest.approx(56 / 60)
    # mmaction2's 0.9180 averages over the union of true and predicted labels; the same number
    # follows from our confusion matrix, which shows the matrix itself is right.
    confusion = fused.confusion
    used = (confusion.sum(axis=0) > 0) | (confusion.sum(axis=1) > 0)
    recall = np.diag(confusion)[used] / np.maximum(confusion.sum(axis=1)[used], 1)
    assert round(float(recall.mean()), 4) == 0.9180


def _planted_samples(optimum: tuple[float, ...], *, margin: float = 0.04, offset: int = 0) -> list[np.ndarray]:
    """Per network, (S, 4) scores whose fusion is all-correct (label 0) only for weights within
    ``margin`` of ``optimum`` in every coordinate: each sample is one half-space constraint
    sum_n w_n g_n > 0 (w_i > optimum_i - margin, or w_i < optimum_i + margin, using sum w = 1)."""
    count = len(optimum)
    directions = []
    for i, target in enumerate(optimum):
        unit = np.eye(count)[i]
        directions.append(unit - (target - margin))
        directions.append((target + margin) - unit)
    epsilon = 0.05
    per_network = []
    for network in range(count):
        rows = [[0.4 + epsilon * g[network], 0.4, 0.2 - epsilon * g[network], 0.0] for g in directions]
        per_network.append(np.array(rows, np.float32))
    return per_network


def _as_scores(per_network: list[np.ndarray], names: tuple[str, ...], prefix: str = "s") -> list[Scores]:
    count = len(per_network[0])
    ids = [f"{prefix}{row}" for row in range(count)]
    return [Scores(ids, np.zeros(count, np.int64), scores, CLASSES, name) for scores, name in zip(per_network, names)]


def test_grid_search_finds_planted_weights() -> None:
    networks = _as_scores(_planted_samples((0.2, 0.3, 0.5)), ("body", "left", "right"))
    result = fusion.grid_search(networks, step=0.05)
    assert result.best_weights == (0.2, 0.3, 0.5)
    assert result.best_top1 == 1.0 and result.num_best == 1
    assert len(result.grid) == 231  # C(20 + 2, 2)
    two = _as_scores(_planted_samples((0.7, 0.3), margin=0.004), ("body", "hands"))
    assert fusion.grid_search(two, step=0.01).best_weights == pytest.approx((0.7, 0.3))


def test_grid_accuracies_equal_fuse_then_metrics_at_every_point() -> None:
    rng = np.random.default_rng(7)
    ids = [f"r{i}" for i in range(40)]
    labels = rng.integers(0, 4, size=40)
    networks = [Scores(ids, labels, rng.dirichlet(np.ones(4), size=40), CLASSES, f"n{k}") for k in range(3)]
    result = fusion.grid_search(networks, step=0.1)
    for point, weights in enumerate(result.grid):
        metrics = compute_metrics(fusion.fuse(networks, weights.astype(np.float64) / weights.sum()), topk=(1, 3))
        assert result.correct[point] == round(metrics.top(1) * 40)
        assert result.correct_secondary[point] == round(metrics.top(3) * 40)


def test_simplex_grid() -> None:
    grid = fusion.simplex_grid(3, 0.01)
    assert grid.shape == (5151, 3)
    np.testing.assert_allclose(grid.sum(axis=1), 1.0, atol=1e-6)
    assert len({tuple(np.round(row * 100).astype(int)) for row in grid}) == 5151
    np.testing.assert_array_equal(fusion.simplex_grid(2, 0.5), [[0, 1], [0.5, 0.5], [1, 0]])
    with pytest.raises(FusionError, match="does not divide 1 evenly"):
        fusion.simplex_grid(2, 0.03)
    with pytest.raises(FusionError, match="use a larger step"):
        fusion.simplex_grid(6, 0.01)


def test_misaligned_ids_are_refused_with_counts_and_examples() -> None:
    body = Scores(["a", "b", "c", "d", "e"], [0] * 5, np.full((5, 4), 0.25), CLASSES, "body")
    hands = Scores(["a", "b", "c", "x"], [0] * 4, np.full((4, 4), 0.25), CLASSES, "hands")
    with pytest.raises(FusionError) as error:
        fusion.fuse([body, hands], [0.5, 0.5])
    message = str(error.value)
    assert "6 ids in all" in message
    assert "'body' lacks 1 of them: 'x'" in message
    assert "'hands' lacks 2 of them: 'd', 'e'" in message
    with pytest.raises(FusionError, match="sample ids differ"):
        fusion.grid_search([body, hands], step=0.5)
    # Reordered but equal sets are aligned by id, not refused.
    shuffled = body.select(["e", "d", "c", "b", "a"]).renamed("body2")
    assert fusion.align([body, shuffled])[1].sample_ids.tolist() == ["a", "b", "c", "d", "e"]
    # The intersection is available on purpose.
    common = fusion.intersect([body, hands])
    assert [s.sample_ids.tolist() for s in common] == [["a", "b", "c"]] * 2


def test_fusion_refuses_bad_weights_labels_and_class_names() -> None:
    one = Scores(["a", "b"], [0, 1], np.full((2, 4), 0.25), CLASSES, "one")
    two = Scores(["a", "b"], [0, 2], np.full((2, 4), 0.25), CLASSES, "two")
    with pytest.raises(FusionError, match=r"labels disagree between 'one' and 'two' for 1 samples, e.g. 'b'"):
        fusion.fuse([one, two], [0.5, 0.5])
    with pytest.raises(FusionError, match=r"weights must sum to 1"):
        fusion.fuse([one, one.renamed("copy")], [0.5, 0.6])
    with pytest.raises(FusionError, match=r"expected 2 weights, got 3"):
        fusion.fuse([one, one.renamed("copy")], [0.2, 0.3, 0.5])
    with pytest.raises(FusionError, match=r">= 0"):
        fusion.fuse([one, one.renamed("copy")], [1.5, -0.5])
    other = Scores(["a", "b"], [0, 1], np.full((2, 3), 1 / 3), ("x", "y", "z"), "other")
    with pytest.raises(FusionError, match="class names differ"):
        fusion.fuse([one, other], [0.5, 0.5])
    with pytest.raises(FusionError, match="distinct names"):
        fusion.fuse([one, one], [0.5, 0.5])


# ---------------------------------------------------------------------------------------------
# Algorithm 1


def _row(best: int, second: int | None = None) -> list[float]:
    """Scores (4,) peaked at ``best`` (0.6), ``second`` next (0.3)."""
    row = [0.1 / 3] * 4 if second is None else [0.05] * 4
    row[best] = 0.6
    if second is not None:
        row[second] = 0.3
    total = sum(row)
    return [value / total for value in row]


def hand_rule_world() -> tuple[Scores, Scores, Scores, dict[str, str]]:
    """One sample per branch. Labels are all PICK (0) unless noted.

    body predicts via _row; a hand row is given only where that hand is valid.
    """
    samples = {
        # id: (label, body, left or None, right or None, expected case)
        "both-left-rest": (
            1, [0.4, 0.45, 0.1, 0.05], [0.45, 0.0, 0.0, 0.55], [0.45, 0.5, 0.0, 0.05], "both_valid/left_resting"
        ),
        "both-right-rest": (0, _row(0), _row(2, 0), _row(REST), "both_valid/right_resting"),
        "both-active": (0, _row(0), _row(2), _row(0), "both_valid/active"),
        "both-rest-both": (3, _row(REST), _row(REST), _row(REST), "both_valid/active"),
        "left-rest": (0, _row(0), _row(REST), None, "left_valid/left_resting"),
        "left-rest-body-rest": (3, _row(REST), _row(REST), None, "left_valid/active"),
        "left-active": (0, _row(0), _row(1), None, "left_valid/active"),
        "right-rest": (2, _row(2), None, _row(REST), "right_valid/right_resting"),
        "right-active": (0, _row(0), None, _row(2), "right_valid/active"),
        "no-hand": (0, _row(0), None, None, "no_hand_valid"),
    }
    body_ids = list(samples)
    left_ids = [s for s in body_ids if samples[s][2] is not None] + ["left-without-body"]
    right_ids = [s for s in body_ids if samples[s][3] is not None]
    labels = {s: samples[s][0] for s in body_ids} | {"left-without-body": 0}
    body = Scores(body_ids, [labels[s] for s in body_ids], [samples[s][1] for s in body_ids], CLASSES, "body")
    left = Scores(
        left_ids, [labels[s] for s in left_ids],
        [samples[s][2] for s in left_ids[:-1]] + [_row(0)], CLASSES, "left",
    )
    right = Scores(right_ids, [labels[s] for s in right_ids], [samples[s][3] for s in right_ids], CLASSES, "right")
    return body, left, right, {s: samples[s][4] for s in body_ids}


def test_algorithm1_sorts_every_branch() -> None:
    body, left, right, expected = hand_rule_world()
    cases = hand_rule.hand_rule_cases(body, left, right)
    assert "no-hand" not in cases.sample_ids.tolist()  # default: the thesis's extended set
    assert cases.excluded == {"hand_valid_without_body": 1, "no_hand_valid": 1}
    assert dict(zip(cases.sample_ids.tolist(), cases.case_names().tolist())) == {
        s: case for s, case in expected.items() if s != "no-hand"
    }
    kept = hand_rule.hand_rule_cases(body, left, right, no_hand_valid="body")
    assert dict(zip(kept.sample_ids.tolist(), kept.case_names().tolist()))["no-hand"] == "no_hand_valid"
    assert kept.excluded["no_hand_valid"] == 0


def test_algorithm1_fuses_each_branch_with_its_weights() -> None:
    body, left, right, _ = hand_rule_world()
    weights = HandRuleWeights()
    fused = hand_rule.hand_rule_fuse(hand_rule.hand_rule_cases(body, left, right, no_hand_valid="body"), weights)
    b, lh, rh = (dict(zip(s.sample_ids.tolist(), s.scores)) for s in (body, left, right))
    expect = {
        "both-left-rest": 0.5 * b["both-left-rest"] + 0.5 * rh["both-left-rest"],  # left hand dropped
        "both-right-rest": 0.6 * b["both-right-rest"] + 0.4 * lh["both-right-rest"],  # right hand dropped
        "both-active": 0.358 * b["both-active"] + 0.284 * lh["both-active"] + 0.358 * rh["both-active"],
        "both-rest-both": 0.358 * b["both-rest-both"] + 0.284 * lh["both-rest-both"] + 0.358 * rh["both-rest-both"],
        "left-rest": b["left-rest"],
        "left-rest-body-rest": 0.6 * b["left-rest-body-rest"] + 0.4 * lh["left-rest-body-rest"],
        "left-active": 0.6 * b["left-active"] + 0.4 * lh["left-active"],
        "right-rest": b["right-rest"],
        "right-active": 0.5 * b["right-active"] + 0.5 * rh["right-active"],
        "no-hand": b["no-hand"],
    }
    got = dict(zip(fused.sample_ids.tolist(), fused.scores))
    assert set(got) == set(expect)
    for sample_id, scores in expect.items():
        np.testing.assert_allclose(got[sample_id], scores, rtol=1e-6, err_msg=sample_id)
    # Dropping the resting left hand is what makes this sample right: with all three networks
    # PICK (the resting hand's second choice) would win over the true PLACE.
    assert fused.predictions[fused.sample_ids.tolist().index("both-left-rest")] == 1
    all_three = 0.358 * b["both-left-rest"] + 0.284 * lh["both-left-rest"] + 0.358 * rh["both-left-rest"]
    assert np.argmax(all_three) == 0


def test_algorithm1_refuses_unknown_rest_class_and_label_mismatch() -> None:
    body, left, right, _ = hand_rule_world()
    with pytest.raises(FusionError, match="rest class 'IDLE' is not a class of 'body'"):
        hand_rule.hand_rule_cases(body, left, right, rest_class="IDLE")
    wrong = Scores(right.sample_ids, (right.labels + 1) % 4, right.scores, CLASSES, "right")
    with pytest.raises(FusionError, match="labels disagree between 'body' and 'right'"):
        hand_rule.hand_rule_cases(body, left, wrong)


def test_algorithm1_search_finds_planted_weights_per_combination() -> None:
    both = _planted_samples((0.2, 0.3, 0.5))  # body, left, right on samples with both hands
    only_left = _planted_samples((0.7, 0.3))  # body, left
    only_right = _planted_samples((0.4, 0.6))  # body, right
    ids = lambda prefix, count: [f"{prefix}{i}" for i in range(count)]  # noqa: E731
    body = Scores(
        ids("both", 6) + ids("left", 4) + ids("right", 4), np.zeros(14, np.int64),
        np.concatenate([both[0], only_left[0], only_right[0]]), CLASSES, "body",
    )
    left = Scores(ids("both", 6) + ids("left", 4), np.zeros(10, np.int64), np.concatenate([both[1], only_left[1]]),
                  CLASSES, "left")
    right = Scores(ids("both", 6) + ids("right", 4), np.zeros(10, np.int64),
                   np.concatenate([both[2], only_right[1]]), CLASSES, "right")
    cases = hand_rule.hand_rule_cases(body, left, right)
    assert cases.counts()["both_valid/active"] == 6
    weights, results = hand_rule.hand_rule_search(cases, step=0.05)
    assert weights.body_left_right == pytest.approx((0.2, 0.3, 0.5))
    assert weights.body_left == pytest.approx((0.7, 0.3))
    assert weights.body_right == pytest.approx((0.4, 0.6))
    assert all(result.best_top1 == 1.0 for result in results.values())
    assert compute_metrics(hand_rule.hand_rule_fuse(cases, weights)).top1 == 1.0
    assert compute_metrics(hand_rule.hand_rule_fuse(cases, HandRuleWeights())).top1 < 1.0


# ---------------------------------------------------------------------------------------------
# experiments.fusion_search


def _write_network_scores(folder) -> dict[str, str]:
    """Five networks on 30 validation samples of 4 classes; the hand sets are partial, as in the thesis."""
    from jaxshift.evaluate import save_scores

    rng = np.random.default_rng(3)
    ids = np.array([f"s6_a{i % 4}_r{i // 4}" for i in range(30)])
    labels = np.arange(30) % 4
    left = rng.random(30) < 0.7
    right = rng.random(30) < 0.7
    keep = {"wholebody": left & right, "body": np.arange(30) != 5, "hands": left & right,
            "left_hand": left, "right_hand": right}
    paths = {}
    for name, mask in keep.items():
        rows = np.flatnonzero(mask)
        logits = rng.normal(size=(len(rows), 4)) + 1.5 * np.eye(4)[labels[rows]]
        probabilities = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
        path = folder / f"{name}.npz"
        save_scores(Scores(ids[rows], labels[rows], probabilities, CLASSES, name), path)
        paths[name] = str(path)
    return paths


def test_fusion_search_cli_writes_thesis_tables(tmp_path, monkeypatch, capsys) -> None:
    import json
    import sys

    import yaml

    from experiments import fusion_search

    paths = _write_network_scores(tmp_path)
    config = {
        "networks": {name: {"scores": path} for name, path in paths.items()},
        "search": {"step": 0.05},
        "out_dir": str(tmp_path / "out"),
    }
    (tmp_path / "fusion.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # CSV only: keeps the test fast
    assert fusion_search.main([str(tmp_path / "fusion.yaml")]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert [row["model"] for row in report["table_6_6"]] == ["wholebody", "body", "hands", "left hand", "right hand"]
    body_hands = report["table_6_7"]
    assert {row["num_samples"] for row in body_hands["rows"]} == {body_hands["num_samples"]}
    assert body_hands["search"]["grid_points"] == 21
    rule = report["table_6_8_rule"]
    assert sum(rule["cases"].values()) == rule["num_samples"] == rule["rows"][0]["num_samples"]
    assert rule["excluded"]["no_hand_valid"] + rule["num_samples"] == 29  # body has 29 samples
    assert report["table_6_8"][-1]["model"] == "body+left+right"
    assert report["table_6_8"][-1]["thesis"] == [76.54, 87.65]
    markdown = (tmp_path / "out" / "report.md").read_text()
    assert "Table 6.7" in markdown and "Table 6.8" in markdown and "weights tuned here" in markdown
    assert (tmp_path / "out" / "confusion" / "body_left_right.csv").exists()
    assert (tmp_path / "out" / "scores" / "left_hand.csv").exists()
    assert "matplotlib is not installed" in capsys.readouterr().err


def test_fusion_search_config_errors_name_the_field(tmp_path, capsys) -> None:
    from experiments import fusion_search

    (tmp_path / "bad.yaml").write_text("networks:\n  body: {scores: body.npz}\nbody_hands: {hands: hands}\n")
    assert fusion_search.main([str(tmp_path / "bad.yaml")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml:1" in err and "body_hands.hands names network 'hands'" in err


def _stream_scores(folder, samples: int, seed: int, prefix: str) -> dict[str, str]:
    """Four 'streams' on the same samples: joint and bone informative, the motions noise."""
    from jaxshift.evaluate import save_scores

    rng = np.random.default_rng(seed)
    ids = np.array([f"{prefix}{i:03d}" for i in range(samples)])
    labels = np.arange(samples) % 4
    paths = {}
    for name, signal in (("joint", 1.5), ("bone", 1.0), ("joint_motion", 0.0), ("bone_motion", 0.0)):
        logits = rng.normal(size=(samples, 4)) + signal * np.eye(4)[labels]
        probabilities = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
        path = folder / f"{prefix}{name}.npz"
        save_scores(Scores(ids, labels, probabilities, CLASSES, name), path)
        paths[name] = str(path)
    return paths


def test_ensembles_search_weights_on_held_out_samples_and_report_them_on_others(tmp_path, monkeypatch) -> None:
    import json
    import sys

    from experiments import fusion_search
    from jaxshift.config import build
    from jaxshift.evaluate import load_scores

    test = _stream_scores(tmp_path, 40, seed=1, prefix="test")
    held_out = _stream_scores(tmp_path, 24, seed=2, prefix="val")
    streams = ["joint", "bone", "joint_motion", "bone_motion"]
    config = {
        "networks": {name: {"scores": test[name], "search_scores": held_out[name]} for name in streams},
        "split": "xview_val", "subset": "test", "search_split": "xview_val", "search_subset": "val",
        "report_k": 2, "body_hands": None, "body_left_right": None,
        "ensembles": {"four": {"networks": streams, "weights": {"equal": [0.25] * 4}}},
        "search": {"step": 0.25, "secondary_k": 2},
        "out_dir": str(tmp_path / "out"),
    }
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    data = fusion_search.run(build(fusion_search.FusionSearchConfig, config))
    section = data["ensembles"]["four"]
    assert [row["model"] for row in section["rows"]] == streams + ["four (equal)", "four (searched)"]
    assert {row["num_samples"] for row in section["rows"]} == {40}
    searched = section["rows"][-1]
    assert searched["weights_from"] == "xview_val/val (24)" and not searched["tuned_on_these_samples"]
    # The weights are the held-out samples' best, not the reported samples' best ...
    val_scores = [load_scores(held_out[name]).renamed(name) for name in streams]
    test_scores = [load_scores(test[name]).renamed(name) for name in streams]
    on_val = fusion.grid_search(val_scores, step=0.25, secondary_k=2)
    assert section["search"]["best_weights"] == dict(zip(streams, on_val.best_weights))
    assert section["search"]["held_out"] and section["search"]["num_samples"] == 24
    # ... and the searched row's accuracy is those weights applied to the reported samples.
    expected = compute_metrics(fusion.fuse(test_scores, hand_rule.renormalised(on_val.best_weights)), topk=(1, 2))
    assert searched["top1"] == pytest.approx(100 * expected.top1)
    equal = compute_metrics(fusion.fuse(test_scores, [0.25] * 4), topk=(1,))
    assert section["rows"][4]["top1"] == pytest.approx(100 * equal.top1)
    markdown = (tmp_path / "out" / "report.md").read_text()
    assert "## Ensemble four: joint + bone + joint_motion + bone_motion" in markdown
    assert "held out from the reported ones" in markdown and "## Single networks" in markdown
    assert json.loads((tmp_path / "out" / "report.json").read_text())["ensembles"]["four"]["num_samples"] == 40

    # Without search samples the search runs on the reported samples, and its row says so.
    plain = {key: value for key, value in config.items() if key not in ("search_split", "search_subset")}
    plain["networks"] = {name: {"scores": test[name]} for name in streams}
    section = fusion_search.run(build(fusion_search.FusionSearchConfig, plain))["ensembles"]["four"]
    assert section["rows"][-1]["tuned_on_these_samples"] and not section["search"]["held_out"]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"search_subset": "test"}, "search_split/search_subset are the reported samples"),
        ({"search_subset": None}, "give search_split and search_subset together"),
        ({"networks": {"joint": {"scores": "j.npz"}, "bone": {"scores": "b.npz", "search_scores": "bv.npz"}}},
         r"networks \['joint'\] come from scores files: give each its search_scores"),
        ({"ensembles": {"two": {"networks": ["joint", "hand"]}}}, "ensembles.two.networks names network 'hand'"),
        ({"ensembles": {"two": {"networks": ["joint", "bone"], "weights": {"equal": [0.5, 0.6]}}}},
         "weights.equal: weights must sum to 1"),
        ({"ensembles": {"one": {"networks": ["joint"]}}}, "an ensemble needs at least two networks"),
    ],
)
def test_ensemble_config_errors(change, message) -> None:
    from experiments import fusion_search
    from jaxshift.config import ConfigError, build

    config = {
        "networks": {"joint": {"scores": "j.npz", "search_scores": "jv.npz"},
                     "bone": {"scores": "b.npz", "search_scores": "bv.npz"}},
        "split": "xview_val", "subset": "test", "search_split": "xview_val", "search_subset": "val",
        "body_hands": None, "body_left_right": None,
        "ensembles": {"two": {"networks": ["joint", "bone"], "weights": {"equal": [0.5, 0.5]}}},
    } | change
    with pytest.raises(ConfigError, match=message):
        build(fusion_search.FusionSearchConfig, config)


# ----------------------------------------------------------------------------------------------
# Coverage-weighted fusion


def _coverage_world() -> tuple[list[Scores], list[dict[str, float]]]:
    """Three networks over 4 samples: 'a' sees s0-s2, 'b' sees s1-s2, 'c' sees s2; s3 is seen by none."""
    names = ("a", "b", "c")
    classes = ("x", "y")
    table = {
        "a": {"s0": [0.9, 0.1], "s1": [0.6, 0.4], "s2": [0.55, 0.45]},
        "b": {"s1": [0.2, 0.8], "s2": [0.3, 0.7]},
        "c": {"s2": [0.0, 1.0]},
    }
    labels = {"s0": 0, "s1": 1, "s2": 1}
    scores = [Scores(np.array(list(table[n])), np.array([labels[s] for s in table[n]]),
                     np.array(list(table[n].values()), np.float32), classes, n) for n in names]
    coverage = [{"s0": 1.0, "s1": 0.5, "s2": 1.0}, {"s1": 1.0, "s2": 0.25}, {"s2": 0.1}]
    return scores, coverage


def test_coverage_fusion_weights_each_network_by_what_it_saw() -> None:
    assert coverage_fusion.sample_coverage(np.array([[[True, False]], [[True, True]]])) == 0.75
    filled = np.array([[[False, False]], [[True, False]]])
    assert coverage_fusion.sample_coverage(np.array([[[True, False]], [[True, True]]]), filled) == 0.5
    scores, coverage = _coverage_world()
    cases = coverage_fusion.coverage_cases(scores, coverage, sample_ids=["s0", "s1", "s2", "s3"], labels=np.array([0, 1, 1, 0]))
    np.testing.assert_array_equal(cases.decided, [True, True, True, False])
    fused = coverage_fusion.coverage_fuse(cases, (0.5, 0.5, 0.0))
    assert fused.sample_ids.tolist() == ["s0", "s1", "s2"]
    # s1: a 0.5*0.5*[0.6, 0.4] + b 0.5*1*[0.2, 0.8] = [0.25, 0.5]; s2: [0.275 + 0.0375, 0.225 + 0.0875]
    np.testing.assert_allclose(fused.scores, [[0.45, 0.05], [0.25, 0.5], [0.3125, 0.3125]], rtol=1e-6)
    result = coverage_fusion.coverage_search(cases, step=0.5)
    assert result.num_samples == 3 and result.best_top1 == 1.0


def test_coverage_fusion_refuses_what_it_cannot_weigh() -> None:
    scores, coverage = _coverage_world()
    with pytest.raises(FusionError, match="'b' has no coverage for 1"):
        coverage_fusion.coverage_cases(scores, [coverage[0], {"s1": 1.0}, coverage[2]])
    with pytest.raises(FusionError, match="within"):
        coverage_fusion.coverage_cases(scores, [coverage[0], coverage[1], {"s2": 1.5}])
    with pytest.raises(FusionError, match="labels of 'a' disagree"):
        coverage_fusion.coverage_cases(scores, coverage, sample_ids=["s0", "s1", "s2"], labels=np.array([1, 1, 1]))


def test_fusion_search_reports_the_coverage_fusion(tmp_path) -> None:
    from experiments import fusion_search
    from jaxshift.config import build
    from jaxshift.dataset import DatasetInfo, make_sequence, write_dataset

    scores, coverage = _coverage_world()
    # coverage is read from each network's dataset: write one per network whose masks give it
    for network, seen in zip(("a", "b", "c"), coverage):
        sequences = []
        for sample_id, share in seen.items():
            mask = np.zeros((4, 1, 12), bool)
            mask.reshape(-1)[: int(share * 48)] = True
            mask[0, 0, 0] = True
            sequences.append(make_sequence(sample_id, np.zeros((4, 1, 12, 3)), mask, subject=6))
        write_dataset(tmp_path / f"{network}.h5", sequences, DatasetInfo("hand", 1, ("x", "y")),
                      {"subjects": ["val"] * len(sequences)})
    config = build(fusion_search.FusionSearchConfig, {
        "networks": {n: {"checkpoint": "unused.ckpt", "dataset": str(tmp_path / f"{n}.h5")} for n in "abc"},
        "body_hands": None, "body_left_right": None, "search": {"step": 0.5},
        "coverage_fusion": {"networks": ["a", "b", "c"], "weights": [0.5, 0.5, 0.0]},
    })
    measured = fusion_search.network_coverage(config)
    assert measured["b"] == {"s1": 1.0, "s2": 0.25} and measured["c"] == {"s2": 4 / 48}
    report = fusion_search.fusion_report({s.name: s for s in scores}, config, coverage=measured)
    section = report["coverage_fusion"]
    assert section["decided"] == 3 and [row["num_samples"] for row in section["rows"]] == [3, 3]
    assert section["rows"][1]["top1"] == 100.0 and section["rows"][1]["tuned_on_these_samples"]
    assert "3 of 3 samples decided" in "\n".join(fusion_search.report_markdown(report))
    with pytest.raises(ValueError, match="coverage_fusion.networks \\['a'\\] come from scores files"):
        build(fusion_search.FusionSearchConfig, {"networks": {"a": {"scores": "a.npz"}}, "body_hands": None,
                                                 "body_left_right": None, "coverage_fusion": {"networks": ["a"]}})
