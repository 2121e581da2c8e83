"""2D keypoints + depth image -> 3D camera-space joints (the thesis's RGB-D setup).

For each keypoint (u, v) in pixels of a depth image registered to the colour image:

1. look at the ``window`` x ``window`` pixels centred on (round(u), round(v)), clipped to the image;
2. keep the non-zero, finite depth values there (0 is the sensor's "no measurement");
3. depth = their median (``"median"``, robust for body joints) or their smallest value (``"min"``,
   for hand keypoints, which often sit on the body contour where the window also sees the background);
4. z = depth * depth_scale (default 0.001: millimetres -> metres), then the pinhole back-projection
   x = (u - cx) * z / fx, y = (v - cy) * z / fy.

A keypoint that was not detected, lies outside the image, or has no valid depth in its window is
missing (mask False): no depth is ever invented. (The thesis prints x = (u - cx) / z * fx, which is
dimensionally wrong; this is the correct form.)
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, Mapping, Sequence as Seq

import numpy as np

from data_tools.readers.common import shown
from jaxshift.skeleton import get_layout

Rule = Literal["median", "min"]
RULES: tuple[str, ...] = ("median", "min")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the (colour) camera the keypoints and the registered depth image share, in pixels."""

    cx: float
    cy: float
    fx: float
    fy: float

    def __post_init__(self) -> None:
        values = (self.cx, self.cy, self.fx, self.fy)
        if not all(np.isfinite(value) for value in values):
            raise ValueError(f"intrinsics must be finite, got {values}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths fx, fy must be > 0, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def parse(cls, value: "Intrinsics | Seq[float] | dict[str, float]") -> "Intrinsics":
        """From an Intrinsics, a (cx, cy, fx, fy) sequence or a {cx, cy, fx, fy} mapping (as in a YAML config)."""
        if isinstance(value, Intrinsics):
            return value
        if isinstance(value, dict):
            unknown = set(value) - {"cx", "cy", "fx", "fy"}
            if unknown or len(value) != 4:
                raise ValueError(f"intrinsics mapping needs exactly cx, cy, fx, fy; got {sorted(value)}")
            return cls(**{key: float(number) for key, number in value.items()})
        values = list(value)
        if len(values) != 4:
            raise ValueError(f"intrinsics must be (cx, cy, fx, fy), got {len(values)} values")
        return cls(*(float(number) for number in values))


@dataclass(frozen=True)
class LiftSettings:
    """How each joint group of a layout takes its depth.

    windows / rules: joint group name (of the layout's ``groups``, e.g. "body", "hands") -> window size
    in pixels (odd, >= 1) / depth rule; joints in no listed group use ``default_window`` / ``default_rule``.
    """

    depth_scale: float = 0.001
    default_window: int = 5
    default_rule: Rule = "median"
    windows: tuple[tuple[str, int], ...] = ()
    rules: tuple[tuple[str, Rule], ...] = (("hands", "min"),)

    def per_joint(self, layout_name: str) -> tuple[np.ndarray, np.ndarray]:
        """(V,) window sizes and (V,) rule names for the joints of ``layout_name``."""
        layout = get_layout(layout_name)
        windows = np.full(layout.num_joints, self.default_window, dtype=np.int64)
        rules = np.full(layout.num_joints, self.default_rule, dtype=object)
        for group, size in self.windows:
            windows[list(_group(layout_name, group))] = size
        for group, rule in self.rules:
            rules[list(_group(layout_name, group))] = rule
        for size in windows:
            _check_window(int(size))
        for rule in rules:
            _check_rule(str(rule))
        return windows, rules


class LiftOptionError(ValueError):
    """A ``LiftOptions`` field with a value lifting cannot use; ``field`` names it ("" for the value as a
    whole), ``expected`` completes "expected ..." (readers report it as the option ``depth.<field>``)."""

    def __init__(self, field: str, value: Any, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field or 'depth'}: got {shown(value, 80)}; expected {expected}")

    def __reduce__(self) -> tuple[type, tuple[str, Any, str]]:
        return (type(self), (self.field, self.value, self.expected))


# The flat reader options that ``LiftOptions`` replaced -> the field that now holds them.
FLAT_OPTIONS: dict[str, str] = {
    "intrinsics": "intrinsics",
    "depth_scale": "scale",
    "body_window": "body_window",
    "hand_window": "hand_window",
    "body_rule": "body_rule",
    "hand_rule": "hand_rule",
}
NEW_SPELLING = "depth: {images: PATH, intrinsics: [cx, cy, fx, fy], scale: 0.001, body_window: 5, hand_window: 5, body_rule: median, hand_rule: min}"


@dataclass(frozen=True)
class LiftOptions:
    """Everything a reader needs to lift 2D keypoints with depth: the reader option ``depth``
    (YAML ``source.options.depth: {images: ..., intrinsics: ...}``).

    images: a ``.npy`` (T, H, W) array, or a directory of per-frame (H, W) ``.npy`` files sorted by name;
        a reader of several sequences looks for sequence X's images at ``images/X.npy`` or ``images/X/``.
        Values are raw sensor units (0 = no measurement); times ``scale`` they are metres.
    intrinsics: the colour camera's pinhole intrinsics (the depth images are registered to it).
    body_window / hand_window: odd window sizes in pixels for the body joints / the hand joints.
    body_rule / hand_rule: "median" or "min" (module docstring).
    """

    images: Path
    intrinsics: Intrinsics
    scale: float = 0.001
    body_window: int = 5
    hand_window: int = 5
    body_rule: Rule = "median"
    hand_rule: Rule = "min"

    def __post_init__(self) -> None:
        if not isinstance(self.images, Path):
            raise LiftOptionError("images", self.images, "a path (a .npy file or a directory of depth images)")
        if not isinstance(self.intrinsics, Intrinsics):
            raise LiftOptionError("intrinsics", self.intrinsics, "Intrinsics (cx, cy, fx, fy)")
        if isinstance(self.scale, bool) or not isinstance(self.scale, (int, float)) or not (np.isfinite(self.scale) and self.scale > 0):
            raise LiftOptionError("scale", self.scale, "a finite number > 0 (sensor unit -> metres, 0.001 for millimetres)")
        for name in ("body_window", "hand_window"):
            size = getattr(self, name)
            if isinstance(size, bool) or not isinstance(size, int) or size < 1 or size % 2 == 0:
                raise LiftOptionError(name, size, "an odd number of pixels >= 1")
        for name in ("body_rule", "hand_rule"):
            if getattr(self, name) not in RULES:
                raise LiftOptionError(name, getattr(self, name), "one of " + ", ".join(repr(rule) for rule in RULES))

    @classmethod
    def parse(cls, value: "LiftOptions | Mapping[str, Any]") -> "LiftOptions":
        """From a LiftOptions or a mapping of its fields (YAML); ``images`` and ``intrinsics`` are required,
        intrinsics as in ``Intrinsics.parse``. Any problem is a LiftOptionError naming the field."""
        if isinstance(value, LiftOptions):
            return value
        if not isinstance(value, Mapping):
            raise LiftOptionError("", value, f"a mapping {{images, intrinsics, ...}}; the flat spelling "
                                  f"'depth: PATH' with 'intrinsics: ...' beside it is now '{NEW_SPELLING}'")
        names = [item.name for item in fields(cls)]
        unknown = sorted(set(value) - set(names))
        if unknown:
            hint = "; 'depth_scale' is now 'scale'" if "depth_scale" in unknown else ""
            raise LiftOptionError(unknown[0], value[unknown[0]], f"nothing: there is no such field (fields: {', '.join(names)}){hint}")
        for required in ("images", "intrinsics"):
            if value.get(required) is None:
                what = "the depth images (a .npy file or a directory)" if required == "images" else "the camera intrinsics (cx, cy, fx, fy)"
                raise LiftOptionError(required, None, what)
        images = value["images"]
        if not isinstance(images, (str, Path)):
            raise LiftOptionError("images", images, "a path (a .npy file or a directory of depth images)")
        try:
            camera = Intrinsics.parse(value["intrinsics"])
        except (TypeError, ValueError) as error:
            raise LiftOptionError("intrinsics", value["intrinsics"],
                                  f"(cx, cy, fx, fy) or {{cx, cy, fx, fy}}, finite, fx and fy > 0 ({error})") from None
        return cls(**{**value, "images": Path(images), "intrinsics": camera})

    @property
    def settings(self) -> LiftSettings:
        """The per-group windows and rules: body joints take the body ones, the ``hands`` group the hand ones."""
        return LiftSettings(depth_scale=float(self.scale), default_window=self.body_window, default_rule=self.body_rule,
                            windows=(("hands", self.hand_window),), rules=(("hands", self.hand_rule),))


def _group(layout_name: str, group: str) -> tuple[int, ...]:
    layout = get_layout(layout_name)
    if group not in layout.groups:
        raise ValueError(f"layout '{layout_name}' has no joint group '{group}'; groups: {sorted(layout.groups)}")
    return layout.groups[group]


def _check_window(size: int) -> None:
    if size < 1 or size % 2 == 0:
        raise ValueError(f"depth window must be an odd number of pixels >= 1, got {size}")


def _check_rule(rule: str) -> None:
    if rule not in RULES:
        raise ValueError(f"depth rule must be one of {RULES}, got {rule!r}")


def sample_depth(depth: np.ndarray, uv: np.ndarray, valid: np.ndarray, windows: np.ndarray, rules: np.ndarray) -> np.ndarray:
    """Raw depth per keypoint, (V,) float64, NaN where there is none.

    depth: (H, W) depth image (0 = no measurement). uv: (V, 2) pixel coordinates (column u, row v).
    valid: (V,) bool, keypoints that were detected. windows: (V,) odd sizes. rules: (V,) "median"/"min".
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth image must be (H, W), got shape {depth.shape}")
    height, width = depth.shape
    result = np.full(len(uv), np.nan, dtype=np.float64)
    for joint in np.flatnonzero(valid):
        u, v = uv[joint]
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        column, row = int(np.rint(u)), int(np.rint(v))
        if not (0 <= column < width and 0 <= row < height):
            continue
        radius = int(windows[joint]) // 2
        patch = depth[max(row - radius, 0): row + radius + 1, max(column - radius, 0): column + radius + 1]
        values = patch[np.isfinite(patch) & (patch > 0)].astype(np.float64)
        if values.size:
            result[joint] = np.median(values) if rules[joint] == "median" else values.min()
    return result


def back_project(uv: np.ndarray, z: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Pinhole back-projection: uv (..., 2) pixels and z (...) metres -> (..., 3) camera-space metres."""
    x = (uv[..., 0] - intrinsics.cx) * z / intrinsics.fx
    y = (uv[..., 1] - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=-1)


def project(points: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Pinhole projection: (..., 3) camera-space points (z > 0) -> (..., 2) pixels (u, v)."""
    z = points[..., 2]
    u = points[..., 0] * intrinsics.fx / z + intrinsics.cx
    v = points[..., 1] * intrinsics.fy / z + intrinsics.cy
    return np.stack([u, v], axis=-1)


def lift_frame(
    uv: np.ndarray,
    valid: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    windows: np.ndarray,
    rules: np.ndarray,
    depth_scale: float = 0.001,
) -> tuple[np.ndarray, np.ndarray]:
    """One frame: uv (V, 2), valid (V,), depth (H, W) -> joints (V, 3) metres (NaN where missing), mask (V,)."""
    z = sample_depth(depth, uv, valid, windows, rules) * depth_scale
    mask = np.isfinite(z)
    joints = back_project(np.asarray(uv, dtype=np.float64), z, intrinsics)
    joints[~mask] = np.nan
    return joints, mask


def lift_sequence(
    uv: np.ndarray,
    valid: np.ndarray,
    depth_frames: Seq[np.ndarray] | np.ndarray,
    intrinsics: Intrinsics,
    layout: str,
    settings: LiftSettings = LiftSettings(),
) -> tuple[np.ndarray, np.ndarray]:
    """A sequence: uv (T, V, 2) and valid (T, V) in ``layout``'s joint order, one depth image per frame
    -> joints (T, V, 3) metres and mask (T, V)."""
    if len(depth_frames) != len(uv):
        raise ValueError(f"{len(uv)} keypoint frames but {len(depth_frames)} depth images")
    windows, rules = settings.per_joint(layout)
    if uv.shape[1] != len(windows):
        raise ValueError(f"keypoints have {uv.shape[1]} joints; layout '{layout}' has {len(windows)}")
    joints = np.full(uv.shape[:2] + (3,), np.nan, dtype=np.float64)
    mask = np.zeros(uv.shape[:2], dtype=bool)
    for frame in range(len(uv)):
        joints[frame], mask[frame] = lift_frame(
            uv[frame], valid[frame], depth_frames[frame], intrinsics, windows, rules, settings.depth_scale
        )
    return joints, mask
