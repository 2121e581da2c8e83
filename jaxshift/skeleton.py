"""Joint layouts as data: joint names, bones and the graph they imply.

A layout is a frozen dataclass; adding one is adding an entry to ``LAYOUTS``.
Indices are 0-based positions in the layout's own joint axis (the V axis of
``x: (N, M, T, V, C)``).

Hand layouts keep 12 of OpenPose's 21 hand points (wrist; thumb 2,3,4; index
5,6,8; middle 9,10,12; ring 13,14): where a finger's DIP is left out, its tip
hangs directly from the PIP joint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# OpenPose source indices of the joints jaxshift keeps.
BODY25_POINTS: tuple[int, ...] = tuple(range(15))
OPENPOSE_HAND_POINTS: tuple[int, ...] = (0, 2, 3, 4, 5, 6, 8, 9, 10, 12, 13, 14)


@dataclass(frozen=True)
class BodyFrameJoints:
    """Joints that define the body frame (origin at the neck, z pelvis->neck, x left->right shoulder)."""

    neck: int
    pelvis: int
    left_shoulder: int
    right_shoulder: int


@dataclass(frozen=True)
class Layout:
    """A named joint layout.

    bones: (child, parent) pairs; every joint but ``root`` appears exactly once as a child.
    groups: named index subsets (e.g. ``wholebody`` -> ``body`` = 0..14) used to select a joint group.
    body_frame: the joints that define the body frame, when the layout contains them.
    """

    name: str
    joint_names: tuple[str, ...]
    bones: tuple[tuple[int, int], ...]
    root: int
    groups: dict[str, tuple[int, ...]] = field(default_factory=dict)
    body_frame: BodyFrameJoints | None = None

    def __post_init__(self) -> None:
        num = len(self.joint_names)
        if len(set(self.joint_names)) != num:
            raise ValueError(f"layout '{self.name}': joint names are not unique")
        if not 0 <= self.root < num:
            raise ValueError(f"layout '{self.name}': root {self.root} outside 0..{num - 1}")
        children = [child for child, _ in self.bones]
        expected = sorted(set(range(num)) - {self.root})
        if sorted(children) != expected:
            raise ValueError(
                f"layout '{self.name}': every joint except the root {self.root} must be the child "
                f"of exactly one bone; children are {sorted(children)}"
            )
        for child, parent in self.bones:
            if not 0 <= parent < num:
                raise ValueError(f"layout '{self.name}': bone ({child}, {parent}) has parent outside 0..{num - 1}")
        for group, indices in self.groups.items():
            if not all(0 <= index < num for index in indices):
                raise ValueError(f"layout '{self.name}': group '{group}' has an index outside 0..{num - 1}")
        # Walking up from every joint must reach the root: a cycle would make bones ill-defined.
        parent_of = dict(self.bones)
        for joint in range(num):
            seen = set()
            while joint != self.root:
                if joint in seen:
                    raise ValueError(f"layout '{self.name}': the bones contain a cycle through joint {joint}")
                seen.add(joint)
                joint = parent_of[joint]

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def parents(self) -> np.ndarray:
        """parents[v] = parent joint of v; the root is its own parent. Shape (V,), int64."""
        parents = np.arange(self.num_joints, dtype=np.int64)
        for child, parent in self.bones:
            parents[child] = parent
        return parents

    def adjacency(self) -> np.ndarray:
        """Symmetric 0/1 adjacency with self-loops, shape (V, V), float32."""
        adjacency = np.eye(self.num_joints, dtype=np.float32)
        for child, parent in self.bones:
            adjacency[child, parent] = adjacency[parent, child] = 1.0
        return adjacency

    def index(self, joint_name: str) -> int:
        try:
            return self.joint_names.index(joint_name)
        except ValueError:
            raise KeyError(f"layout '{self.name}' has no joint '{joint_name}'") from None


_BODY_NAMES = (
    "head", "neck",
    "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist",
    "pelvis",
    "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle",
)
_BODY_BONES = (
    (0, 1), (2, 1), (3, 2), (4, 3), (5, 1), (6, 5), (7, 6), (8, 1),
    (9, 8), (10, 9), (11, 10), (12, 8), (13, 12), (14, 13),
)
_BODY_FRAME = BodyFrameJoints(neck=1, pelvis=8, left_shoulder=5, right_shoulder=2)

_HAND_NAMES = (
    "wrist",
    "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_tip",
    "middle_mcp", "middle_pip", "middle_tip",
    "ring_mcp", "ring_pip",
)
_HAND_BONES = (
    (1, 0), (2, 1), (3, 2),
    (4, 0), (5, 4), (6, 5),
    (7, 0), (8, 7), (9, 8),
    (10, 0), (11, 10),
)


def _offset(bones: tuple[tuple[int, int], ...], by: int) -> tuple[tuple[int, int], ...]:
    return tuple((child + by, parent + by) for child, parent in bones)


def _prefixed(prefix: str, names: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{prefix}_{name}" for name in names)


_HAND_SIZE = len(_HAND_NAMES)
_BODY_SIZE = len(_BODY_NAMES)

_NTU_NAMES = (
    "spine_base", "spine_mid", "neck", "head",
    "left_shoulder", "left_elbow", "left_wrist", "left_hand",
    "right_shoulder", "right_elbow", "right_wrist", "right_hand",
    "left_hip", "left_knee", "left_ankle", "left_foot",
    "right_hip", "right_knee", "right_ankle", "right_foot",
    "spine_shoulder", "left_hand_tip", "left_thumb", "right_hand_tip", "right_thumb",
)
# The original Shift-GCN bone pairs (data_gen/gen_bone_data.py), 1-based there; the self-pair of
# spine_shoulder makes it the root. Its hand-tip -> thumb -> hand chain is kept as the original has it.
_NTU_BONES_1BASED = (
    (1, 2), (2, 21), (3, 21), (4, 3), (5, 21), (6, 5), (7, 6), (8, 7), (9, 21), (10, 9),
    (11, 10), (12, 11), (13, 1), (14, 13), (15, 14), (16, 15), (17, 1), (18, 17), (19, 18),
    (20, 19), (22, 23), (23, 8), (24, 25), (25, 12),
)

_KINECT_V1_NAMES = (
    "hip_center", "spine", "shoulder_center", "head",
    "left_shoulder", "left_elbow", "left_wrist", "left_hand",
    "right_shoulder", "right_elbow", "right_wrist", "right_hand",
    "left_hip", "left_knee", "left_ankle", "left_foot",
    "right_hip", "right_knee", "right_ankle", "right_foot",
)
# CTR-GCN's NW-UCLA graph (graph/ucla.py), 1-based there; shoulder_center is the root.
_KINECT_V1_BONES_1BASED = (
    (1, 2), (2, 3), (4, 3), (5, 3), (6, 5), (7, 6), (8, 7), (9, 3), (10, 9), (11, 10),
    (12, 11), (13, 1), (14, 13), (15, 14), (16, 15), (17, 1), (18, 17), (19, 18), (20, 19),
)


def _zero_based(bones: tuple[tuple[int, int], ...]) -> tuple[tuple[int, int], ...]:
    return tuple((child - 1, parent - 1) for child, parent in bones)


def _range(start: int, stop: int) -> tuple[int, ...]:
    return tuple(range(start, stop))


LAYOUTS: dict[str, Layout] = {
    layout.name: layout
    for layout in (
        Layout("body", _BODY_NAMES, _BODY_BONES, root=1, body_frame=_BODY_FRAME),
        Layout("hand", _HAND_NAMES, _HAND_BONES, root=0),
        Layout("left_hand", _prefixed("left_hand", _HAND_NAMES), _HAND_BONES, root=0),
        Layout("right_hand", _prefixed("right_hand", _HAND_NAMES), _HAND_BONES, root=0),
        Layout(
            "hands",
            _prefixed("left_hand", _HAND_NAMES) + _prefixed("right_hand", _HAND_NAMES),
            _HAND_BONES + _offset(_HAND_BONES, _HAND_SIZE) + ((_HAND_SIZE, 0),),
            root=0,
            groups={"left_hand": _range(0, _HAND_SIZE), "right_hand": _range(_HAND_SIZE, 2 * _HAND_SIZE)},
        ),
        Layout(
            "wholebody",
            _BODY_NAMES + _prefixed("left_hand", _HAND_NAMES) + _prefixed("right_hand", _HAND_NAMES),
            _BODY_BONES
            + _offset(_HAND_BONES, _BODY_SIZE)
            + _offset(_HAND_BONES, _BODY_SIZE + _HAND_SIZE)
            + ((_BODY_SIZE, 7), (_BODY_SIZE + _HAND_SIZE, 4)),
            root=1,
            groups={
                "wholebody": _range(0, _BODY_SIZE + 2 * _HAND_SIZE),
                "body": _range(0, _BODY_SIZE),
                "hands": _range(_BODY_SIZE, _BODY_SIZE + 2 * _HAND_SIZE),
                "left_hand": _range(_BODY_SIZE, _BODY_SIZE + _HAND_SIZE),
                "right_hand": _range(_BODY_SIZE + _HAND_SIZE, _BODY_SIZE + 2 * _HAND_SIZE),
            },
            body_frame=_BODY_FRAME,
        ),
        Layout(
            "ntu",
            _NTU_NAMES,
            _zero_based(_NTU_BONES_1BASED),
            root=20,
            groups={
                # Kinect v2 joints that correspond to jaxshift's `body` layout, in body order
                # (head, neck, R arm, L arm, pelvis = spine base, R leg, L leg).
                "body": (3, 2, 8, 9, 10, 4, 5, 6, 0, 16, 17, 18, 12, 13, 14),
            },
            body_frame=BodyFrameJoints(neck=20, pelvis=0, left_shoulder=4, right_shoulder=8),
        ),
        Layout(
            "kinect_v1",
            _KINECT_V1_NAMES,
            _zero_based(_KINECT_V1_BONES_1BASED),
            root=2,
            groups={"body": (3, 2, 8, 9, 10, 4, 5, 6, 0, 16, 17, 18, 12, 13, 14)},
            body_frame=BodyFrameJoints(neck=2, pelvis=0, left_shoulder=4, right_shoulder=8),
        ),
    )
}

# The joint groups of the thesis, all cut from `wholebody`.
JOINT_GROUPS: tuple[str, ...] = ("wholebody", "body", "hands", "left_hand", "right_hand")


def get_layout(name: str) -> Layout:
    """The layout called ``name``; an unknown name is an error that lists the known ones."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise KeyError(f"unknown joint layout '{name}'; known layouts: {', '.join(sorted(LAYOUTS))}") from None


# ------------------------------------------------------------------------------------ input streams

# The four input streams of Shift-GCN (and PYSKL / MMAction2's j, b, jm, bm), one network each.
INPUT_STREAMS: tuple[str, ...] = ("joint", "bone", "joint_motion", "bone_motion")


def input_stream(
    x: np.ndarray,
    layout: Layout,
    name: str,
    mask: np.ndarray | None = None,
    *,
    fill: float = float("nan"),
) -> tuple[np.ndarray, np.ndarray]:
    """One input stream of joint coordinates, and where it is observed.

    x: (..., T, V, C) joint coordinates in ``layout`` (any C); mask: (..., T, V) bool, True where
    the joint is observed (None: everything finite is). Returns ``(stream, observed)`` of the same
    shapes, with ``fill`` wherever ``observed`` is False.

    - joint: x itself.
    - bone: ``x[v] - x[parent(v)]`` (the original's gen_bone_data pairs), the root's bone 0;
      missing when either end is missing.
    - joint_motion / bone_motion: ``s[t] = s'[t+1] - s'[t]`` of the joint / bone stream, the last
      frame 0 (the original's gen_motion_data); missing when either frame is missing, and the last
      frame's zero is observed where that frame is.
    """
    if name not in INPUT_STREAMS:
        raise ValueError(f"unknown input stream '{name}'; streams are: {', '.join(INPUT_STREAMS)}")
    x = np.asarray(x)
    if x.ndim < 3 or x.shape[-2] != layout.num_joints:
        raise ValueError(
            f"input stream '{name}': x must be (..., T, V={layout.num_joints}, C) for layout '{layout.name}', "
            f"got {x.shape}"
        )
    if mask is None:
        mask = np.isfinite(x).all(axis=-1)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != x.shape[:-1]:
        raise ValueError(f"input stream '{name}': mask must be {x.shape[:-1]} (x without C), got {mask.shape}")
    values, observed = x, mask
    if name in ("bone", "bone_motion"):
        parents = layout.parents()
        values = values - values[..., parents, :]
        observed = observed & observed[..., parents]
    if name in ("joint_motion", "bone_motion"):
        values = np.concatenate([np.diff(values, axis=-3), np.zeros_like(values[..., -1:, :, :])], axis=-3)
        observed = np.concatenate([observed[..., 1:, :] & observed[..., :-1, :], observed[..., -1:, :]], axis=-2)
    stream = np.where(observed[..., None], values, np.asarray(fill, dtype=x.dtype)).astype(x.dtype, copy=False)
    return stream, observed
