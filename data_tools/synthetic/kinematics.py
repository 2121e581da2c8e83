"""Forward kinematics of the synthetic human: joint angles in, ``wholebody`` joint positions out.

The kinematic tree is rooted at the pelvis (not at the neck, the root of the ``wholebody`` graph)
because that is where a standing body is driven from. Every node has a parent, an offset in the
parent's frame (scaled by the subject's bone lengths) and a local rotation made of elementary
rotations, each driven by one named angle (a DOF)::

    G_node = G_parent @ R_local(node)        (orientation of the node's frame)
    p_node = p_parent + G_parent @ offset    (position of the node)

The subject frame (the "world" before the camera sees it): x to the subject's right, y forward
(the direction the subject faces), z up; metres. At rest the arms hang along the body with the
palms facing the thighs and the thumbs forward; fingers point down.

Sides are written once, for the right, and mirrored for the left (x -> -x): an offset's x flips
and rotations about y and z change sign, so every DOF means the same anatomically on both sides
(``r_shoulder_flex`` and ``l_shoulder_flex`` both raise the arm forward).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxshift.skeleton import get_layout

WHOLEBODY = get_layout("wholebody")

# Anatomical DOFs per side; each becomes "r_<name>" and "l_<name>".
SIDE_DOFS: tuple[str, ...] = (
    "shoulder_flex", "shoulder_abd", "shoulder_rot", "elbow", "forearm_pron", "wrist_flex", "wrist_dev",
    "thumb_abd", "thumb_flex", "thumb_mcp", "thumb_ip",
    "index_mcp", "index_pip", "middle_mcp", "middle_pip", "ring_mcp", "ring_pip",
    "hip_flex", "hip_abd", "knee",
)
CENTRE_DOFS: tuple[str, ...] = ("root_yaw", "spine_flex", "spine_lateral", "spine_twist", "head_nod", "head_turn")
DOFS: tuple[str, ...] = CENTRE_DOFS + tuple(f"{side}_{name}" for side in ("r", "l") for name in SIDE_DOFS)
FINGER_DOFS: tuple[str, ...] = (
    "thumb_abd", "thumb_flex", "thumb_mcp", "thumb_ip",
    "index_mcp", "index_pip", "middle_mcp", "middle_pip", "ring_mcp", "ring_pip",
)


@dataclass(frozen=True)
class BodyShape:
    """A subject's bone lengths in metres (the offsets of the kinematic tree)."""

    torso: float  # pelvis -> neck
    neck_to_head: float  # neck -> nose (OpenPose's head point)
    shoulder_half_width: float
    upper_arm: float
    forearm: float
    hip_half_width: float
    thigh: float
    shin: float
    ankle_height: float
    hand: float  # wrist -> middle-finger MCP
    finger: float  # multiplier of all phalanx lengths

    @property
    def phalanx(self) -> float:
        """The unit of the finger segments beyond the MCP joints."""
        return self.hand * self.finger

    @property
    def pelvis_height(self) -> float:
        return self.thigh + self.shin + self.ankle_height


@dataclass(frozen=True)
class _Node:
    name: str
    parent: str | None
    # Offset in the parent's frame: (x, y, z) as multiples of one BodyShape field ("" = metres).
    offset: tuple[float, float, float]
    scale: str
    rotations: tuple[tuple[str, str, float], ...] = ()  # (axis, dof without side prefix, sign)
    joint: str | None = None  # the wholebody joint name (without side prefix for sided nodes)
    sided: bool = False


# Centre of the body. Hips hang from the pelvis (not the spine) so that bending does not move them.
_CENTRE = (
    _Node("pelvis", None, (0.0, 0.0, 0.0), "", (("z", "root_yaw", 1.0),), joint="pelvis"),
    _Node("spine", "pelvis", (0.0, 0.0, 0.0), "",
          (("z", "spine_twist", 1.0), ("y", "spine_lateral", 1.0), ("x", "spine_flex", -1.0))),
    _Node("neck", "spine", (0.0, 0.0, 1.0), "torso", (("z", "head_turn", 1.0), ("x", "head_nod", -1.0)),
          joint="neck"),
    _Node("head", "neck", (0.0, 0.25, 1.0), "neck_to_head", joint="head"),
    # The shoulders sit a little below the neck point, on the same rigid chest.
    _Node("chest", "spine", (0.0, 0.0, 0.95), "torso"),
)

# One side (the right); the hand frame keeps the palm towards -x and the thumb towards +y.
_SIDE = (
    _Node("shoulder", "chest", (1.0, 0.0, 0.0), "shoulder_half_width",
          (("x", "shoulder_flex", 1.0), ("y", "shoulder_abd", -1.0), ("z", "shoulder_rot", 1.0)),
          joint="shoulder", sided=True),
    _Node("elbow", "shoulder", (0.0, 0.0, -1.0), "upper_arm", (("x", "elbow", 1.0), ("z", "forearm_pron", 1.0)),
          joint="elbow", sided=True),
    _Node("wrist", "elbow", (0.0, 0.0, -1.0), "forearm", (("y", "wrist_flex", 1.0), ("x", "wrist_dev", 1.0)),
          joint="wrist", sided=True),
    # The thumb's carpometacarpal rotation pivots at the wrist point, so wrist -> thumb MCP is rigid.
    _Node("thumb_base", "wrist", (0.0, 0.0, 0.0), "hand", (("x", "thumb_abd", 1.0), ("y", "thumb_flex", 1.0)),
          sided=True),
    _Node("thumb_mcp", "thumb_base", (-0.12, 0.45, -0.57), "hand", (("y", "thumb_mcp", 1.0),), joint="thumb_mcp",
          sided=True),
    _Node("thumb_ip", "thumb_mcp", (0.0, 0.09, -0.34), "phalanx", (("y", "thumb_ip", 1.0),), joint="thumb_ip",
          sided=True),
    _Node("thumb_tip", "thumb_ip", (0.0, 0.04, -0.3), "phalanx", joint="thumb_tip", sided=True),
    _Node("index_mcp", "wrist", (-0.05, 0.26, -0.93), "hand", (("y", "index_mcp", 1.0),), joint="index_mcp",
          sided=True),
    _Node("index_pip", "index_mcp", (0.0, 0.0, -0.45), "phalanx", (("y", "index_pip", 1.0),), joint="index_pip",
          sided=True),
    _Node("index_tip", "index_pip", (0.0, 0.0, -0.48), "phalanx", joint="index_tip", sided=True),
    _Node("middle_mcp", "wrist", (-0.05, 0.04, -1.0), "hand", (("y", "middle_mcp", 1.0),), joint="middle_mcp",
          sided=True),
    _Node("middle_pip", "middle_mcp", (0.0, 0.0, -0.5), "phalanx", (("y", "middle_pip", 1.0),), joint="middle_pip",
          sided=True),
    _Node("middle_tip", "middle_pip", (0.0, 0.0, -0.53), "phalanx", joint="middle_tip", sided=True),
    _Node("ring_mcp", "wrist", (-0.05, -0.17, -0.93), "hand", (("y", "ring_mcp", 1.0),), joint="ring_mcp",
          sided=True),
    _Node("ring_pip", "ring_mcp", (0.0, 0.0, -0.46), "phalanx", (("y", "ring_pip", 1.0),), joint="ring_pip",
          sided=True),
    _Node("hip", "pelvis", (1.0, 0.0, -0.15), "hip_half_width", (("x", "hip_flex", 1.0), ("y", "hip_abd", -1.0)),
          joint="hip", sided=True),
    _Node("knee", "hip", (0.0, 0.0, -1.0), "thigh", (("x", "knee", -1.0),), joint="knee", sided=True),
    _Node("ankle", "knee", (0.0, 0.0, -1.0), "shin", joint="ankle", sided=True),
)
_SIDE_NAMES = {"r": "right", "l": "left"}
_HAND_JOINTS = {"wrist", "thumb_mcp", "thumb_ip", "thumb_tip", "index_mcp", "index_pip", "index_tip",
                "middle_mcp", "middle_pip", "middle_tip", "ring_mcp", "ring_pip"}


@dataclass(frozen=True)
class _Resolved:
    name: str
    parent: int  # index into the resolved node list; -1 for the root
    offset: np.ndarray  # unit offset (3,), mirrored for the left side
    scale: str
    rotations: tuple[tuple[int, str, float], ...]  # (axis index, full dof name, sign)
    joints: tuple[int, ...]  # wholebody indices this node is observed as


def _resolve() -> tuple[_Resolved, ...]:
    nodes: list[_Resolved] = []
    index_of: dict[str, int] = {}
    axis_index = {"x": 0, "y": 1, "z": 2}

    def add(node: _Node, side: str | None) -> None:
        name = f"{side}_{node.name}" if side else node.name
        parent = None
        if node.parent is not None:
            sided_parent = any(n.name == node.parent for n in _SIDE)
            parent = f"{side}_{node.parent}" if side and sided_parent else node.parent
        offset = np.array(node.offset, dtype=np.float64)
        mirror = side == "l"
        if mirror:
            offset[0] = -offset[0]
        rotations = []
        for axis, dof, sign in node.rotations:
            full = f"{side}_{dof}" if side else dof
            # Mirroring in x keeps rotations about x and flips those about y and z.
            rotations.append((axis_index[axis], full, -sign if mirror and axis != "x" else sign))
        joints: list[int] = []
        if node.joint is not None:
            if side is None:
                joints.append(WHOLEBODY.index(node.joint))
            else:
                long_side = _SIDE_NAMES[side]
                if node.joint in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
                    joints.append(WHOLEBODY.index(f"{long_side}_{node.joint}"))
                if node.joint in _HAND_JOINTS:
                    joints.append(WHOLEBODY.index(f"{long_side}_hand_{node.joint}"))
        index_of[name] = len(nodes)
        nodes.append(_Resolved(name, -1 if parent is None else index_of[parent], offset, node.scale,
                               tuple(rotations), tuple(joints)))

    for node in _CENTRE:
        add(node, None)
    for side in ("r", "l"):
        for node in _SIDE:
            add(node, side)
    return tuple(nodes)


NODES = _resolve()
_covered = sorted(j for node in NODES for j in node.joints)
assert _covered == list(range(WHOLEBODY.num_joints)), "the kinematic tree must produce every wholebody joint"


def rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about a coordinate axis. angle: (T,) radians -> (T, 3, 3)."""
    cos, sin = np.cos(angle), np.sin(angle)
    matrices = np.zeros(angle.shape + (3, 3))
    a, b = [(1, 2), (2, 0), (0, 1)][axis]
    matrices[..., axis, axis] = 1.0
    matrices[..., a, a] = cos
    matrices[..., a, b] = -sin
    matrices[..., b, a] = sin
    matrices[..., b, b] = cos
    return matrices


def forward_kinematics(angles: dict[str, np.ndarray], root: np.ndarray, shape: BodyShape) -> np.ndarray:
    """Joint positions in the subject frame.

    angles: DOF name -> (T,) radians; a DOF left out stays at 0 (the rest pose).
    root: (T, 3) pelvis position in metres.
    Returns (T, V, 3) float64 in ``wholebody`` joint order.
    """
    unknown = sorted(set(angles) - set(DOFS))
    if unknown:
        raise KeyError(f"unknown DOFs {unknown}; known: {', '.join(DOFS)}")
    frames = root.shape[0]
    joints = np.zeros((frames, WHOLEBODY.num_joints, 3))
    orientations: list[np.ndarray] = []
    positions: list[np.ndarray] = []
    identity = np.broadcast_to(np.eye(3), (frames, 3, 3))
    for node in NODES:
        if node.parent < 0:
            parent_orientation, parent_position = identity, root
        else:
            parent_orientation, parent_position = orientations[node.parent], positions[node.parent]
        length = getattr(shape, node.scale) if node.scale else 1.0
        position = parent_position + parent_orientation @ (node.offset * length)
        orientation = parent_orientation
        for axis, dof, sign in node.rotations:
            angle = angles.get(dof)
            if angle is not None:
                orientation = orientation @ rotation(axis, sign * angle)
        orientations.append(orientation)
        positions.append(position)
        for joint in node.joints:
            joints[:, joint] = position
    return joints
