"""2D + depth -> 3D lifting against a rendered synthetic scene with known geometry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jaxshift.skeleton import get_layout
from data_tools.lift import Intrinsics, LiftOptionError, LiftOptions, LiftSettings, back_project, lift_frame, lift_sequence, project, sample_depth

# Deliberately unequal focal lengths and an off-centre principal point, so swapped terms fail.
CAMERA = Intrinsics(cx=330.0, cy=235.0, fx=610.0, fy=570.0)
HEIGHT, WIDTH = 480, 640


def render_plane(normal: np.ndarray, offset: float) -> np.ndarray:
    """Depth in metres of the plane normal . X = offset seen through every pixel centre, (H, W)."""
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    rays = np.stack([(u - CAMERA.cx) / CAMERA.fx, (v - CAMERA.cy) / CAMERA.fy, np.ones_like(u)], axis=-1)
    return offset / (rays @ normal)


def to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    return np.rint(depth_m * 1000.0).astype(np.uint16)


def points_on_plane(normal: np.ndarray, offset: float, pixels: np.ndarray) -> np.ndarray:
    """The 3D points of the plane that project to ``pixels`` (N, 2)."""
    rays = np.stack([(pixels[:, 0] - CAMERA.cx) / CAMERA.fx, (pixels[:, 1] - CAMERA.cy) / CAMERA.fy,
                     np.ones(len(pixels))], axis=-1)
    return rays * (offset / (rays @ normal))[:, None]


def test_projection_round_trip_is_exact() -> None:
    points = np.array([[0.3, -0.2, 2.0], [-0.5, 0.4, 1.2], [0.0, 0.0, 3.5]])
    uv = project(points, CAMERA)
    np.testing.assert_allclose(back_project(uv, points[:, 2], CAMERA), points, atol=1e-12)


def test_lifting_recovers_points_on_a_tilted_plane_from_a_millimetre_depth_image() -> None:
    normal = np.array([0.2, -0.1, 1.0])
    normal /= np.linalg.norm(normal)
    depth = to_millimetres(render_plane(normal, 2.0))
    rng = np.random.default_rng(0)
    pixels = np.stack([rng.uniform(20, WIDTH - 20, 30), rng.uniform(20, HEIGHT - 20, 30)], axis=-1)
    truth = points_on_plane(normal, 2.0, pixels)
    windows = np.full(30, 5)
    rules = np.array(["median"] * 30, dtype=object)
    joints, mask = lift_frame(pixels, np.ones(30, bool), depth, CAMERA, windows, rules)
    assert mask.all()
    # Error budget: 0.5 mm depth quantisation plus the sub-pixel offset of the keypoint from the pixel centre.
    np.testing.assert_allclose(joints, truth, atol=2e-3)
    # The thesis's printed form x = (u - cx) / z * fx would be wrong by orders of magnitude.
    wrong_x = (pixels[:, 0] - CAMERA.cx) / truth[:, 2] * CAMERA.fx
    assert np.abs(wrong_x - truth[:, 0]).max() > 1.0


def scene_with_hand() -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Back wall at 3 m, a torso box at 2 m, a small hand patch at 1.5 m (rows 100-119, cols 300-319)."""
    depth = np.full((HEIGHT, WIDTH), 3.0)
    depth[150:400, 250:450] = 2.0
    depth[100:120, 300:320] = 1.5
    return to_millimetres(depth), (100, 120, 300, 320)


def test_hand_rule_takes_the_nearest_surface_at_the_contour_where_the_median_fails() -> None:
    depth, (top, _, left, _) = scene_with_hand()
    # A hand keypoint on the patch's top-left corner: most of a 7x7 window sees the 3 m wall.
    uv = np.array([[left + 0.0, top + 0.0]])
    for rule, expected in (("min", 1.5), ("median", 3.0)):
        z = sample_depth(depth, uv, np.array([True]), np.array([7]), np.array([rule], dtype=object)) / 1000.0
        assert z[0] == pytest.approx(expected)


def test_no_valid_depth_outside_image_or_undetected_means_missing() -> None:
    depth, _ = scene_with_hand()
    depth[200:220, 100:120] = 0  # a hole: the sensor measured nothing there
    uv = np.array([[110.0, 210.0], [-5.0, 10.0], [WIDTH + 3.0, 10.0], [400.0, 300.0], [400.0, 300.0]])
    valid = np.array([True, True, True, True, False])
    joints, mask = lift_frame(uv, valid, depth, CAMERA, np.full(5, 5), np.array(["median"] * 5, dtype=object))
    np.testing.assert_array_equal(mask, [False, False, False, True, False])
    assert np.isnan(joints[~mask]).all()
    assert joints[3, 2] == pytest.approx(2.0)


def test_window_rules_per_joint_group_and_depth_scale() -> None:
    settings = LiftSettings(depth_scale=0.01, default_window=3, windows=(("hands", 7),))
    windows, rules = settings.per_joint("wholebody")
    assert windows[0] == 3 and windows[20] == 7 and rules[0] == "median" and rules[20] == "min"
    depth = np.full((2, HEIGHT, WIDTH), 150, dtype=np.uint16)  # centimetres
    uv = np.tile(np.array([[320.0, 240.0]]), (2, 39, 1))
    joints, mask = lift_sequence(uv, np.ones((2, 39), bool), depth, CAMERA, "wholebody", settings)
    assert mask.all() and np.allclose(joints[..., 2], 1.5)
    with pytest.raises(ValueError, match="odd"):
        LiftSettings(default_window=4).per_joint("wholebody")
    with pytest.raises(ValueError, match="no joint group"):
        LiftSettings(windows=(("tail", 3),)).per_joint("wholebody")
    with pytest.raises(ValueError, match="depth images"):
        lift_sequence(uv, np.ones((2, 39), bool), depth[:1], CAMERA, "wholebody")


def test_intrinsics_parse_and_validate() -> None:
    assert Intrinsics.parse([1, 2, 3, 4]) == Intrinsics(1.0, 2.0, 3.0, 4.0)
    assert Intrinsics.parse({"cx": 1, "cy": 2, "fx": 3, "fy": 4}) == Intrinsics(1.0, 2.0, 3.0, 4.0)
    with pytest.raises(ValueError, match="fx"):
        Intrinsics(1.0, 2.0, 0.0, 4.0)
    with pytest.raises(ValueError, match="cx, cy, fx, fy"):
        Intrinsics.parse([1, 2, 3])


def test_lift_options_parse_a_mapping_validate_each_field_and_give_the_settings() -> None:
    options = LiftOptions.parse({"images": "d.npy", "intrinsics": {"cx": 1, "cy": 2, "fx": 3, "fy": 4},
                                 "scale": 0.01, "hand_window": 7, "hand_rule": "median"})
    assert options.images == Path("d.npy") and options.intrinsics == Intrinsics(1.0, 2.0, 3.0, 4.0)
    windows, rules = options.settings.per_joint("wholebody")
    hands = list(get_layout("wholebody").groups["hands"])
    assert windows[hands].tolist() == [7] * len(hands) and windows[0] == 5 and set(rules) == {"median"}
    assert options.settings.depth_scale == 0.01
    for value, field in [({"images": "d.npy"}, "intrinsics"), ({"intrinsics": [1, 2, 3, 4]}, "images"),
                         ({"images": "d.npy", "intrinsics": [1, 2, 3, 4], "scale": 0}, "scale"),
                         ({"images": "d.npy", "intrinsics": [1, 2, 3, 4], "body_rule": "max"}, "body_rule"),
                         ({"images": "d.npy", "intrinsics": [1, 2, 3, 4], "window": 3}, "window"),
                         ("d.npy", "")]:
        with pytest.raises(LiftOptionError) as error:
            LiftOptions.parse(value)
        assert error.value.field == field
