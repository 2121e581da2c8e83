"""The simulated RGB-D sensor: camera placement, keypoint noise, OpenPose-like missing joints,
2D projection and a rendered depth image.

Camera frame (what the datasets store): OpenCV convention, x right in the image, y down, z along
the optical axis, metres. The camera stands in front of the subject (the subject faces it), so
the subject's right appears on the image's left.

Missing joints follow what the thesis measured with OpenPose (Tables 6.1 and 6.4):

- body joints are almost always found: each one is lost in a frame with a small probability, and
  rarely a whole recording loses the body;
- hands are found far less often, and mostly one at a time: in a recording a hand is either *well
  seen* or *poorly seen* (turned away, occluded by the body, outside the hand detector's crop);
  one hand is poorly seen in ``one_hand_poor`` of the recordings, both in ``both_hands_poor``;
  which one depends on the camera's side (a camera on the subject's right sees the right hand);
- a hand is lost as a whole in a frame (the hand detector fails) or keypoint by keypoint, the
  fingertips most often, then the middle joints, the knuckles and the wrist.

Noise grows from the body to the fingertips, larger along the optical axis (depth) than across;
fingertips now and then take the depth of the background behind them (the contour effect the
thesis describes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_tools.synthetic.kinematics import WHOLEBODY


def _check_range(name: str, bounds: tuple[float, float], low: float = 0.0) -> None:
    if not low <= bounds[0] <= bounds[1]:
        raise ValueError(f"{name} must be an increasing pair >= {low}, got {list(bounds)}")


def _check_probability(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value}")


@dataclass(frozen=True)
class CameraConfig:
    """Where the camera stands and how it records.

    views_deg: azimuth of each camera id (1-based, in order) around the subject; 0 = straight in
    front, positive = towards the subject's right. Every take is seen by every view.
    """

    distance: tuple[float, float] = (2.3, 2.7)
    height: tuple[float, float] = (1.0, 1.4)
    views_deg: tuple[float, ...] = (0.0,)
    azimuth_jitter_deg: float = 10.0
    roll_jitter_deg: float = 2.0
    subject_offset: float = 0.1  # std of the subject's position on the floor, metres
    fps: float = 6.5
    fps_jitter: float = 0.1  # relative std of each frame interval
    duration: tuple[float, float] = (4.5, 5.5)  # seconds per recording
    fx: float = 600.0
    fy: float = 600.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    image_height: int = 480

    def __post_init__(self) -> None:
        _check_range("camera.distance", self.distance, 0.5)
        _check_range("camera.height", self.height)
        _check_range("camera.duration", self.duration, 0.1)
        if not self.views_deg:
            raise ValueError("camera.views_deg needs at least one view")
        if self.fps <= 0:
            raise ValueError(f"camera.fps must be > 0, got {self.fps}")
        if self.width <= 0 or self.image_height <= 0:
            raise ValueError("camera.width and camera.image_height must be > 0")


@dataclass(frozen=True)
class NoiseConfig:
    """Keypoint noise std in metres, across the optical axis; along it times ``depth_factor``."""

    body: float = 0.008
    hand_wrist: float = 0.010
    hand_knuckle: float = 0.012
    hand_middle: float = 0.015
    hand_tip: float = 0.02
    depth_factor: float = 1.5
    tip_background: float = 0.02  # probability a fingertip takes the background's depth
    background_depth: tuple[float, float] = (0.1, 0.6)  # metres behind the hand

    def __post_init__(self) -> None:
        for name in ("body", "hand_wrist", "hand_knuckle", "hand_middle", "hand_tip", "depth_factor"):
            if getattr(self, name) < 0:
                raise ValueError(f"noise.{name} must be >= 0, got {getattr(self, name)}")
        _check_probability("noise.tip_background", self.tip_background)
        _check_range("noise.background_depth", self.background_depth)


@dataclass(frozen=True)
class MissingConfig:
    """The OpenPose-like missing-joint model (see the module docstring); probabilities."""

    body_joint: float = 0.004  # one body joint lost in one frame
    body_lost: float = 0.002  # a recording whose body is lost in almost every frame
    one_hand_poor: float = 0.55
    both_hands_poor: float = 0.015
    right_poor_share: float = 0.55  # of the one-poor-hand recordings, the right hand, camera straight ahead
    view_bias: float = 1.0  # logit shift per 45 degrees of camera azimuth (to the right: left hand poorer)
    hand_dropout: float = 0.15  # a well-seen hand lost as a whole in one frame
    poor_hand_dropout: float = 0.75
    wrist: float = 0.01  # per keypoint and frame, well-seen hand
    knuckle: float = 0.02
    middle: float = 0.04
    tip: float = 0.08
    poor_factor: float = 4.0  # keypoint loss multiplier for a poorly seen hand

    def __post_init__(self) -> None:
        for name in ("body_joint", "body_lost", "one_hand_poor", "both_hands_poor", "right_poor_share",
                     "hand_dropout", "poor_hand_dropout", "wrist", "knuckle", "middle", "tip"):
            _check_probability(f"missing.{name}", getattr(self, name))
        if self.one_hand_poor + self.both_hands_poor > 1.0:
            raise ValueError("missing.one_hand_poor + missing.both_hands_poor must not exceed 1")
        if self.poor_factor < 1.0:
            raise ValueError(f"missing.poor_factor must be >= 1, got {self.poor_factor}")


@dataclass(frozen=True)
class Camera:
    """A placed camera. rotation: (3, 3), rows are the camera axes in the subject frame."""

    position: np.ndarray
    rotation: np.ndarray
    azimuth_deg: float

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) subject-frame points -> camera frame."""
        return (points - self.position) @ self.rotation.T


def place_camera(rng: np.random.Generator, config: CameraConfig, view_deg: float, look_at: np.ndarray) -> Camera:
    """A camera about ``distance`` in front of ``look_at`` at azimuth ``view_deg`` (+ jitter)."""
    azimuth = view_deg + rng.normal(0.0, config.azimuth_jitter_deg)
    distance = rng.uniform(*config.distance)
    height = rng.uniform(*config.height)
    theta = np.deg2rad(azimuth)
    position = np.array([look_at[0] + distance * np.sin(theta), look_at[1] + distance * np.cos(theta), height])
    forward = look_at - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    roll = np.deg2rad(rng.normal(0.0, config.roll_jitter_deg))
    right, down = np.cos(roll) * right + np.sin(roll) * down, -np.sin(roll) * right + np.cos(roll) * down
    return Camera(position, np.stack([right, down, forward]), float(azimuth))


# Joint kinds of the wholebody layout, for noise and missing rates.
_BODY = np.array([name.split("_hand_")[0] == name for name in WHOLEBODY.joint_names])
_KIND = np.array([
    "body" if body else ("wrist" if name.endswith("wrist") else "tip" if name.endswith("tip")
                         else "knuckle" if name.endswith("mcp") else "middle")
    for name, body in zip(WHOLEBODY.joint_names, _BODY)
])
LEFT_HAND = np.array(WHOLEBODY.groups["left_hand"])
RIGHT_HAND = np.array(WHOLEBODY.groups["right_hand"])
BODY = np.array(WHOLEBODY.groups["body"])


def joint_noise_std(config: NoiseConfig) -> np.ndarray:
    """(V,) across-axis noise std per wholebody joint."""
    table = {"body": config.body, "wrist": config.hand_wrist, "knuckle": config.hand_knuckle,
             "middle": config.hand_middle, "tip": config.hand_tip}
    return np.array([table[kind] for kind in _KIND])


def add_noise(rng: np.random.Generator, joints: np.ndarray, config: NoiseConfig) -> np.ndarray:
    """joints: (T, V, 3) camera frame -> noisy copy."""
    std = joint_noise_std(config)[None, :, None] * np.array([1.0, 1.0, config.depth_factor])
    noisy = joints + rng.normal(size=joints.shape) * std
    tips = _KIND == "tip"
    background = rng.random(joints.shape[:2]) < config.tip_background
    background &= tips[None, :]
    noisy[..., 2] += background * rng.uniform(*config.background_depth, size=joints.shape[:2])
    return noisy


def missing_mask(rng: np.random.Generator, frames: int, config: MissingConfig, azimuth_deg: float) -> np.ndarray:
    """(T, V) True where the joint is observed."""
    observed = rng.random((frames, WHOLEBODY.num_joints)) >= config.body_joint
    observed[:, ~_BODY] = True
    if rng.random() < config.body_lost:
        observed[rng.random(frames) < 0.95, :] = False
    draw = rng.random()
    poor = {"left": False, "right": False}
    if draw < config.both_hands_poor:
        poor = {"left": True, "right": True}
    elif draw < config.both_hands_poor + config.one_hand_poor:
        logit = np.log(config.right_poor_share / max(1.0 - config.right_poor_share, 1e-9))
        logit -= config.view_bias * azimuth_deg / 45.0
        right = rng.random() < 1.0 / (1.0 + np.exp(-logit))
        poor = {"left": not right, "right": right}
    rates = {"wrist": config.wrist, "knuckle": config.knuckle, "middle": config.middle, "tip": config.tip}
    for side, joints in (("left", LEFT_HAND), ("right", RIGHT_HAND)):
        factor = config.poor_factor if poor[side] else 1.0
        dropout = config.poor_hand_dropout if poor[side] else config.hand_dropout
        keypoint = np.array([min(rates[kind] * factor, 1.0) for kind in _KIND[joints]])
        seen = rng.random((frames, len(joints))) >= keypoint
        seen &= (rng.random(frames) >= dropout)[:, None]
        observed[:, joints] &= seen
    return observed


# ---------------------------------------------------------------------------------------------
# 2D projection and a rendered depth image, for exercising depth lifting end to end.


def project(points: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(..., 3) camera-frame metres -> (..., 2) pixel coordinates (u, v); NaN stays NaN."""
    z = points[..., 2]
    return np.stack([camera.fx * points[..., 0] / z + camera.cx, camera.fy * points[..., 1] / z + camera.cy], -1)


# Limb radii (metres) by bone, as (child, parent) of the wholebody layout -> radius.
def _bone_radius(child: int, parent: int) -> float:
    names = WHOLEBODY.joint_names[child], WHOLEBODY.joint_names[parent]
    if "_hand_" in names[0]:
        return 0.018 if names[1].endswith("wrist") and not names[0].endswith("thumb_mcp") else 0.009
    table = {"head": 0.09, "neck": 0.06, "pelvis": 0.13, "right_shoulder": 0.06, "left_shoulder": 0.06,
             "right_elbow": 0.045, "left_elbow": 0.045, "right_wrist": 0.035, "left_wrist": 0.035,
             "right_hip": 0.09, "left_hip": 0.09, "right_knee": 0.065, "left_knee": 0.065,
             "right_ankle": 0.05, "left_ankle": 0.05}
    return table[names[0]]


_CAPSULES = tuple((child, parent, _bone_radius(child, parent)) for child, parent in WHOLEBODY.bones)


def render_depth(joints: np.ndarray, camera: CameraConfig, rng: np.random.Generator, *,
                 wall: float, invalid: float = 0.01) -> np.ndarray:
    """A depth image of the body as capsules around its bones in front of a wall.

    joints: (V, 3) camera frame, complete (the true pose). wall: depth of the background, metres.
    Returns (image_height, width) uint16 millimetres, 0 where the sensor gives no return.
    """
    height, width = camera.image_height, camera.width
    depth = np.full(height * width, wall, dtype=np.float64)
    for child, parent, radius in _CAPSULES:
        start, end = joints[parent], joints[child]
        samples = max(int(np.linalg.norm(end - start) / 0.008), 2)
        centres = start + np.linspace(0.0, 1.0, samples)[:, None] * (end - start)
        reach = int(np.ceil(camera.fx * radius / max(float(centres[:, 2].min()), 0.1)))
        offsets = np.arange(-reach, reach + 1)
        du, dv = np.meshgrid(offsets, offsets)
        du, dv = du.ravel(), dv.ravel()
        centre_px = project(centres, camera)
        u = np.round(centre_px[:, 0:1]).astype(np.int64) + du[None, :]
        v = np.round(centre_px[:, 1:2]).astype(np.int64) + dv[None, :]
        # Metric distance of each pixel's ray from the centre, at the centre's depth.
        across = np.hypot(u - centre_px[:, 0:1], v - centre_px[:, 1:2]) * centres[:, 2:3] / camera.fx
        inside = (across < radius) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
        surface = centres[:, 2:3] - np.sqrt(np.clip(radius**2 - across**2, 0.0, None))
        np.minimum.at(depth, (v * width + u)[inside], surface[inside])
    depth += rng.normal(0.0, 0.002, size=depth.shape)
    depth[rng.random(depth.shape) < invalid] = 0.0
    return np.round(np.clip(depth, 0.0, 65.0) * 1000.0).astype(np.uint16).reshape(height, width)
