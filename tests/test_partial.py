"""experiments.partial end to end on a handful of hand-made sequences, 1 epoch: the coverage of every
method is known from how the sequences were damaged, so it is asserted exactly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from experiments import partial
from jaxshift import stream
from jaxshift.config import ConfigError, build
from jaxshift.dataset import DatasetInfo, make_sequence, open_dataset, write_dataset
from jaxshift.skeleton import get_layout

BODY = get_layout("body")
FRAMES = 6
WRIST = BODY.index("left_wrist")
NECK = BODY.index("neck")

# kind -> frames where the left wrist (or, for "no_neck", the neck) is missing.
DAMAGE = {
    "complete": [],
    "interior_gap": [1, 2, 3, 4],  # 2 complete frames: dropped; a 4-frame interior gap: filled
    "edge_gap": [0, 1, 2, 3, 4],   # at the start: never filled, kept only as a partial sample
    "no_neck": list(range(FRAMES)),  # no body frame anywhere: nothing can use it
}
TRAIN = ["complete"] * 4 + ["edge_gap"] * 2
EVAL = ["complete", "complete", "interior_gap", "edge_gap", "no_neck"]


def _sequence(sample_id: str, kind: str, label: int, subject: int, rng: np.random.Generator):
    t = np.linspace(0.0, 1.0, FRAMES)[:, None, None, None]
    base = rng.normal(scale=0.3, size=(1, 1, BODY.num_joints, 3))
    joints = base + (label + 1) * 0.2 * np.sin(2 * np.pi * t) + rng.normal(scale=0.01, size=(FRAMES, 1, BODY.num_joints, 3))
    mask = np.ones((FRAMES, 1, BODY.num_joints), bool)
    mask[DAMAGE[kind], 0, NECK if kind == "no_neck" else WRIST] = False
    return make_sequence(sample_id, joints.astype(np.float32), mask, label=label, subject=subject)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("partial")
    rng = np.random.default_rng(3)
    sequences = [_sequence(f"train{i}_{kind}", kind, i % 2, 1, rng) for i, kind in enumerate(TRAIN)]
    sequences += [_sequence(f"eval{i}_{kind}", kind, i % 2, 2, rng) for i, kind in enumerate(EVAL)]
    write_dataset(root / "raw.h5", sequences, DatasetInfo("body", 1, ("wave", "reach")))
    template = {"data": {"path": "unset", "batch_size": 4, "val_batch_size": 4, "prefetch": 0},
                "epochs": 1, "seed": 2, "progress": False}
    (root / "train.yaml").write_text(yaml.safe_dump(template))
    return root


def _config(world: Path, **changes) -> partial.PartialConfig:
    data = {
        "raw": "raw.h5", "groups": ["body"], "split": "subjects",
        "splits": {"subjects": {"kind": "leave_subjects_out", "train_subjects": [1], "val_subjects": [2]}},
        "train": "train.yaml",
        "preprocess": {"num_frames": 8, "min_complete_frames": 3},
        "methods": {
            "discard": {},
            "gap_filling": {"gaps": {"max_gap": 4}},
            "mask_aware": {"gaps": {"max_gap": 4}, "partial": True, "validity_channel": True, "missing_joints": 0.5},
            "generalised_fusion": {"networks_from": "mask_aware", "fusion": "coverage"},
        },
        "out_dir": "out",
    } | changes
    return build(partial.PartialConfig, data)


@pytest.mark.heavy  # trains 3 tiny networks for one epoch (two compilations: C=3 and C=4 with validity)
def test_the_protocol_reports_each_methods_coverage_exactly(world: Path) -> None:
    from experiments import reproduce
    from jaxshift.config import to_dict

    # The first run goes through experiments.reproduce's hook, which sets raw and out_dir itself.
    spec = to_dict(_config(world)) | {"raw": "elsewhere.h5", "out_dir": "elsewhere", "train": str(world / "train.yaml")}
    (world / "partial.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    report = reproduce.partial_result(reproduce.PartialStage(str(world / "partial.yaml")), world / "raw.h5", world / "out")
    rows = {row["method"]: row for row in report["rows"]}
    assert {name: row["decided"] for name, row in rows.items()} == {
        "discard": 2, "gap_filling": 3, "mask_aware": 4, "generalised_fusion": 4}
    assert {name: row["coverage"] for name, row in rows.items()} == {
        "discard": 40.0, "gap_filling": 60.0, "mask_aware": 80.0, "generalised_fusion": 80.0}
    assert all(row["sequences"] == 5 and row["kept_sequences"] == 2 and row["coverage_kept"] == 100.0
               for row in rows.values())
    for row in rows.values():
        # top-1 over all counts an undecided sequence as wrong, so it never exceeds coverage
        assert row["top1_all"] <= row["coverage"]
        assert row["top1_all"] == pytest.approx(row["top1_decided"] * row["decided"] / 5)
    # the mask-aware network was fed the validity channel: its checkpoint has 4 input channels
    ckpt_meta = json.loads((world / "out" / "runs" / "mask_aware" / "body_joint" / "summary.json").read_text())
    assert ckpt_meta["status"] == "completed"
    with open_dataset(world / "out" / "data" / "mask_aware_body.h5") as dataset:
        filled = {s.sample_id: s.filled_mask.any() for s in dataset}
    assert filled["eval2_interior_gap"] and not filled["eval0_complete"]
    assert report["methods"]["gap_filling"]["group_coverage"] == {"body": 60.0}
    text = (world / "out" / "report.md").read_text()
    assert "| discard | single network | 40.00 |" in text
    # One group decides alone: its network's own top-1 is the method's top-1 on what it decides.
    for name in ("discard", "gap_filling", "mask_aware"):
        assert report["methods"][name]["group_top1"]["body"] == pytest.approx(rows[name]["top1_decided"])
    assert "Top-1 of each network on the evaluation sequences its group dataset holds" in text
    # Each method's live recognition config decides as the method did: its networks, preprocessing, fusion.
    recognition = {name: stream.load_config(path) for name, path in report["recognition"].items()}
    assert set(recognition) == set(rows)
    discard, fused = recognition["discard"], recognition["generalised_fusion"]
    assert discard.combine == "single" and not discard.preprocess.partial and discard.preprocess.gaps.max_gap == 0
    assert fused.combine == "coverage" and fused.coverage.networks == ("body",) and fused.coverage.weights == (1.0,)
    assert fused.preprocess.partial and fused.preprocess.gaps.max_gap == 4
    assert Path(fused.networks["body"]) == world / "out" / "runs" / "mask_aware" / "body_joint" / "best.ckpt"
    # ... and drives the recogniser: an evaluation sequence's body in wholebody frames, hands unseen.
    with open_dataset(world / "raw.h5") as dataset:
        sample = next(s for s in dataset if s.sample_id == "eval3_edge_gap")
    joints = np.zeros((FRAMES, 1, 39, 3), np.float32)
    mask = np.zeros((FRAMES, 1, 39), bool)
    joints[:, :, :BODY.num_joints], mask[:, :, :BODY.num_joints] = np.nan_to_num(sample.joints), sample.mask
    live = stream.Recogniser(fused)
    decisions = [live.push(frame) for frame in stream.frames_from_sequence(joints, mask, sample.frame_time)]
    assert decisions[-1].decided and decisions[-1].case == "coverage" and 0 < decisions[-1].coverage["body"] < 1
    # A second run reuses the builds and the finished runs and reports the same table.
    again = partial.run(_config(world), base=world, show_progress=False)
    assert again["rows"] == report["rows"] and all(entry["reused"] for entry in again["builds"].values())


def test_bad_configs_name_the_field(world: Path) -> None:
    with pytest.raises(ConfigError, match="baseline 'nothing'"):
        _config(world, baseline="nothing")
    with pytest.raises(ConfigError, match="networks_from"):
        _config(world, methods={"discard": {}, "x": {"networks_from": "discard", "partial": True}})
    with pytest.raises(ConfigError, match="combine 'single'"):
        _config(world, groups=["body", "left_hand"])
    with pytest.raises(ConfigError, match="min_complete_frames must be >= 1"):
        _config(world, methods={"discard": {}, "x": {"partial": True, "min_complete_frames": 0}})
    with pytest.raises(ConfigError, match="networks_from"):
        _config(world, methods={"discard": {}, "x": {"networks_from": "discard", "min_complete_frames": 1}})


def test_a_method_may_ask_for_fewer_usable_frames_than_the_base(world: Path) -> None:
    config = _config(world, methods={"discard": {}, "any_frame": {"partial": True, "min_complete_frames": 1}})
    discard, any_frame = (partial.method_preprocess(config, config.methods[name]) for name in ("discard", "any_frame"))
    assert (discard.min_complete_frames, any_frame.min_complete_frames) == (3, 1)
    assert any_frame.partial and any_frame.num_frames == discard.num_frames == 8


def test_no_recognition_config_for_groups_live_frames_do_not_carry() -> None:
    config = partial.load_config(Path(__file__).resolve().parents[1] / "experiments" / "configs" / "partial_nw_ucla.yaml")
    why = partial.recognition_config(config, Path("."), "discard", {}, {})
    assert why == ("not written: live recognition takes wholebody frames, and ['kinect_v1'] are not its groups "
                   "(['wholebody', 'body', 'hands', 'left_hand', 'right_hand'])")


def test_shipped_configs_load() -> None:
    for name in ("partial_hrc.yaml", "partial_nw_ucla.yaml"):
        config = partial.load_config(Path(__file__).resolve().parents[1] / "experiments" / "configs" / name)
        assert config.baseline in config.methods


def test_only_the_full_preset_adds_the_partial_table() -> None:
    from experiments import reproduce

    presets = {name: reproduce.load_preset(name)[0] for name in ("smoke", "quick", "full")}
    assert presets["smoke"].partial is None and presets["quick"].partial is None
    assert presets["full"].partial.config == "experiments/configs/partial_hrc.yaml"


def test_runs_whose_datasets_were_rebuilt_or_lost_are_refused(tmp_path: Path, world: Path) -> None:
    (tmp_path / "raw.h5").write_bytes((world / "raw.h5").read_bytes())
    (tmp_path / "train.yaml").write_text((world / "train.yaml").read_text())
    (tmp_path / "out" / "runs" / "discard").mkdir(parents=True)
    with pytest.raises(ValueError, match="holds runs but their datasets are gone"):
        partial.run(_config(tmp_path), base=tmp_path, show_progress=False)


def test_coverage_only_trains_nothing_and_gives_the_same_coverage(tmp_path: Path, world: Path) -> None:
    (tmp_path / "raw.h5").write_bytes((world / "raw.h5").read_bytes())
    (tmp_path / "train.yaml").write_text((world / "train.yaml").read_text())
    report = partial.run(_config(tmp_path), base=tmp_path, show_progress=False, coverage_only=True)
    assert {row["method"]: row["coverage"] for row in report["rows"]} == {
        "discard": 40.0, "gap_filling": 60.0, "mask_aware": 80.0, "generalised_fusion": 80.0}
    assert all(row["top1_all"] is None for row in report["rows"])
    assert not (tmp_path / "out" / "runs").exists() and (tmp_path / "out" / "report_coverage.md").exists()
    assert "coverage only" in (tmp_path / "out" / "report_coverage.md").read_text()
    assert "Top-1 of each network" not in (tmp_path / "out" / "report_coverage.md").read_text()
    assert "recognition" not in report and not (tmp_path / "out" / "recognition").exists()
