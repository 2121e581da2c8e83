"""Input streams (joint, bone, joint motion, bone motion): values, masks, loading, metadata, refusal."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from jaxshift import checkpoint, model, train, train_config
from jaxshift.config import ConfigError, build
from jaxshift.data import DataConfig, DataError, load_training_data
from jaxshift.dataset import DatasetInfo, make_sequence, write_dataset
from jaxshift.evaluate import ScoresError
from jaxshift.scoring import checkpoint_stream, score_arrays, score_checkpoint
from jaxshift.skeleton import INPUT_STREAMS, get_layout, input_stream

HAND = get_layout("hand")
# The hand layout's parents, written out: the wrist is the root; each finger hangs from the wrist.
HAND_PARENTS = np.array([0, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10])


def _hand_sequence(frames: int = 3) -> np.ndarray:
    """x[t, v, c] = 10 v (t + 1) + c: bones grow linearly in time, so every stream is non-trivial."""
    t = np.arange(frames)[:, None, None]
    v = np.arange(12)[None, :, None]
    c = np.arange(3)[None, None, :]
    return (10.0 * v * (t + 1) + c).astype(np.float32)


def test_hand_parents_are_the_layouts():
    np.testing.assert_array_equal(HAND.parents(), HAND_PARENTS)


def test_stream_values_on_a_hand_by_hand():
    x = _hand_sequence()
    joint, observed = input_stream(x, HAND, "joint")
    np.testing.assert_array_equal(joint, x)
    assert observed.all()

    bone, _ = input_stream(x, HAND, "bone")
    # bone[t, v] = 10 (v - parent(v)) (t + 1) on every channel (the channel offset c cancels).
    expected_bone = 10.0 * (np.arange(12) - HAND_PARENTS)[None, :, None] * (np.arange(3)[:, None, None] + 1)
    np.testing.assert_array_equal(bone, np.broadcast_to(expected_bone, x.shape))
    assert np.all(bone[:, HAND.root] == 0)  # the root's bone is zero
    np.testing.assert_array_equal(bone[1, 6], [20.0] * 3)  # index tip - index pip, frame 1: 10*(6-5)*2

    motion, motion_observed = input_stream(x, HAND, "joint_motion")
    # m[t] = x[t+1] - x[t] = 10 v for t < T-1, and the last frame is zero (and observed).
    np.testing.assert_array_equal(motion[:2], np.broadcast_to(10.0 * np.arange(12)[None, :, None], (2, 12, 3)))
    np.testing.assert_array_equal(motion[2], 0.0)
    assert motion_observed.all()

    bone_motion, _ = input_stream(x, HAND, "bone_motion")
    np.testing.assert_array_equal(
        bone_motion[:2], np.broadcast_to(10.0 * (np.arange(12) - HAND_PARENTS)[None, :, None], (2, 12, 3))
    )
    np.testing.assert_array_equal(bone_motion[2], 0.0)


def test_missing_joints_stay_missing_in_every_stream():
    x = _hand_sequence()
    mask = np.ones((3, 12), bool)
    mask[1, 5] = False  # index_pip missing in frame 1
    x[1, 5] = np.nan
    for name in INPUT_STREAMS:
        values, observed = input_stream(x, HAND, name, mask)
        assert np.array_equal(np.isnan(values).any(axis=-1), ~observed), name  # NaN exactly where unobserved
    _, joint = input_stream(x, HAND, "joint", mask)
    np.testing.assert_array_equal(joint, mask)
    _, bone = input_stream(x, HAND, "bone", mask)
    expected = mask.copy()
    expected[1, 6] = False  # the index tip's bone ends at the missing pip
    np.testing.assert_array_equal(bone, expected)
    _, motion = input_stream(x, HAND, "joint_motion", mask)
    expected = np.ones((3, 12), bool)
    expected[0, 5] = expected[1, 5] = False  # both motions that touch frame 1; the last frame's zero is kept
    np.testing.assert_array_equal(motion, expected)
    _, bone_motion = input_stream(x, HAND, "bone_motion", mask)
    expected = np.ones((3, 12), bool)
    expected[0:2, 5] = expected[0:2, 6] = False
    np.testing.assert_array_equal(bone_motion, expected)
    # A missing root takes every bone that hangs from it, and the last frame's motion where it is missing.
    mask = np.ones((3, 12), bool)
    mask[2, HAND.root] = False
    _, bone = input_stream(x, HAND, "bone", mask)
    assert not bone[2, [0, 1, 4, 7, 10]].any() and bone[2, [2, 3, 5, 6, 8, 9, 11]].all() and bone[:2].all()
    _, motion = input_stream(x, HAND, "joint_motion", mask, fill=0.0)
    assert not motion[1:, HAND.root].any() and motion[0].all()


def test_streams_take_leading_axes_and_the_finite_mask():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 2, 5, 12, 3)).astype(np.float32)  # (N, M, T, V, C)
    x[1, 0, 3, 7] = np.nan
    for name in INPUT_STREAMS:
        batched, observed = input_stream(x, HAND, name)
        single, single_observed = input_stream(x[1, 0], HAND, name)
        np.testing.assert_array_equal(batched[1, 0], single)
        np.testing.assert_array_equal(observed[1, 0], single_observed)
        assert batched.dtype == np.float32
    assert not input_stream(x, HAND, "joint")[1][1, 0, 3, 7]


def test_stream_errors_say_what_is_expected():
    with pytest.raises(ValueError, match="unknown input stream 'bones'; streams are: joint, bone"):
        input_stream(_hand_sequence(), HAND, "bones")
    with pytest.raises(ValueError, match=r"x must be \(\.\.\., T, V=12, C\) for layout 'hand'"):
        input_stream(np.zeros((3, 15, 3)), HAND, "bone")
    with pytest.raises(ValueError, match="mask must be"):
        input_stream(_hand_sequence(), HAND, "bone", np.ones((3, 11), bool))


# ----------------------------------------------------------------------------------------------
# the data option


def _write_dataset(path, layout: str = "hand", persons: int = 1, absent_second: bool = False):
    joints_count = get_layout(layout).num_joints
    rng = np.random.default_rng(1)
    sequences, split = [], []
    for index in range(8):
        joints = rng.normal(size=(8, persons, joints_count, 3)).astype(np.float32)
        if absent_second and index % 2:
            joints[:, 1] = np.nan
        sequences.append(make_sequence(f"s{index}", joints, label=index % 4, subject=1 + index % 2))
        split.append("val" if index >= 6 else "train")
    info = DatasetInfo(layout=layout, num_persons=persons, class_names=("A", "B", "C", "D"))
    return write_dataset(path, sequences, info, splits={"subjects": split})


def test_data_stream_option_is_validated(tmp_path):
    assert DataConfig(path="x.h5").stream == "joint"
    with pytest.raises(ConfigError, match="field 'data.stream': expected one of 'joint', 'bone'"):
        build(train_config.TrainConfig, {"data": {"path": "x.h5", "stream": "bones"}})
    with pytest.raises(ValueError, match="stream must be one of"):
        DataConfig(path="x.h5", stream="velocity")  # type: ignore[arg-type]
    from jaxshift.data import load_subset
    from jaxshift.dataset import open_dataset

    with open_dataset(_write_dataset(tmp_path / "d.h5")) as dataset, pytest.raises(DataError, match="unknown input stream"):
        load_subset(dataset, "subjects", "train", "velocity")


@pytest.mark.parametrize("name", ["bone", "joint_motion", "bone_motion"])
def test_loading_a_stream_changes_the_inputs_and_keeps_absent_persons_zero(tmp_path, name):
    path = _write_dataset(tmp_path / "two.h5", persons=2, absent_second=True)
    _, joint_train, joint_val = load_training_data(DataConfig(path=str(path), batch_size=2))
    _, train_set, val_set = load_training_data(DataConfig(path=str(path), batch_size=2, stream=name))
    assert not np.allclose(train_set.x, joint_train.x)
    expected, _ = input_stream(joint_train.x, HAND, name)
    present = np.array([index % 2 == 0 for index in range(6)])
    np.testing.assert_allclose(train_set.x[present], expected[present], rtol=0, atol=0)
    assert np.all(train_set.x[~present, 1] == 0) and np.all(np.isfinite(train_set.x))
    np.testing.assert_array_equal(val_set.sample_ids, joint_val.sample_ids)


def test_a_thesis_joint_group_trains_on_bones(tmp_path):
    """The hand groups' layouts have their own bones: a left_hand group dataset reads as bones."""
    path = _write_dataset(tmp_path / "left.h5", layout="left_hand")
    config = build(train_config.TrainConfig, {"data": {"path": str(path), "batch_size": 2, "stream": "bone"},
                                       "epochs": 1, "progress": False})
    prepared = train.prepare(config, tmp_path / "run", resume=False)
    _, joints, _ = load_training_data(dataclasses.replace(config.data, stream="joint"))
    wrist, thumb = 0, get_layout("left_hand").index("left_hand_thumb_mcp")
    np.testing.assert_allclose(prepared.train.x[..., thumb, :], joints.x[..., thumb, :] - joints.x[..., wrist, :])
    assert np.all(prepared.train.x[..., wrist, :] == 0)
    meta = train.checkpoint_meta(prepared, epoch=1, step=3, val={})
    assert meta["stream"] == "bone" and meta["train_config"]["data"]["stream"] == "bone"
    # The checkpoint the run writes with that meta reads back as a bone network.
    saved = checkpoint.save(tmp_path / "bone.ckpt", params=prepared.params, state=prepared.state, meta=meta)
    assert checkpoint_stream(checkpoint.load(saved).meta) == "bone"


# ----------------------------------------------------------------------------------------------
# the checkpoint remembers its stream; scoring applies it and refuses another


def _checkpoint(tmp_path, meta_stream: str | None):
    config = model.ModelConfig(num_classes=4, num_joints=12)
    params, state = model.init(jax.random.key(0), config)
    # A small classifier keeps the untrained softmax off its saturation, so inputs visibly matter.
    params = {**params, "fc": jax.tree.map(lambda leaf: leaf * 1e-3, params["fc"])}
    meta = {"model_config": dataclasses.asdict(config), "class_names": ["A", "B", "C", "D"], "layout": "hand"}
    if meta_stream is not None:
        meta["stream"] = meta_stream
    return config, params, state, checkpoint.save(tmp_path / f"{meta_stream}.ckpt", params=params, state=state, meta=meta)


def test_checkpoint_stream_round_trip_and_default():
    assert checkpoint_stream({}) == "joint"  # written before streams were recorded: joints
    assert checkpoint_stream({"stream": "bone_motion"}) == "bone_motion"
    with pytest.raises(ScoresError, match="names input stream 'limb'"):
        checkpoint_stream({"stream": "limb"})


@pytest.mark.heavy
def test_score_checkpoint_applies_the_trained_stream_and_refuses_another(tmp_path):
    path = _write_dataset(tmp_path / "d.h5")
    config, params, state, ckpt = _checkpoint(tmp_path, "bone")
    assert checkpoint.load(ckpt).meta["stream"] == "bone"
    scores = score_checkpoint(ckpt, path, split="subjects", subset="val", batch_size=2)
    _, _, joints = load_training_data(DataConfig(path=str(path), batch_size=2))
    bones, _ = input_stream(joints.x, HAND, "bone")
    direct = score_arrays(config, params, state, bones, joints.labels, joints.sample_ids, ("A", "B", "C", "D"),
                          batch_size=2)
    np.testing.assert_allclose(scores.scores, direct.scores, rtol=1e-6, atol=1e-7)
    on_joints = score_arrays(config, params, state, joints.x, joints.labels, joints.sample_ids,
                             ("A", "B", "C", "D"), batch_size=2)
    assert not np.allclose(scores.scores, on_joints.scores)
    with pytest.raises(ScoresError, match="trained on the 'bone' input stream and cannot score 'joint' input"):
        score_checkpoint(ckpt, path, split="subjects", subset="val", batch_size=2, stream="joint")
    assert len(score_checkpoint(ckpt, path, split="subjects", subset="val", batch_size=2, stream="bone")) == 2


# ----------------------------------------------------------------------------------------------
# the shipped recipes


def test_every_shipped_experiment_config_loads():
    from pathlib import Path

    from experiments import fusion_search, partial, reproduce
    from jaxshift.config import load_yaml, to_dict

    folder = Path(__file__).resolve().parents[1] / "experiments" / "configs"
    kinds = {"fusion": fusion_search.FusionSearchConfig, "reproduce": reproduce.ReproduceConfig,
             "partial": partial.PartialConfig}
    loaded = {path.stem: load_yaml(kinds.get(path.stem.split("_")[0], train_config.TrainConfig), path)
              for path in sorted(folder.glob("*.yaml"))}
    streams = {name: loaded[f"nw_ucla_{name}"] for name in INPUT_STREAMS}
    assert {name: config.data.stream for name, config in streams.items()} == {name: name for name in INPUT_STREAMS}
    # One recipe for the four streams: only the stream differs, and nothing selects on the test view.
    recipes = [to_dict(dataclasses.replace(config, data=dataclasses.replace(config.data, stream="joint")))
               for config in streams.values()]
    assert all(recipe == recipes[0] for recipe in recipes)
    joint = streams["joint"]
    assert (joint.data.split, joint.data.train_subset, joint.data.val_subset) == ("xview_val", "train", "val")
    base = loaded["nw_ucla"]
    assert (joint.epochs, joint.optim, joint.data.batch_size) == (base.epochs, base.optim, base.data.batch_size)
    fusion_config = loaded["fusion_nw_ucla"]
    assert set(fusion_config.networks) == set(INPUT_STREAMS)
    assert (fusion_config.subset, fusion_config.search_subset) == ("test", "val")
    assert fusion_config.ensembles["four_stream"].weights["equal"] == (0.25,) * 4
    # The fusion reads what each stream config's evaluate commands write.
    for name, config in fusion_config.networks.items():
        assert (config.scores, config.search_scores) == (f"results/nw_ucla_{name}/test/scores.npz",
                                                         f"results/nw_ucla_{name}/val/scores.npz")
        commands = (folder / f"nw_ucla_{name}.yaml").read_text()
        assert f"--out results/nw_ucla_{name}/test" in commands and f"--out results/nw_ucla_{name}/val" in commands
