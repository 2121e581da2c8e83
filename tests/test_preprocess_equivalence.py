"""The library's preprocessing gives, bit for bit, what the frozen pre-rewrite copy
(``tests/reference_preprocess.py``) gives: on seeded random sequences with missing joints, for every
configuration the project uses, results (float32 joints, masks, frame times, filled flags) and
errors alike."""

from __future__ import annotations

import dataclasses
import itertools
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from jaxshift import preprocess as library
from jaxshift.dataset import Sequence, make_sequence
from jaxshift.gaps import GapConfig
from jaxshift.skeleton import Layout, get_layout

sys.path.insert(0, str(Path(__file__).parent))
import reference_preprocess as reference  # noqa: E402

SEQUENCES_PER_CONFIG = 12


def _same_bits(new: np.ndarray, old: np.ndarray) -> bool:
    """Equal dtype, shape and bytes (so -0.0 differs from 0.0 and NaN payloads count)."""
    return new.dtype == old.dtype and new.shape == old.shape and new.tobytes() == old.tobytes()


def _assert_same_sequence(new: Sequence, old: Sequence) -> None:
    for field in dataclasses.fields(Sequence):
        a, b = getattr(new, field.name), getattr(old, field.name)
        if isinstance(b, np.ndarray) or isinstance(a, np.ndarray):
            assert a is not None and b is not None, f"{field.name}: one side is None"
            assert _same_bits(np.asarray(a), np.asarray(b)), f"{field.name} differs"
        else:
            assert a == b, f"{field.name}: {a!r} != {b!r}"


def _outcome(function: Callable[[], object]) -> tuple[str, object]:
    try:
        return "ok", function()
    except (ValueError, KeyError) as error:  # PreprocessError, InvalidSequence, KeyError of a group
        return "error", (type(error).__name__, str(error), getattr(error, "reason", None))


def _assert_same_outcome(new: Callable[[], object], old: Callable[[], object]) -> str:
    new_kind, new_value = _outcome(new)
    old_kind, old_value = _outcome(old)
    assert new_kind == old_kind, f"new {new_kind} {new_value if new_kind == 'error' else ''}, old {old_kind} " \
                                 f"{old_value if old_kind == 'error' else ''}"
    if new_kind == "error":
        assert new_value == old_value
    elif isinstance(old_value, Sequence):
        _assert_same_sequence(new_value, old_value)  # type: ignore[arg-type]
    elif isinstance(old_value, tuple):
        for a, b in zip(new_value, old_value):  # type: ignore[call-overload]
            assert _same_bits(a, b)
    else:
        assert _same_bits(new_value, old_value)  # type: ignore[arg-type]
    return new_kind


def _random_sequence(rng: np.random.Generator, layout: Layout, persons: int, channels: str = "xyz") -> Sequence:
    """A person-like cloud of joints (T, M, V, C) around a moving torso, with random missing joints,
    frames and persons, jittered timestamps and, sometimes, filled flags."""
    frames = int(rng.integers(2, 45))
    body = layout.body_frame
    base = rng.normal(scale=0.3, size=(layout.num_joints, 3))
    if body is not None:
        base[body.pelvis] = [0.0, 0.0, 1.0]
        base[body.neck] = [0.0, 0.0, 1.5]
        base[body.left_shoulder] = [-0.2, 0.0, 1.5]
        base[body.right_shoulder] = [0.2, 0.0, 1.5]
    drift = np.cumsum(rng.normal(scale=0.02, size=(frames, 1, 1, 3)), axis=0)
    joints = base[None, None] + drift + rng.normal(scale=0.05, size=(frames, persons, layout.num_joints, 3))
    joints[:, 1:] += rng.normal(scale=1.0, size=3)  # a second person elsewhere
    joints *= 10.0 ** rng.uniform(-1, 1)
    if channels != "xyz":
        joints = joints[..., :2] * 300.0 + 500.0
        if channels == "xy_score":
            joints = np.concatenate([joints, rng.uniform(0, 1, size=joints.shape[:3] + (1,))], axis=-1)
    mask = rng.random(joints.shape[:3]) > rng.choice([0.0, 0.02, 0.1, 0.3])
    mask[rng.random(frames) < 0.15] = False  # whole frames lost
    if persons > 1 and rng.random() < 0.5:
        mask[: frames // 2, 1] = False  # a person who comes later
    if rng.random() < 0.2 and body is not None:
        joints[rng.integers(frames), 0, body.neck] = joints[0, 0, body.pelvis]  # a degenerate spine
    times = np.cumsum(rng.uniform(0.05, 0.3, size=frames)) if rng.random() < 0.7 else None
    sequence = make_sequence("s", joints, mask, times, label=3, channels=channels)
    if rng.random() < 0.3:
        filled = rng.random(sequence.mask.shape) < 0.1
        sequence = dataclasses.replace(sequence, filled=filled & sequence.mask)
    return sequence


CONFIGS = [
    library.PreprocessConfig(num_frames=num_frames, normalize=normalize, reference=ref, resample_over=over,
                             min_complete_frames=min_frames)
    for num_frames, normalize, ref, over, min_frames in [
        (32, "body_frame", "per_frame", "time", 3),
        (32, "body_frame", "first_frame", "time", 3),
        (20, "body_frame", "per_frame", "index", 2),
        (1, "body_frame", "first_frame", "index", 1),
        (32, "none", "per_frame", "time", 3),
        (17, "none", "per_frame", "index", 1),
    ]
] + [
    library.PreprocessConfig(num_frames=32, gaps=GapConfig(max_gap=3)),
    library.PreprocessConfig(num_frames=32, gaps=GapConfig(max_gap=2, max_hand_gap=5), resample_over="index"),
    library.PreprocessConfig(num_frames=32, partial=True),
    library.PreprocessConfig(num_frames=24, partial=True, reference="first_frame", gaps=GapConfig(max_gap=4)),
    library.PreprocessConfig(num_frames=32, partial=True, normalize="none"),
]


def _check_preprocess(config: library.PreprocessConfig, layout: Layout, groups: list[str], channels: str,
                      seed: int) -> dict[str, int]:
    rng = np.random.default_rng(seed)
    kinds = {"ok": 0, "error": 0}
    for _ in range(SEQUENCES_PER_CONFIG):
        sequence = _random_sequence(rng, layout, int(rng.integers(1, 3)), channels)
        for group in groups:
            kind = _assert_same_outcome(lambda: library.preprocess(sequence, layout, group, config),
                                        lambda: reference.preprocess(sequence, layout, group, config))
            kinds[kind] += 1
    return kinds


@pytest.mark.parametrize("index", range(len(CONFIGS)))
def test_preprocess_matches_the_frozen_copy_on_wholebody_3d(index: int) -> None:
    kinds = _check_preprocess(CONFIGS[index], get_layout("wholebody"),
                              ["body", "left_hand", "right_hand", "hands", "wholebody"], "xyz", seed=index)
    assert kinds["ok"] > 0  # the corpus exercises the results, not only the errors


@pytest.mark.parametrize(("channels", "index"), itertools.product(["xy", "xy_score"], [0, 1, 2, 4, 8]))
def test_preprocess_matches_the_frozen_copy_on_2d(channels: str, index: int) -> None:
    kinds = _check_preprocess(CONFIGS[index], get_layout("wholebody"), ["body", "left_hand", "right_hand"],
                              channels, seed=100 + index)
    assert kinds["ok"] > 0


@pytest.mark.parametrize(("over", "partial"), [("time", False), ("index", False), ("time", True)])
def test_preprocess_matches_the_frozen_copy_with_ntu_normalisation(over: str, partial: bool) -> None:
    config = library.PreprocessConfig(num_frames=32, normalize="ntu", resample_over=over, partial=partial)
    kinds = _check_preprocess(config, get_layout("ntu"), ["body", "ntu"], "xyz", seed=7)
    assert kinds["ok"] > 0


# With partial samples, 2D joints reach the NTU rotation (partial_frames does not refuse them), whose
# np.cross of 2-vectors numpy deprecates: old and new alike.
@pytest.mark.filterwarnings("ignore:Arrays of 2-dimensional vectors:DeprecationWarning")
@pytest.mark.parametrize("partial", [False, True])
def test_preprocess_matches_the_frozen_copy_where_the_config_does_not_fit(partial: bool) -> None:
    """2D joints with the (3D) NTU normalisation, an unknown group: the same error, or the same result."""
    layout = get_layout("ntu")
    config = library.PreprocessConfig(num_frames=8, normalize="ntu", partial=partial)
    _check_preprocess(config, layout, ["body"], "xy", seed=5)
    _check_preprocess(library.PreprocessConfig(num_frames=8, partial=partial), layout, ["no_such_group"], "xyz", seed=6)


def test_steps_match_the_frozen_copy() -> None:
    """The public steps on their own, the inputs including one-frame and repeated-time sequences."""
    rng = np.random.default_rng(11)
    layout = get_layout("wholebody")
    for trial in range(40):
        channels = ["xyz", "xy", "xy_score"][trial % 3]
        sequence = dataclasses.replace(_random_sequence(rng, layout, int(rng.integers(1, 3)), channels), filled=None)
        if trial % 7 == 0:
            sequence = reference.keep_frames(sequence, np.arange(sequence.num_frames) == 0)
        if trial % 11 == 0 and sequence.num_frames > 2:
            times = sequence.frame_time.copy()
            times[1] = times[0]
            sequence = dataclasses.replace(sequence, frame_time=times)
        for num_frames, over in [(32, "time"), (5, "index"), (1, "time")]:
            _assert_same_outcome(lambda: library.resample(sequence, num_frames, over=over),
                                 lambda: reference.resample(sequence, num_frames, over=over))
        for ref in ["per_frame", "first_frame"]:
            for origin in [None, layout.index("right_hand_wrist")]:
                _assert_same_outcome(lambda: library.to_body_frame(sequence, layout, origin=origin, reference=ref),
                                     lambda: reference.to_body_frame(sequence, layout, origin=origin, reference=ref))
        _assert_same_outcome(lambda: library.image_body_axes(sequence.joints, layout),
                             lambda: reference.image_body_axes(sequence.joints, layout))
        if channels == "xyz":
            _assert_same_outcome(lambda: library.body_axes(sequence.joints, layout),
                                 lambda: reference.body_axes(sequence.joints, layout))


def test_the_comparison_sees_a_one_ulp_change() -> None:
    """The check itself: a result off by one unit in the last place, or a zero of the other sign, fails."""
    rng = np.random.default_rng(3)
    sequence = _random_sequence(rng, get_layout("wholebody"), 1)
    joints = sequence.joints.copy()
    point = tuple(np.argwhere(sequence.mask)[0])
    joints[point] = np.nextafter(joints[point], np.float32(np.inf))
    with pytest.raises(AssertionError):
        _assert_same_sequence(dataclasses.replace(sequence, joints=joints), sequence)
    assert not _same_bits(np.array([-0.0], np.float32), np.array([0.0], np.float32))


def _time_both(frames: int = 40, rounds: int = 12, calls: int = 50) -> None:
    """Interleaved timing (reference, library, reference, ...) in one process of one live frame's
    preprocessing: three groups of a ``frames``-frame whole-body window, T=32. Prints per-frame medians
    of wall and CPU time and the load average. Not a test: ``python tests/test_preprocess_equivalence.py``."""
    import os
    import time

    rng = np.random.default_rng(0)
    layout = get_layout("wholebody")
    joints = rng.normal(size=(frames, 1, layout.num_joints, 3))
    body = layout.body_frame
    assert body is not None
    for joint, place in ((body.neck, [0, 0, 1.5]), (body.pelvis, [0, 0, 1.0]),
                         (body.right_shoulder, [-0.2, 0, 1.5]), (body.left_shoulder, [0.2, 0, 1.5])):
        joints[:, 0, joint] = place
    joints += rng.normal(scale=0.01, size=joints.shape)
    window = make_sequence("window", joints, None, np.arange(frames) / 30.0)
    config = library.PreprocessConfig(num_frames=32)
    groups = ("body", "left_hand", "right_hand")
    modules = {"reference": reference, "library": library}
    wall: dict[str, list[float]] = {name: [] for name in modules}
    cpu: dict[str, list[float]] = {name: [] for name in modules}
    for module in modules.values():
        for group in groups:
            module.preprocess(window, layout, group, config)
    print(f"load average before: {os.getloadavg()}")
    for _ in range(rounds):
        for name, module in modules.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            for _ in range(calls):
                for group in groups:
                    module.preprocess(window, layout, group, config)
            wall[name].append((time.perf_counter() - start) / calls * 1e3)
            cpu[name].append((time.process_time() - start_cpu) / calls * 1e3)
    print(f"load average after: {os.getloadavg()}")
    for name in modules:
        print(f"{name}: per frame (3 groups) wall median {np.median(wall[name]):.2f} ms "
              f"(min {np.min(wall[name]):.2f}), CPU median {np.median(cpu[name]):.2f} ms")
    print(f"speed-up (median wall): {np.median(wall['reference']) / np.median(wall['library']):.2f}")


if __name__ == "__main__":
    _time_both(int(sys.argv[1]) if len(sys.argv) > 1 else 40)
