"""Live recognition: wholebody frames in, one decision per frame out.

A ``Frame`` is one pose-stack sample in jaxshift's ``wholebody`` layout (``jaxshift.skeleton``):
39 joints = body 0..14, left hand 15..26, right hand 27..38, each with a detection confidence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxshift.skeleton import get_layout

WHOLEBODY = get_layout("wholebody")


@dataclass(frozen=True)
class Frame:
    """One wholebody frame.

    joints: (39, 3) float, the ``wholebody`` layout of ``jaxshift.skeleton`` (x, y, z; metres for 3D
        sources, or 2D + depth after lifting). Coordinates of undetected joints may be anything finite.
    confidence: (39,) in [0, 1]; 0 = joint not detected (its coordinates are ignored).
    timestamp: seconds, any origin; must not decrease within one stream.
    """

    joints: np.ndarray
    confidence: np.ndarray
    timestamp: float

    def __post_init__(self) -> None:
        joints = np.asarray(self.joints, dtype=np.float32)
        confidence = np.asarray(self.confidence, dtype=np.float32)
        num = WHOLEBODY.num_joints
        if joints.shape != (num, 3):
            raise ValueError(f"Frame.joints: expected shape ({num}, 3) (wholebody layout, x y z), got {joints.shape}")
        if confidence.shape != (num,):
            raise ValueError(f"Frame.confidence: expected shape ({num},), got {confidence.shape}")
        if not np.all(np.isfinite(joints)):
            bad = sorted({int(v) for v in np.argwhere(~np.isfinite(joints))[:, 0]})
            raise ValueError(f"Frame.joints: non-finite coordinates at joints {bad} ({[WHOLEBODY.joint_names[v] for v in bad]})")
        if not np.all(np.isfinite(confidence)) or np.any(confidence < 0) or np.any(confidence > 1):
            raise ValueError("Frame.confidence: every value must be finite and in [0, 1]")
        timestamp = float(self.timestamp)
        if not np.isfinite(timestamp):
            raise ValueError(f"Frame.timestamp: must be a finite number of seconds, got {self.timestamp!r}")
        # Read-only copies: a frame kept in a window must not change when the caller reuses its buffer.
        joints = joints.copy()
        confidence = confidence.copy()
        joints.flags.writeable = False
        confidence.flags.writeable = False
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "confidence", confidence)
        object.__setattr__(self, "timestamp", timestamp)
