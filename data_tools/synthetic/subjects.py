"""Synthetic subjects: bone lengths, handedness and a personal execution style.

A subject is drawn from its own random stream (seed, subject id), so subject 3 is the same person
whatever else the configuration asks for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_tools.synthetic.kinematics import BodyShape

# Segment lengths as fractions of the body height (adult averages, rounded).
_PROPORTIONS = {
    "torso": 0.29,
    "neck_to_head": 0.095,
    "shoulder_half_width": 0.105,
    "upper_arm": 0.172,
    "forearm": 0.150,
    "hip_half_width": 0.056,
    "thigh": 0.245,
    "shin": 0.235,
    "ankle_height": 0.04,
    "hand": 0.054,
}


@dataclass(frozen=True)
class Style:
    """How a subject performs: global tempo, size of the movements, and habits.

    speed: > 1 performs faster (the action fills less of the recording).
    amplitude: scales every movement away from the rest pose.
    onset: mean delay (fraction of the recording) before the action starts.
    variant_seed: picks the subject's preferred way of doing actions that have several.
    """

    speed: float
    amplitude: float
    onset: float
    variant_seed: int


@dataclass(frozen=True)
class Subject:
    subject_id: int
    shape: BodyShape
    left_handed: bool
    style: Style
    height: float

    @property
    def dominant(self) -> str:
        """Prefix of the dominant side's DOFs ("r" or "l")."""
        return "l" if self.left_handed else "r"

    @property
    def other(self) -> str:
        return "r" if self.left_handed else "l"


def make_subject(seed: int, subject_id: int, *, left_handed: bool) -> Subject:
    """Draw subject ``subject_id`` (1-based) of the world with seed ``seed``."""
    rng = np.random.default_rng([seed, 7, subject_id])
    height = float(np.clip(rng.normal(1.72, 0.08), 1.5, 1.95))
    lengths = {
        name: float(fraction * height * rng.normal(1.0, 0.035)) for name, fraction in _PROPORTIONS.items()
    }
    shape = BodyShape(**lengths, finger=float(rng.normal(1.0, 0.05)))
    style = Style(
        speed=float(np.exp(rng.normal(0.0, 0.12))),
        amplitude=float(np.clip(rng.normal(1.0, 0.1), 0.75, 1.25)),
        onset=float(rng.uniform(0.02, 0.12)),
        variant_seed=int(rng.integers(0, 2**31 - 1)),
    )
    return Subject(subject_id, shape, left_handed, style, height)


def make_subjects(seed: int, count: int, left_handed: tuple[int, ...], left_handed_fraction: float) -> list[Subject]:
    """Subjects 1..count. Those listed in ``left_handed`` are left-handed; every other subject is
    left-handed with probability ``left_handed_fraction`` (a per-subject draw, stable across counts)."""
    subjects = []
    for subject_id in range(1, count + 1):
        draw = np.random.default_rng([seed, 11, subject_id]).random()
        lefty = subject_id in left_handed or draw < left_handed_fraction
        subjects.append(make_subject(seed, subject_id, left_handed=lefty))
    return subjects
