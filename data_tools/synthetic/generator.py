"""Recordings of the synthetic world: subjects perform actions, cameras record them.

Every random choice comes from a stream keyed by what it belongs to — (seed, subject), (seed,
class, subject, take), (seed, class, subject, take, view) — so a recording does not change when
the configuration asks for more subjects, classes or views, and the same seed gives the same bytes.

One recording:

1. timing: a duration, frame times at the camera's frame rate (with jitter, as OpenPose's rate
   varies), the action's onset and length from the subject's tempo;
2. motion: the rest pose, the action's angle trajectories (the subject's preferred variant, or
   now and then another), a slow drift on every DOF; forward kinematics with the subject's bone
   lengths; feet put on the ground;
3. sensor, per view: a camera placed in front, the joints in the camera frame, noise, missing joints.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Iterator, Literal

import numpy as np

from data_tools.synthetic.actions import HRC_ACTIONS, PRETRAIN_ACTIONS, Action
from data_tools.synthetic.kinematics import DOFS, WHOLEBODY, forward_kinematics
from data_tools.synthetic.motion import Motion
from data_tools.synthetic.sensor import (
    Camera, CameraConfig, MissingConfig, NoiseConfig, add_noise, missing_mask, place_camera,
)
from data_tools.synthetic.subjects import Subject, make_subjects
from jaxshift.config import to_dict
from jaxshift.dataset import DatasetInfo, Sequence, make_sequence

WORLDS: dict[str, tuple[Action, ...]] = {"hrc": HRC_ACTIONS, "pretrain": PRETRAIN_ACTIONS}
_WORLD_KEY = {"hrc": 1, "pretrain": 2}
# NTU RGB+D's cross-subject training performers; synthetic subjects with these ids train in `xsub`.
NTU_XSUB_TRAIN = (1, 2, 4, 5, 8, 9, 13, 14, 15, 16, 17, 18, 19, 25, 27, 28, 31, 34, 35, 38)
_LEFT_ANKLE, _RIGHT_ANKLE = WHOLEBODY.index("left_ankle"), WHOLEBODY.index("right_ankle")
_FINGER = np.array(["_thumb_" in dof or "_index_" in dof or "_middle_" in dof or "_ring_" in dof for dof in DOFS])


@dataclass(frozen=True)
class SynthConfig:
    """A synthetic dataset. ``world`` picks the vocabulary ("hrc": 18 collaborative classes, split
    ``subjects``; "pretrain": 50 everyday classes, splits ``xsub``, ``xview``, ``thesis``, ``thesis_left``).

    takes_per_class: when set, each class gets this many takes with the subjects in turn;
    otherwise every subject performs every class ``repetitions`` times. Each take is recorded by
    every camera view. The file is ``<name>_wholebody.h5`` (name defaults to the world).
    other_hand_rate: [low, high]; each subject performs a take with its other hand (the whole take
    mirrored between the hands) at its own rate, drawn uniformly from this range.
    """

    world: Literal["hrc", "pretrain"]
    name: str = ""
    seed: int = 0
    subjects: int = 6
    left_handed: tuple[int, ...] = (3,)
    left_handed_fraction: float = 0.0
    repetitions: int = 5
    takes_per_class: int | None = None
    classes: tuple[str, ...] = ()
    variant_loyalty: float = 0.8  # probability a subject performs its own preferred variant
    other_hand_rate: tuple[float, float] = (0.0, 0.0)
    jitter: float = 0.08  # radians, per-recording jitter of target angles
    drift: float = 0.03  # radians, slow random drift of every body DOF
    finger_drift: float = 0.08  # radians, the same for the fingers
    camera: CameraConfig = field(default_factory=CameraConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    missing: MissingConfig = field(default_factory=MissingConfig)
    rgbd_sequences: int = 0  # write 2D keypoints + depth images for this many sequences (0 = none)

    def __post_init__(self) -> None:
        if self.subjects < 1:
            raise ValueError(f"subjects must be >= 1, got {self.subjects}")
        bad = [s for s in self.left_handed if not 1 <= s <= self.subjects]
        if bad:
            raise ValueError(f"left_handed lists subjects {bad} outside 1..{self.subjects}")
        if self.repetitions < 1:
            raise ValueError(f"repetitions must be >= 1, got {self.repetitions}")
        if self.takes_per_class is not None and self.takes_per_class < 1:
            raise ValueError(f"takes_per_class must be >= 1, got {self.takes_per_class}")
        for name in ("left_handed_fraction", "variant_loyalty"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if len(self.other_hand_rate) != 2 or not 0.0 <= self.other_hand_rate[0] <= self.other_hand_rate[1] <= 1.0:
            raise ValueError(f"other_hand_rate must be [low, high] with 0 <= low <= high <= 1, got "
                             f"{list(self.other_hand_rate)}")
        for name in ("jitter", "drift", "finger_drift"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        known = [action.name for action in WORLDS[self.world]]
        unknown = [name for name in self.classes if name not in known]
        if unknown:
            raise ValueError(f"classes {unknown} are not in the '{self.world}' world; known: {', '.join(known)}")
        if self.rgbd_sequences < 0:
            raise ValueError(f"rgbd_sequences must be >= 0, got {self.rgbd_sequences}")

    @property
    def stem(self) -> str:
        return self.name or self.world

    def actions(self) -> tuple[Action, ...]:
        world = WORLDS[self.world]
        return world if not self.classes else tuple(a for a in world if a.name in self.classes)


@dataclass(frozen=True)
class Take:
    """One performance of one action by one subject (recorded by every view)."""

    action_index: int  # index in the world's vocabulary (stable under ``classes``)
    label: int  # index in the dataset's class names
    subject: Subject
    replication: int  # 1-based, per subject and class


@dataclass(frozen=True)
class Recording:
    """What one camera saw of one take, plus what the sensor simulation needs to render it.

    joints_true: (T, V, 3) camera frame, before noise and missing joints.
    """

    sequence: Sequence
    joints_true: np.ndarray
    camera: Camera
    wall: float


def takes(config: SynthConfig) -> list[Take]:
    """The takes of the dataset, class by class, in a fixed order."""
    world = WORLDS[config.world]
    subjects = make_subjects(config.seed, config.subjects, config.left_handed, config.left_handed_fraction)
    result = []
    for label, action in enumerate(config.actions()):
        action_index = world.index(action)
        if config.takes_per_class is None:
            for subject in subjects:
                result += [Take(action_index, label, subject, rep) for rep in range(1, config.repetitions + 1)]
        else:
            counts: dict[int, int] = {}
            for take in range(config.takes_per_class):
                # Start each class at a different subject so that every subject performs every class
                # about equally often.
                subject = subjects[(take + action_index) % len(subjects)]
                counts[subject.subject_id] = counts.get(subject.subject_id, 0) + 1
                result.append(Take(action_index, label, subject, counts[subject.subject_id]))
    return result


def _frame_times(rng: np.random.Generator, camera: CameraConfig) -> np.ndarray:
    duration = rng.uniform(*camera.duration)
    intervals = np.exp(rng.normal(0.0, camera.fps_jitter, size=int(duration * camera.fps * 2) + 8)) / camera.fps
    times = np.concatenate([[0.0], np.cumsum(intervals)])
    return times[times < duration]


def other_hand_rate(config: SynthConfig, subject_id: int) -> float:
    """How often subject ``subject_id`` performs a take with its other hand."""
    low, high = config.other_hand_rate
    return float(np.random.default_rng([config.seed, 19, subject_id]).uniform(low, high)) if high > 0 else 0.0


def uses_other_hand(config: SynthConfig, take: Take) -> bool:
    """Whether ``take`` is performed with the subject's other hand.

    A stream of its own, so that a world without other-hand takes records the same bytes as before.
    """
    rate = other_hand_rate(config, take.subject.subject_id)
    rng = np.random.default_rng([config.seed, _WORLD_KEY[config.world], take.action_index,
                                 take.subject.subject_id, take.replication, 23])
    return rate > 0 and bool(rng.random() < rate)


def perform(config: SynthConfig, take: Take) -> tuple[np.ndarray, np.ndarray, str]:
    """The take in the subject frame: (frame_time (T,), joints (T, V, 3), variant)."""
    action = WORLDS[config.world][take.action_index]
    subject = take.subject
    rng = np.random.default_rng([config.seed, _WORLD_KEY[config.world], take.action_index,
                                 subject.subject_id, take.replication])
    times = _frame_times(rng, config.camera)
    duration = times[-1] + 1.0 / config.camera.fps
    onset = float(np.clip(subject.style.onset + rng.normal(0.0, 0.03), 0.0, 0.3))
    speed = subject.style.speed * float(np.exp(rng.normal(0.0, 0.08)))
    length = min(rng.uniform(0.75, 0.95) / speed, 1.0 - onset)
    u = np.clip((times / duration - onset) / length, 0.0, 1.0)

    preferred = np.random.default_rng([subject.style.variant_seed, take.action_index]).integers(len(action.variants))
    variant_index = preferred if rng.random() < config.variant_loyalty else rng.integers(len(action.variants))
    variant = action.variants[int(variant_index)]

    motion = Motion(u, length * duration, subject, rng, subject.style.amplitude * float(np.exp(rng.normal(0, 0.05))),
                    config.jitter)
    if uses_other_hand(config, take):
        motion.dom, motion.other = motion.other, motion.dom
    motion.stand_relaxed()
    action.build(motion, variant)

    # Slow drift: two random sinusoids per DOF, so no two frames are held perfectly still.
    amplitude = np.where(_FINGER, config.finger_drift, config.drift)[:, None] * rng.normal(size=(len(DOFS), 2))
    frequency = rng.uniform(0.1, 0.8, size=(len(DOFS), 2))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(len(DOFS), 2))
    drift = np.sum(amplitude[..., None] * np.sin(2.0 * np.pi * frequency[..., None] * times + phase[..., None]), 1)
    angles = {dof: motion.angles.get(dof, 0.0) + drift[index] for index, dof in enumerate(DOFS)}

    start = np.array([rng.normal(0.0, config.camera.subject_offset), rng.normal(0.0, config.camera.subject_offset),
                      subject.shape.pelvis_height])
    joints = forward_kinematics(angles, start + motion.root, subject.shape)
    lowest = np.minimum(joints[:, _LEFT_ANKLE, 2], joints[:, _RIGHT_ANKLE, 2])
    joints[..., 2] += (subject.shape.ankle_height - lowest + motion.lift)[:, None]
    return times, joints, variant


def record(config: SynthConfig, take: Take, times: np.ndarray, joints: np.ndarray, view: int) -> Recording:
    """What camera ``view`` (0-based) recorded of a performed take."""
    subject = take.subject
    rng = np.random.default_rng([config.seed, _WORLD_KEY[config.world], take.action_index, subject.subject_id,
                                 take.replication, 1000 + view])
    look_at = np.array([joints[0, WHOLEBODY.index("pelvis"), 0], joints[0, WHOLEBODY.index("pelvis"), 1], 1.1])
    camera = place_camera(rng, config.camera, config.camera.views_deg[view], look_at)
    true = camera.to_camera(joints)
    noisy = add_noise(rng, true, config.noise)
    observed = missing_mask(rng, len(times), config.missing, camera.azimuth_deg)
    camera_id = view + 1
    sample_id = (f"S{subject.subject_id:03d}C{camera_id:03d}R{take.replication:03d}A{take.action_index + 1:03d}")
    sequence = make_sequence(
        sample_id, noisy[:, None].astype(np.float32), observed[:, None], times,
        label=take.label, subject=subject.subject_id, camera=camera_id, replication=take.replication,
    )
    wall = float(np.linalg.norm(camera.position[:2] - look_at[:2]) + rng.uniform(0.8, 1.5))
    return Recording(sequence, true, camera, wall)


def recordings(config: SynthConfig) -> Iterator[Recording]:
    """Yield every Recording of the dataset, take by take and view by view."""
    for take in takes(config):
        times, joints, _ = perform(config, take)
        for view in range(len(config.camera.views_deg)):
            yield record(config, take, times, joints, view)


def num_recordings(config: SynthConfig) -> int:
    return len(takes(config)) * len(config.camera.views_deg)


def dataset_info(config: SynthConfig) -> DatasetInfo:
    source = "data_tools.synthetic " + json.dumps(to_dict(config), sort_keys=True)
    return DatasetInfo("wholebody", 1, tuple(action.name for action in config.actions()), source)


def splits(config: SynthConfig, sequences: list[Sequence]) -> dict[str, list[str]]:
    """The named splits of the world (see SynthConfig)."""
    subject = [s.subject for s in sequences]
    camera = [s.camera for s in sequences]
    if config.world == "hrc":
        return {"subjects": ["val" if s == config.subjects else "train" for s in subject]}
    xsub_train = [s in NTU_XSUB_TRAIN for s in subject]
    views = len(config.camera.views_deg)
    # The thesis's merged split (test = camera 1 of the cross-subject test performers) and its
    # left-hand variant (the same with camera 2), for three views; with fewer views the test camera
    # is the first one.
    thesis_camera, left_camera = 1, (2 if views >= 2 else 1)

    def merged(test_camera: int) -> list[str]:
        return ["test" if c == test_camera and not train else "train" for c, train in zip(camera, xsub_train)]

    return {
        "xsub": ["train" if train else "test" for train in xsub_train],
        "xview": ["test" if c == 1 else "train" for c in camera] if views > 1 else [""] * len(camera),
        "thesis": merged(thesis_camera),
        "thesis_left": merged(left_camera),
    }
