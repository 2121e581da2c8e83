"""Angle trajectories under construction, and the motion primitives actions are built from.

An action is a function that receives a :class:`Motion` and writes angle trajectories into it
with a few verbs:

- ``m.pose(targets, weight)`` moves DOFs towards target angles by a weight in [0, 1] over time
  (a :func:`bump` to raise, hold and lower; a :func:`ramp` to go and stay);
- ``m.hand(side, shape, weight)`` blends a hand towards a named shape of :data:`HAND_SHAPES`;
- ``m.swing(dof, amplitude, cycles, weight)`` adds an oscillation (waving, hammering, walking).

Target angles are scaled by the subject's amplitude and jittered per recording, so no two
repetitions are the same. ``m.dom`` / ``m.other`` are the DOF prefixes of the dominant and other
side ("r" / "l"), which is how handedness enters every action.

Time is the action phase ``m.u`` (T,), 0 at the start of the movement and 1 at its end; frames
before the onset or after the end see phase 0 or 1 (standing still).
"""

from __future__ import annotations

import numpy as np

from data_tools.synthetic.kinematics import DOFS, FINGER_DOFS
from data_tools.synthetic.subjects import Subject

# Finger angles (radians) of the named hand shapes; missing fingers stay extended (0).
HAND_SHAPES: dict[str, dict[str, float]] = {
    "open": {"thumb_abd": 0.6, "thumb_flex": -0.2},
    "relaxed": {"thumb_abd": 0.2, "thumb_flex": 0.3, "thumb_mcp": 0.2, "index_mcp": 0.3, "index_pip": 0.45,
                "middle_mcp": 0.35, "middle_pip": 0.5, "ring_mcp": 0.4, "ring_pip": 0.55},
    "fist": {"thumb_abd": 0.1, "thumb_flex": 0.9, "thumb_mcp": 0.6, "thumb_ip": 0.5, "index_mcp": 1.45,
             "index_pip": 1.6, "middle_mcp": 1.5, "middle_pip": 1.65, "ring_mcp": 1.5, "ring_pip": 1.65},
    "grasp": {"thumb_abd": 0.5, "thumb_flex": 0.7, "thumb_mcp": 0.4, "thumb_ip": 0.3, "index_mcp": 0.9,
              "index_pip": 1.0, "middle_mcp": 0.95, "middle_pip": 1.05, "ring_mcp": 1.0, "ring_pip": 1.1},
    "pinch": {"thumb_abd": 0.5, "thumb_flex": 0.8, "thumb_mcp": 0.3, "thumb_ip": 0.3, "index_mcp": 0.8,
              "index_pip": 0.9, "middle_mcp": 0.6, "middle_pip": 0.7, "ring_mcp": 0.7, "ring_pip": 0.8},
    "point": {"thumb_abd": 0.1, "thumb_flex": 0.9, "thumb_mcp": 0.6, "thumb_ip": 0.4, "middle_mcp": 1.5,
              "middle_pip": 1.65, "ring_mcp": 1.5, "ring_pip": 1.65},
    "thumbs_up": {"thumb_abd": 0.9, "thumb_flex": -0.5, "index_mcp": 1.45, "index_pip": 1.6, "middle_mcp": 1.5,
                  "middle_pip": 1.65, "ring_mcp": 1.5, "ring_pip": 1.65},
    "ok_ring": {"thumb_abd": 0.6, "thumb_flex": 0.9, "thumb_mcp": 0.4, "thumb_ip": 0.4, "index_mcp": 0.9,
                "index_pip": 1.2, "middle_mcp": 0.15, "ring_mcp": 0.25},
    "beckon": {"thumb_abd": 0.5, "index_mcp": 1.0, "index_pip": 1.2, "middle_mcp": 1.0, "middle_pip": 1.2,
               "ring_mcp": 1.0, "ring_pip": 1.2},
}


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ramp(u: np.ndarray, start: float, end: float) -> np.ndarray:
    """0 before ``start``, 1 after ``end``, smooth in between. u: (T,) phase."""
    return smoothstep((u - start) / max(end - start, 1e-6))


def bump(u: np.ndarray, rise: tuple[float, float], fall: tuple[float, float]) -> np.ndarray:
    """Raise over ``rise`` (start, end), hold, lower over ``fall``: the shape of most gestures."""
    return ramp(u, *rise) * (1.0 - ramp(u, *fall))


class Motion:
    """Angle trajectories of one recording, built by an action.

    u: (T,) action phase. Angles are (T,) radians per DOF (see ``kinematics.DOFS``).
    root: (T, 3) pelvis displacement in the subject frame (metres); lift: (T,) height added after
    the feet are put on the ground (jumps).
    """

    def __init__(self, u: np.ndarray, seconds: float, subject: Subject, rng: np.random.Generator,
                 amplitude: float, jitter: float) -> None:
        self.u = u
        self.seconds = seconds  # duration of the movement, for speeds in m/s
        self.subject = subject
        self.rng = rng
        self.amplitude = amplitude
        self.jitter = jitter
        self.dom = subject.dominant
        self.other = subject.other
        frames = u.shape[0]
        self.angles: dict[str, np.ndarray] = {}
        self.root = np.zeros((frames, 3))
        self.lift = np.zeros(frames)

    def _angle(self, dof: str) -> np.ndarray:
        if dof not in DOFS:
            raise KeyError(f"unknown DOF '{dof}'; known: {', '.join(DOFS)}")
        if dof not in self.angles:
            self.angles[dof] = np.zeros_like(self.u)
        return self.angles[dof]

    def vary(self, value: float, spread: float = 1.0) -> float:
        """A target angle for this recording: scaled by the subject's amplitude and jittered."""
        return float(value * self.amplitude + self.rng.normal(0.0, self.jitter * spread))

    def pose(self, targets: dict[str, float], weight: np.ndarray, *, exact: bool = False) -> None:
        """Move each DOF towards its target by ``weight`` (T,) in [0, 1]."""
        for dof, target in targets.items():
            goal = target if exact else self.vary(target)
            current = self._angle(dof)
            self.angles[dof] = current + weight * (goal - current)

    def side_pose(self, side: str, targets: dict[str, float], weight: np.ndarray) -> None:
        """``pose`` for the DOFs of one side, named without the prefix (``shoulder_flex``)."""
        self.pose({f"{side}_{dof}": value for dof, value in targets.items()}, weight)

    def hand(self, side: str, shape: str, weight: np.ndarray | float = 1.0) -> None:
        """Blend the fingers of ``side`` towards ``shape`` (a key of HAND_SHAPES)."""
        if shape not in HAND_SHAPES:
            raise KeyError(f"unknown hand shape '{shape}'; known: {', '.join(HAND_SHAPES)}")
        weight = np.broadcast_to(np.asarray(weight, dtype=np.float64), self.u.shape)
        angles = HAND_SHAPES[shape]
        for dof in FINGER_DOFS:
            goal = angles.get(dof, 0.0) + self.rng.normal(0.0, 0.06)
            current = self._angle(f"{side}_{dof}")
            self.angles[f"{side}_{dof}"] = current + weight * (goal - current)

    def swing(self, dof: str, amplitude: float, cycles: float, weight: np.ndarray | float = 1.0,
              *, phase: float | None = None) -> np.ndarray:
        """Add ``amplitude * sin`` with ``cycles`` periods over the movement; returns the wave (T,)."""
        if phase is None:
            phase = float(self.rng.uniform(0.0, 2.0 * np.pi))
        cycles = cycles * float(np.exp(self.rng.normal(0.0, 0.1)))
        wave = np.sin(2.0 * np.pi * cycles * self.u + phase)
        self.angles[dof] = self._angle(dof) + weight * self.vary(amplitude, 0.3) * wave
        return wave

    def stand_relaxed(self) -> None:
        """The rest pose every action starts from: arms hanging, hands relaxed."""
        for side in ("r", "l"):
            self.side_pose(side, {"shoulder_abd": 0.08, "elbow": 0.15}, np.ones_like(self.u))
            self.hand(side, "relaxed")


# ---------------------------------------------------------------------------------------------
# Primitives shared by the collaborative and the pre-training actions (this is what transfers).


def raise_hand_front(m: Motion, side: str, weight: np.ndarray) -> None:
    """The hand raised in front of the chest, forearm up: the arm part of STOP, OK and POINT.

    Deliberately the same draws whatever the gesture, so only the fingers tell them apart."""
    m.side_pose(side, {"shoulder_flex": 1.05, "shoulder_abd": 0.25, "elbow": 1.35}, weight)


def extend_arm(m: Motion, side: str, weight: np.ndarray, *, height: float = 1.3) -> None:
    """The arm stretched forward at ``height`` radians of shoulder flexion (reach, give, point)."""
    m.side_pose(side, {"shoulder_flex": height, "shoulder_abd": 0.1, "elbow": 0.25}, weight)


def hands_front_waist(m: Motion, weight: np.ndarray, *, side: str | None = None) -> None:
    """Both hands (or one) in front of the belly: the working position of assembly actions."""
    for arm in (m.dom, m.other) if side is None else (side,):
        m.side_pose(arm, {"shoulder_flex": 0.45, "shoulder_abd": -0.15, "elbow": 1.45}, weight)


def hand_to_face(m: Motion, side: str, weight: np.ndarray, *, spot: str = "mouth") -> None:
    """The hand brought to the mouth, ear, forehead or top of the head."""
    targets = {
        "mouth": {"shoulder_flex": 0.55, "shoulder_abd": -0.1, "elbow": 2.35, "forearm_pron": -0.4},
        "ear": {"shoulder_flex": 0.5, "shoulder_abd": 0.6, "elbow": 2.5, "forearm_pron": -0.6},
        "forehead": {"shoulder_flex": 1.0, "shoulder_abd": 0.55, "elbow": 2.45, "forearm_pron": 0.6},
        "head_top": {"shoulder_flex": 1.7, "shoulder_abd": 0.5, "elbow": 2.1, "forearm_pron": 0.3},
        "chest": {"shoulder_flex": 0.3, "shoulder_abd": -0.25, "elbow": 1.85, "forearm_pron": 0.9},
        "neck": {"shoulder_flex": 0.6, "shoulder_abd": 0.3, "elbow": 2.5, "forearm_pron": 0.8},
    }[spot]
    m.side_pose(side, targets, weight)


def bend_down(m: Motion, weight: np.ndarray, *, depth: float = 0.6, knees: float = 0.3) -> None:
    """Bend the trunk forward and the knees (picking up, placing low, bowing)."""
    m.pose({"spine_flex": depth}, weight)
    for side in ("r", "l"):
        m.side_pose(side, {"hip_flex": knees, "knee": 2.0 * knees}, weight)


def walk(m: Motion, weight: np.ndarray, *, heading: float, speed: float = 1.0, steps: float = 4.0,
         arm_swing: float = 0.1) -> None:
    """Walk ``steps`` strides towards ``heading`` (radians, 0 = forward, +pi/2 = subject's right).

    The arms barely swing (a worker walking in a cell): what tells walking from resting is the legs."""
    m.pose({"root_yaw": -heading}, np.ones_like(m.u), exact=True)
    phase = float(m.rng.uniform(0.0, 2.0 * np.pi))
    for side, offset in (("r", 0.0), ("l", np.pi)):
        m.swing(f"{side}_hip_flex", 0.35, steps, weight, phase=phase + offset)
        m.angles[f"{side}_knee"] = m._angle(f"{side}_knee") + weight * 0.55 * np.clip(
            np.sin(2.0 * np.pi * steps * m.u + phase + offset + 1.2), 0.0, None)
        m.swing(f"{side}_shoulder_flex", arm_swing, steps, weight, phase=phase + offset + np.pi)
    distance = speed * m.seconds * np.cumsum(weight) / max(len(m.u), 1)
    # Centred on the recording's nominal position, so the subject passes it and stays in the frame.
    distance -= distance[-1] / 2.0
    m.root[:, 0] += np.sin(heading) * distance
    m.root[:, 1] += np.cos(heading) * distance


def idle_sway(m: Motion, weight: np.ndarray, *, arm_sway: float = 0.1) -> None:
    """Standing still but alive: weight shifts, small arm sway (the REST of the collaborative set)."""
    # Sway at the pace of a walk's arm swing, in or out of phase between the arms, so that the hands
    # alone cannot tell resting from walking.
    cycles = float(m.rng.uniform(2.0, 5.0))
    phase = float(m.rng.uniform(0.0, 2.0 * np.pi))
    m.swing("spine_lateral", 0.05, cycles * 0.5, weight)
    for side, offset in (("r", 0.0), ("l", float(m.rng.choice([0.0, np.pi])))):
        m.swing(f"{side}_shoulder_flex", arm_sway, cycles, weight, phase=phase + offset)
        m.swing(f"{side}_hip_abd", 0.03, cycles * 0.5, weight)
    m.root[:, 0] += 0.02 * np.sin(2.0 * np.pi * cycles * 0.5 * m.u) * weight
