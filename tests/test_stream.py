"""Live recognition: a recorded sequence replayed frame by frame decides as the offline path (build,
score_checkpoint, fusion) does on the same windows; unknown windows; refused input; the options."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import jax
import numpy as np
import pytest

from data_tools.build import BuildConfig, SourceConfig, build_datasets
from jaxshift import checkpoint, coverage_fusion, fusion, hand_rule, model, stream
from jaxshift.config import ConfigError, build, to_dict
from jaxshift.dataset import DatasetInfo, make_sequence, open_dataset, write_dataset
from jaxshift.scoring import score_checkpoint
from jaxshift.gaps import GapConfig
from jaxshift.preprocess import PreprocessConfig
from jaxshift.realtime import Network
from jaxshift.skeleton import get_layout

CLASSES = ("REST", "WAVE", "POINT")
GROUPS = ("body", "left_hand", "right_hand", "hands")
FRAMES = 8  # the networks' T
WINDOW = 12  # frames in the live window
PREPROCESS = PreprocessConfig(num_frames=FRAMES, min_complete_frames=3)
# Partial skeletons: short gaps filled, a briefly lost hand re-attached, incomplete frames kept.
PARTIAL = PreprocessConfig(num_frames=FRAMES, min_complete_frames=3, partial=True,
                           gaps=GapConfig(max_gap=2, reattach_hands=True, max_hand_gap=3))
WHOLEBODY = get_layout("wholebody")
LEFT = list(WHOLEBODY.groups["left_hand"])
RIGHT = list(WHOLEBODY.groups["right_hand"])


def recording(num_frames: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A moving wholebody person: joints (T, 1, 39, 3), mask (T, 1, 39), frame_time (T,) at ~30 fps.
    Both hands seen in frames 0-14, the left only in 15-27, neither from 28 on."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.3, size=(39, 3))
    base[1] = (0.0, 0.0, 1.5)  # neck
    base[8] = (0.0, 0.0, 1.0)  # pelvis
    base[5], base[2] = (-0.2, 0.0, 1.45), (0.2, 0.0, 1.45)  # shoulders
    t = np.arange(num_frames)
    motion = 0.05 * np.sin(0.3 * t)[:, None, None] * rng.normal(size=(1, 39, 3))
    joints = (base[None] + motion + rng.normal(scale=0.01, size=(num_frames, 39, 3)))[:, None].astype(np.float32)
    mask = np.ones((num_frames, 1, 39), bool)
    mask[15:, 0, RIGHT] = False
    mask[28:, 0, LEFT] = False
    frame_time = 0.5 + t / 30.0 + rng.uniform(0, 0.004, num_frames)  # jittered clock
    return joints, mask, frame_time


def save_network(path: Path, group: str, seed: int, *, stream: str = "joint", validity: bool = False) -> Path:
    """An untrained network of ``group``'s layout with spread shift positions, saved as a checkpoint
    whose meta records its stream and validity channel (shared with tests/test_recognize.py)."""
    config = model.ModelConfig(num_classes=len(CLASSES), num_joints=get_layout(group).num_joints,
                               in_channels=3 + int(validity))
    params, state = model.init(jax.random.PRNGKey(seed), config)
    # Spread the shift positions as trained networks have them, so the temporal shift is exercised.
    rng = np.random.default_rng(seed)
    params = jax.tree_util.tree_map_with_path(
        lambda key, value: rng.uniform(-3, 3, value.shape).astype(np.float32)
        if str(key[-1]) in ("['ypos']", "['xpos']") else value, params)
    meta = {"model_config": {"num_classes": len(CLASSES), "num_joints": config.num_joints,
                             "in_channels": config.in_channels},
            "layout": group, "class_names": list(CLASSES), "stream": stream,
            "train_config": {"data": {"validity_channel": validity}}}
    return checkpoint.save(path, params=params, state=state, meta=meta)


def partial_recording() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`recording` with joints lost as a pose stack loses them: the right hand for 2 frames
    (re-attached), a left finger joint every 4th frame (interpolated), a right fingertip over frames
    8-19 and a knee over 20-29 (too long to fill: the frames stay incomplete)."""
    joints, mask, frame_time = recording()
    mask = mask.copy()
    mask[4:6, 0, RIGHT] = False
    mask[::4, 0, LEFT[3]] = False
    mask[8:20, 0, RIGHT[-1]] = False
    mask[20:30, 0, 10] = False
    return joints, mask, frame_time


def offline_windows(tmp_path: Path, prefix: str, checkpoints: dict[str, str], groups: tuple[str, ...],
                    frames: tuple[np.ndarray, np.ndarray, np.ndarray], preprocess: PreprocessConfig) -> dict:
    """Every live window of a recording built as a raw sample with data_tools.build (group datasets
    ``prefix{group}.h5``), and each group's offline scores (jaxshift.scoring)."""
    joints, mask, frame_time = frames
    windows = [make_sequence(f"w{k:02d}", joints[max(0, k - WINDOW + 1):k + 1], mask[max(0, k - WINDOW + 1):k + 1],
                             frame_time[max(0, k - WINDOW + 1):k + 1], label=0) for k in range(len(frame_time))]
    raw = write_dataset(tmp_path / f"{prefix}windows.h5", windows, DatasetInfo("wholebody", 1, CLASSES, "test windows"))
    build_datasets(BuildConfig(SourceConfig(str(raw)), str(tmp_path / f"{prefix}{{group}}.h5"), groups=groups,
                               preprocess=preprocess), show_progress=False)
    return {group: score_checkpoint(checkpoints[group], tmp_path / f"{prefix}{group}.h5", batch_size=8, name=group)
            for group in groups}


@lru_cache(maxsize=None)
def world(tmp: str) -> dict:
    """Checkpoints, the recording, and the offline scores of every live window (built with
    data_tools.build from the windows as raw samples, scored with jaxshift.evaluate)."""
    tmp_path = Path(tmp)
    checkpoints = {group: str(save_network(tmp_path / f"{group}.ckpt", group, seed))
                   for seed, group in enumerate(GROUPS)}
    frames = recording()
    offline = offline_windows(tmp_path, "", checkpoints, GROUPS, frames, PREPROCESS)
    return {"checkpoints": checkpoints, "recording": frames, "offline": offline, "tmp": tmp_path}


@pytest.fixture(scope="module")
def shared_world(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return world(str(tmp_path_factory.mktemp("stream")))


def config_dict(shared_world: dict, combine: str, **extra: object) -> dict:
    """A recognition config as fusion_search writes it: preprocessing read from a group dataset."""
    with open_dataset(shared_world["tmp"] / "body.h5") as dataset:
        recorded = dataset.info.preprocess
    data = {"networks": shared_world["checkpoints"], "preprocess": recorded, "window": {"frames": WINDOW},
            "combine": combine}
    if combine == "body_left_right":
        data["body_left_right"] = {"rest_class": "REST", "no_hand_valid": "exclude",
                                   "weights": {"body_left": [0.7, 0.3], "body_right": [0.5, 0.5],
                                               "body_left_right": [0.4, 0.3, 0.3]}}
    if combine == "body_hands":
        data["body_hands"] = {"weights": [0.6, 0.4]}
    return data | extra


@lru_cache(maxsize=None)
def _recogniser(tmp: str, combine: str) -> stream.Recogniser:
    data = config_dict(world(tmp), combine, **({"single": "body"} if combine == "single" else {}))
    return stream.Recogniser(build(stream.RecognitionConfig, data))


def recogniser(shared_world: dict, combine: str) -> stream.Recogniser:
    return _recogniser(str(shared_world["tmp"]), combine)


def replay(recogniser: stream.Recogniser, shared_world: dict) -> list[stream.Decision]:
    live = recogniser.stream()
    return [live.push(frame) for frame in stream.frames_from_sequence(*shared_world["recording"])]


def test_the_build_records_its_preprocessing(shared_world: dict) -> None:
    with open_dataset(shared_world["tmp"] / "left_hand.h5") as dataset:
        assert dataset.info.preprocess == to_dict(PREPROCESS)


def test_replay_decides_as_the_offline_hand_rule(shared_world: dict) -> None:
    decisions = replay(recogniser(shared_world, "body_left_right"), shared_world)
    offline = shared_world["offline"]
    cases = hand_rule.hand_rule_cases(offline["body"], offline["left_hand"], offline["right_hand"], rest_class="REST")
    weights = hand_rule.HandRuleWeights((0.7, 0.3), (0.5, 0.5), (0.4, 0.3, 0.3))
    fused = hand_rule.hand_rule_fuse(cases, weights)
    expected = dict(zip(cases.sample_ids.tolist(), range(len(cases))))
    decided = [k for k, d in enumerate(decisions) if d.decided]
    # The windows the build keeps with a hand valid are exactly the ones decided live.
    assert [f"w{k:02d}" for k in decided] == sorted(expected)
    seen_cases = set()
    for k in decided:
        decision, row = decisions[k], expected[f"w{k:02d}"]
        np.testing.assert_allclose(decision.fused, fused.scores[row], atol=1e-5)
        assert decision.label == CLASSES[int(np.argmax(fused.scores[row]))]
        assert decision.case == cases.case_names()[row]
        assert decision.valid == {"body": True, "left_hand": bool(cases.left_valid[row]),
                                  "right_hand": bool(cases.right_valid[row])}
        for name in ("body", "left_hand", "right_hand"):
            if decision.valid[name]:
                np.testing.assert_allclose(decision.scores[name], offline[name].select([f"w{k:02d}"]).scores[0],
                                           atol=1e-5)
        seen_cases.add(decision.case.split("/")[0])
    assert seen_cases == {"both_valid", "left_valid"}
    joints, mask, frame_time = shared_world["recording"]
    assert decisions[20].span == (pytest.approx(frame_time[9]), pytest.approx(frame_time[20]))
    assert decisions[20].frames == WINDOW


def test_replay_unknown_windows_say_why(shared_world: dict) -> None:
    decisions = replay(recogniser(shared_world, "body_left_right"), shared_world)
    # Two frames cannot make 3 complete body frames; from frame 37 on the window holds < 3 left-hand frames.
    for k in (0, 1):
        assert decisions[k].label == "unknown" and decisions[k].case == "body_invalid"
        assert "fewer than" not in decisions[k].reason and "need >= 3" in decisions[k].reason
        assert decisions[k].fused is None and decisions[k].class_index is None
    for decision in decisions[37:]:
        assert decision.label == "unknown" and decision.case == "no_hand_valid"
        assert "neither hand is valid" in decision.reason


def test_no_hand_valid_body_falls_back_to_the_body(shared_world: dict) -> None:
    data = config_dict(shared_world, "body_left_right")
    data["body_left_right"]["no_hand_valid"] = "body"
    rule = build(stream.RecognitionConfig, data)
    decisions = replay(recogniser(shared_world, "body_left_right").reconfigured(rule), shared_world)
    body = shared_world["offline"]["body"]
    assert decisions[38].case == "no_hand_valid" and decisions[38].label != "unknown"
    np.testing.assert_allclose(decisions[38].fused, body.select(["w38"]).scores[0], atol=1e-5)


def test_single_network_replay(shared_world: dict) -> None:
    decisions = replay(recogniser(shared_world, "single"), shared_world)
    body = shared_world["offline"]["body"]
    assert [k for k, d in enumerate(decisions) if d.decided] == [int(s[1:]) for s in sorted(body.sample_ids)]
    for sample_id, scores in zip(body.sample_ids, body.scores):
        decision = decisions[int(sample_id[1:])]
        np.testing.assert_allclose(decision.fused, scores, atol=1e-5)
        assert decision.case == "single" and list(decision.scores) == ["body"]


def test_body_hands_replay_is_the_weighted_sum_where_both_are_valid(shared_world: dict) -> None:
    decisions = replay(recogniser(shared_world, "body_hands"), shared_world)
    body, hands = fusion.intersect([shared_world["offline"]["body"], shared_world["offline"]["hands"]])
    fused = fusion.fuse([body, hands], (0.6, 0.4))
    decided = {f"w{k:02d}" for k, d in enumerate(decisions) if d.decided}
    assert decided == set(fused.sample_ids.tolist()) and decided
    for sample_id, scores in zip(fused.sample_ids, fused.scores):
        np.testing.assert_allclose(decisions[int(sample_id[1:])].fused, scores, atol=1e-5)
    # From frame 24 on the window holds < 3 frames with the right hand, so hands is invalid.
    assert decisions[24].case == "hands_invalid" and decisions[24].valid == {"body": True, "hands": False}


def test_a_bone_network_with_a_validity_channel_is_fed_as_its_training_loader_fed_it(shared_world: dict) -> None:
    tmp = shared_world["tmp"]
    path = save_network(tmp / "body_bone.ckpt", "body", seed=7, stream="bone", validity=True)
    offline = score_checkpoint(path, tmp / "body.h5", batch_size=8)
    data = config_dict(shared_world, "single", single="bone")
    data["networks"] = {"bone": str(path)}
    live = stream.Recogniser(build(stream.RecognitionConfig, data))
    assert live.inputs == {"bone": ("bone", True)}
    decisions = replay(live, shared_world)
    for sample_id, scores in zip(offline.sample_ids, offline.scores):
        np.testing.assert_allclose(decisions[int(sample_id[1:])].fused, scores, atol=1e-5)
    window = make_sequence("w", *(a[:WINDOW] for a in shared_world["recording"]))
    x = live.model_input("bone", window)
    assert x.shape == (1, 1, FRAMES, 15, 4) and np.all(x[..., 3] == 1)  # complete: validity all ones
    assert np.all(x[0, 0, :, 1, :3] == 0) and np.any(x[0, 0, :, 0, :3] != 0)  # the neck (root) has no bone


def test_coverage_replay_of_partial_skeletons_decides_as_the_offline_coverage_fusion(shared_world: dict) -> None:
    # The same machinery live and offline: gap filling, partial frames and the coverage weighting.
    from experiments.fusion_search import dataset_coverage

    tmp, checkpoints = shared_world["tmp"], shared_world["checkpoints"]
    groups, weights = ("body", "left_hand", "right_hand"), (0.5, 0.3, 0.2)
    frames = partial_recording()
    offline = offline_windows(tmp, "partial_", checkpoints, groups, frames, PARTIAL)
    seen = [dataset_coverage(tmp / f"partial_{group}.h5", None, None) for group in groups]
    ids = [f"w{k:02d}" for k in range(len(frames[2]))]
    cases = coverage_fusion.coverage_cases([offline[g] for g in groups], seen, sample_ids=ids, labels=np.zeros(len(ids)))
    fused = coverage_fusion.coverage_fuse(cases, weights)
    data = {"networks": {g: checkpoints[g] for g in groups}, "preprocess": to_dict(PARTIAL),
            "window": {"frames": WINDOW}, "combine": "coverage",
            "coverage": {"networks": list(groups), "weights": list(weights)}}
    live = stream.Recogniser(build(stream.RecognitionConfig, data))
    decisions = [live.push(frame) for frame in stream.frames_from_sequence(*frames)]
    assert [k for k, d in enumerate(decisions) if d.decided] == [int(s[1:]) for s in fused.sample_ids]
    for row, sample_id in enumerate(fused.sample_ids):
        decision = decisions[int(sample_id[1:])]
        np.testing.assert_allclose(decision.fused, fused.scores[row], atol=1e-5)
        assert decision.case == "coverage"
        for network, group in enumerate(groups):
            assert decision.coverage[group] == pytest.approx(float(cases.select([sample_id]).coverage[network, 0]))
    coverages = np.array([[d.coverage[g] for g in groups] for d in decisions])
    # Partly seen groups take part with less weight; a hand that is gone counts 0.
    assert np.any((coverages > 0) & (coverages < 1), axis=0).all()
    assert decisions[-1].coverage["right_hand"] == 0.0 and not decisions[-1].valid["right_hand"]
    assert decisions[0].label == "unknown" and decisions[0].case == "none_valid"
    assert "no network saw its joint group (body: " in decisions[0].reason
    assert decisions[20].to_dict()["coverage"] == {g: pytest.approx(decisions[20].coverage[g]) for g in groups}


def test_window_in_seconds_and_timestamps_must_increase(shared_world: dict) -> None:
    data = config_dict(shared_world, "single", single="body", window={"seconds": 0.2})
    live = recogniser(shared_world, "single").reconfigured(build(stream.RecognitionConfig, data)).stream()
    frames = list(stream.frames_from_sequence(*shared_world["recording"]))
    for frame in frames[:20]:
        decision = live.push(frame)
    times = np.array([f.timestamp for f in frames[:20]])
    assert decision.frames == int(np.sum(times > times[-1] - 0.2)) == len(live)
    with pytest.raises(ValueError, match="not after the previous"):
        live.push(frames[19])
    assert len(live) == decision.frames  # the refused frame did not enter the window


def test_non_finite_input_is_refused() -> None:
    joints = np.zeros((39, 3))
    joints[20, 1] = np.nan
    with pytest.raises(ValueError, match=r"non-finite coordinates at 1 joints \(left_hand_index_pip\)"):
        stream.Frame(joints, np.ones(39), 0.0)
    with pytest.raises(ValueError, match="within \\[0, 1\\]"):
        stream.Frame(np.zeros((39, 3)), np.full(39, np.inf), 0.0)
    with pytest.raises(ValueError, match="finite number of seconds"):
        stream.Frame(np.zeros((39, 3)), np.ones(39), float("nan"))
    with pytest.raises(ValueError, match=r"expected shape \(39, 3\)"):
        stream.Frame(np.zeros((25, 3)), np.ones(25), 0.0)


def test_frames_are_copies() -> None:
    joints = np.ones((39, 3))
    frame = stream.Frame(joints, np.ones(39), 0.0)
    joints[:] = 5
    assert frame.joints.max() == 1 and not frame.joints.flags.writeable


def test_min_score_and_smoothing(shared_world: dict) -> None:
    single = recogniser(shared_world, "single")
    frames = list(stream.frames_from_sequence(*shared_world["recording"]))
    plain = [d.fused for d in replay(recogniser(shared_world, "single"), shared_world)]
    strict = single.reconfigured(build(stream.RecognitionConfig,
                                       config_dict(shared_world, "single", single="body", min_score=1.0))).stream()
    decision = [strict.push(frame) for frame in frames][10]
    assert decision.label == "unknown" and decision.case == "below_min_score" and "below min_score 1.0" in decision.reason
    np.testing.assert_allclose(decision.fused, plain[10], atol=1e-6)  # the scores are still reported
    smooth = single.reconfigured(build(stream.RecognitionConfig,
                                       config_dict(shared_world, "single", single="body", smoothing=0.5))).stream()
    smoothed = [smooth.push(frame).fused for frame in frames]
    assert smoothed[1] is None  # unknown restarts the average
    np.testing.assert_allclose(smoothed[2], plain[2], atol=1e-6)
    np.testing.assert_allclose(smoothed[3], 0.5 * plain[2] + 0.5 * plain[3], atol=1e-6)


def test_config_errors_name_the_field(tmp_path: Path, shared_world: dict) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("networks: {body: x.ckpt}\npreprocess: {num_frames: 8}\nwindow: {frames: 4, seconds: 1.0}\n")
    with pytest.raises(ConfigError, match="window.*exactly one of window.frames and window.seconds"):
        stream.load_config(path)
    with pytest.raises(ConfigError, match="body_left_right.left names network 'left_hand'"):
        build(stream.RecognitionConfig, {"networks": {"body": "b"}, "preprocess": {}, "window": {"frames": 3},
                                         "combine": "body_left_right", "body_left_right": {}})
    wrong = config_dict(shared_world, "single", single="body")
    wrong["networks"] = {"body": shared_world["checkpoints"]["body"], "hand": shared_world["checkpoints"]["left_hand"]}
    wrong["body_hands"] = {"weights": [0.5, 0.5], "hands": "hand"}
    wrong["combine"] = "body_hands"
    with pytest.raises(ValueError, match=r"network 'hand' \(.*left_hand.ckpt\) does not fit joint group 'hands' as "
                                         r"live recognition feeds it: it was trained on layout 'left_hand' but the "
                                         r"group has layout 'hands'; .*\(the group of body_hands.hands: "):
        stream.Recogniser(build(stream.RecognitionConfig, wrong))


def test_a_network_that_does_not_fit_its_joint_group_is_refused(shared_world: dict) -> None:
    # The check training and evaluation use (scoring.fit_problems), before anything compiles.
    checkpoints = shared_world["checkpoints"]
    wrong = config_dict(shared_world, "body_hands")
    wrong["networks"] = dict(checkpoints, body=checkpoints["left_hand"])  # a left-hand network as the body
    with pytest.raises(ValueError, match=r"network 'body' \(.*left_hand.ckpt\) does not fit joint group 'body' as live "
                                         r"recognition feeds it: it was trained on layout 'left_hand' but the group has "
                                         r"layout 'body'; has num_joints=12 but the group needs 15 "
                                         r"\(the group of body_hands.body: V=15, C=3: x, y, z\)"):
        stream.Recogniser(build(stream.RecognitionConfig, wrong))
    config = model.ModelConfig(num_classes=len(CLASSES), num_joints=15, in_channels=2)  # x, y only
    flat = Network(config, params=None, state=None, class_names=CLASSES, layout="body")
    with pytest.raises(ValueError, match=r"network 'body' does not fit joint group 'body' as live recognition feeds "
                                         r"it: it has in_channels=2 but the group needs 3 \(the group of its layout"):
        stream.Recogniser(build(stream.RecognitionConfig, config_dict(shared_world, "single", single="body")),
                          networks={"body": flat})


def test_measure_latency_reports_the_decided_path(shared_world: dict) -> None:
    frames = list(stream.frames_from_sequence(*shared_world["recording"]))[:20]
    result = stream.measure_latency(recogniser(shared_world, "body_left_right"), frames, repeats=5)
    assert result["count"] == 5 and result["unknown"] == 0
    assert 0 < result["min_ms"] <= result["median_ms"] <= result["p99_ms"] <= result["max_ms"]
    assert 0 < result["preprocess_median_ms"]


def test_protocol_messages() -> None:
    rows = [[0.1 * v, 0.0, 1.0] for v in range(39)]
    rows[30] = None
    frame = stream.frame_from_message({"timestamp": 1.5, "joints": rows, "id": 7})
    assert frame.confidence[30] == 0 and frame.confidence[29] == 1 and frame.timestamp == 1.5
    confidence = [0.5] * 39
    assert stream.frame_from_message({"timestamp": 2, "joints": rows, "confidence": confidence}).confidence[30] == 0
    for message, match in [
        ([], "expected a JSON object"),
        ({"joints": rows}, "'timestamp' is missing"),
        ({"timestamp": 1, "joints": rows[:5]}, "expected a list of 39 joints"),
        ({"timestamp": 1, "joints": rows[:38] + [[1, 2]]}, r"joints\[38\]' \(right_hand_ring_pip\)"),
        ({"timestamp": 1, "joints": rows[:38] + [[1, 2, float("nan")]]}, "non-finite"),
        ({"timestamp": 1, "joints": rows, "extra": 1}, "unknown fields"),
        ({"timestamp": True, "joints": rows}, "number of seconds"),
    ]:
        with pytest.raises(stream.ProtocolError, match=match):
            stream.frame_from_message(message)


def test_fusion_search_writes_a_recognition_config_that_loads(shared_world: dict) -> None:
    from experiments import fusion_search

    tmp = shared_world["tmp"]
    networks = {group: {"checkpoint": shared_world["checkpoints"][group], "dataset": str(tmp / f"{group}.h5")}
                for group in GROUPS}
    config = build(fusion_search.FusionSearchConfig, {
        "networks": networks, "split": None, "subset": None, "out_dir": str(tmp / "fusion"),
        "body_left_right": {"weights": {"body_left": [0.7, 0.3], "body_right": [0.5, 0.5],
                                        "body_left_right": [0.4, 0.3, 0.3]}},
        "search": {"enabled": False}})
    (tmp / "fusion").mkdir(exist_ok=True)
    path = fusion_search.write_recognition_config(config, {})
    loaded = stream.load_config(path)
    assert loaded.combine == "body_left_right" and loaded.preprocess == PREPROCESS
    assert loaded.body_hands is not None and loaded.body_hands.hands == "hands"
    assert loaded.body_left_right.weights == hand_rule.HandRuleWeights((0.7, 0.3), (0.5, 0.5), (0.4, 0.3, 0.3))
    with open_dataset(tmp / "body.h5") as dataset:
        spans = [s.frame_time[-1] - s.frame_time[0] for s in dataset]
    assert loaded.window.seconds == pytest.approx(float(np.median(spans)), abs=1e-3)
    # It drives the recogniser (a window of the written length).
    written = replay(recogniser(shared_world, "body_left_right").reconfigured(loaded), shared_world)
    assert sum(d.decided for d in written) > 10


def test_fusion_search_writes_the_coverage_fusion_with_its_searched_weights(shared_world: dict) -> None:
    from experiments import fusion_search

    tmp = shared_world["tmp"]
    groups = ("body", "left_hand", "right_hand")
    networks = {group: {"checkpoint": shared_world["checkpoints"][group], "dataset": str(tmp / f"{group}.h5")}
                for group in groups}
    config = build(fusion_search.FusionSearchConfig, {
        "networks": networks, "split": None, "subset": None, "out_dir": str(tmp / "coverage_fusion"),
        "body_left_right": None, "body_hands": None, "coverage_fusion": {"networks": list(groups)}})
    (tmp / "coverage_fusion").mkdir(exist_ok=True)
    searched = {"coverage_fusion": {"search": {"best_weights": {"body": 0.6, "left_hand": 0.25, "right_hand": 0.15}}}}
    loaded = stream.load_config(fusion_search.write_recognition_config(config, searched))
    assert loaded.combine == "coverage" and loaded.coverage.networks == groups
    assert loaded.coverage.weights == pytest.approx((0.6, 0.25, 0.15)) and sum(loaded.coverage.weights) == 1.0
    assert loaded.networks == {group: shared_world["checkpoints"][group] for group in groups}
