"""Tests for the grasp/interaction boundary detectors (hoisynth.data.boundary)."""

from __future__ import annotations

import numpy as np
import pytest

from hoisynth.data.boundary import (
    contact_counts,
    diffh2o_grasp_boundary,
    flowhoi_transition_frame,
    object_speeds,
)
from hoisynth.errors import HoisynthError

FPS = 30.0
RADIUS = 0.04  # object: a sphere of 4 cm radius


def _sphere_points(n: int, radius: float) -> np.ndarray:
    """(n, 3) Fibonacci points on a sphere."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return radius * np.stack(
        [np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1
    )


OBJ_LOCAL = _sphere_points(600, RADIUS)


def _scene(
    k: int,
    velocity: tuple[float, float, float],
    t: int = 60,
    gap: float = 0.002,
    n_contact: int = 20,
    contact_from: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object at rest through frame k, then moving at ``velocity`` m/s; a hand whose first
    ``n_contact`` vertices sit ``gap`` metres off the surface from ``contact_from`` on (the
    others 10 cm away), moving with the object."""
    frames = np.arange(t)
    transl = np.array([0.1, 0.2, RADIUS]) + np.clip(frames - k, 0, None)[:, None] / FPS * np.array(
        velocity
    )
    obj = transl[:, None, :] + OBJ_LOCAL[None]
    dirs = _sphere_points(40, 1.0)
    offsets = dirs * (RADIUS + 0.10)
    offsets[:n_contact] = dirs[:n_contact] * (RADIUS + gap)
    hand = transl[:, None, :] + offsets[None]
    hand[:contact_from] = transl[:contact_from, None, :] + dirs[None] * (RADIUS + 0.10)
    return transl, hand, obj


def test_object_speeds_use_forward_differences() -> None:
    transl, _, _ = _scene(10, (0.03, 0.04, 0.05))
    lateral, vertical = object_speeds(transl, FPS)
    assert np.all(lateral[:10] == 0) and np.all(vertical[:10] == 0)
    np.testing.assert_allclose(lateral[10:], 0.05, rtol=1e-9)
    np.testing.assert_allclose(vertical[10:], 0.05, rtol=1e-9)


@pytest.mark.parametrize("k", [5, 23, 40])
def test_diffh2o_returns_the_frame_the_grasped_object_starts_moving(k: int) -> None:
    transl, hand, obj = _scene(k, (0.03, 0.0, 0.04))
    assert diffh2o_grasp_boundary(transl, FPS, hand, obj) == k
    assert diffh2o_grasp_boundary(transl, FPS, [hand], obj) == k
    assert diffh2o_grasp_boundary(transl, FPS, hand[None], obj) == k


def test_diffh2o_rejects_motion_without_contact_or_below_threshold() -> None:
    k = 20
    far = _scene(k, (0.03, 0.0, 0.04), gap=0.02)
    assert diffh2o_grasp_boundary(far[0], FPS, far[1], far[2]) is None
    slow = _scene(k, (0.006, 0.006, 0.009))  # |v_xy| = 0.0085, |v_z| = 0.009 < 0.01
    assert diffh2o_grasp_boundary(*_args(slow)) is None
    lateral_only = _scene(k, (0.05, 0.03, 0.0))
    assert diffh2o_grasp_boundary(*_args(lateral_only)) is None
    vertical_only = _scene(k, (0.0, 0.0, 0.05))
    assert diffh2o_grasp_boundary(*_args(vertical_only)) is None
    just_above = _scene(k, (0.0, 0.0101, 0.0101))
    assert diffh2o_grasp_boundary(*_args(just_above)) == k


def _args(scene: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple:
    transl, hand, obj = scene
    return transl, FPS, hand, obj


def test_diffh2o_needs_seven_contact_vertices_and_waits_for_contact() -> None:
    k = 15
    six = _scene(k, (0.02, 0.02, 0.03), n_contact=6)
    seven = _scene(k, (0.02, 0.02, 0.03), n_contact=7)
    assert diffh2o_grasp_boundary(*_args(six)) is None
    assert diffh2o_grasp_boundary(*_args(seven)) == k
    assert diffh2o_grasp_boundary(*_args(six), min_contact_vertices=6) == k
    # Object already moving (pushed) but the hand only touches it from frame k + 7.
    late = _scene(k, (0.02, 0.02, 0.03), contact_from=k + 7)
    assert diffh2o_grasp_boundary(*_args(late)) == k + 7


def test_diffh2o_accepts_a_distance_function_and_two_hands() -> None:
    k = 12
    transl, hand, obj = _scene(k, (0.02, 0.0, 0.05))

    def sphere_sdf(points: np.ndarray, frame: int) -> np.ndarray:
        return np.linalg.norm(points - transl[frame], axis=1) - RADIUS

    assert diffh2o_grasp_boundary(transl, FPS, hand, sphere_sdf) == k
    far_hand = hand + np.array([0.5, 0.0, 0.0])
    assert diffh2o_grasp_boundary(transl, FPS, [far_hand, hand], obj) == k
    assert diffh2o_grasp_boundary(transl, FPS, [far_hand, far_hand], obj) is None
    # "At least 7 vertices of the hand": 4 + 4 contacts split over two hands do not count.
    four = _scene(k, (0.02, 0.0, 0.05), n_contact=4)[1]
    assert diffh2o_grasp_boundary(transl, FPS, [four, four], obj) is None


def test_contact_counts_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    obj = rng.uniform(-0.05, 0.05, size=(4, 300, 3))
    hands = [rng.uniform(-0.06, 0.06, size=(4, 50, 3)), rng.uniform(-0.06, 0.06, size=(4, 80, 3))]
    counts = contact_counts(hands, obj, contact_threshold=0.01)
    for f in range(4):
        for h, verts in enumerate(hands):
            d = np.linalg.norm(verts[f][:, None] - obj[f][None], axis=2).min(axis=1)
            assert counts[f, h] == np.count_nonzero(d <= 0.01)
    partial = contact_counts(hands, obj, 0.01, frames=[2])
    assert np.all(partial[[0, 1, 3]] == -1) and np.array_equal(partial[2], counts[2])


def test_diffh2o_rejects_bad_shapes() -> None:
    transl, hand, obj = _scene(5, (0.02, 0.0, 0.05))
    with pytest.raises(HoisynthError, match="hand_vertices"):
        diffh2o_grasp_boundary(transl, FPS, hand[:-1], obj)
    with pytest.raises(HoisynthError, match="object_vertices_world"):
        diffh2o_grasp_boundary(transl, FPS, hand, obj[:, :, :2])
    with pytest.raises(HoisynthError, match="object_transl"):
        diffh2o_grasp_boundary(transl[:, :2], FPS, hand, obj)
    with pytest.raises(HoisynthError, match="fps"):
        diffh2o_grasp_boundary(transl, 0.0, hand, obj)


# ----------------------------------------------------------------------------------------------
# FlowHOI
# ----------------------------------------------------------------------------------------------


def _speed_profile(t: int, k: int, ramp: int, v0: float) -> np.ndarray:
    """Speed (m/frame) per frame: v0, ramping linearly to 0 at frame k and back to v0."""
    frames = np.arange(t)
    return v0 * np.clip(np.abs(frames - k) / ramp, 0.0, 1.0)


def _turning_path(
    t: int, k: int, turn_deg: float, ramp: int = 20, v0: float = 0.01, rest: int = 0
) -> np.ndarray:
    """(t, 3) wrist path: straight along +x, stopping at frame k, leaving at ``turn_deg``."""
    speed = _speed_profile(t, k, ramp, v0)
    speed[:rest] = 0.0
    a = np.deg2rad(turn_deg)
    after = np.array([np.cos(a), np.sin(a), 0.0])
    dirs = np.where((np.arange(t) <= k)[:, None], np.array([1.0, 0.0, 0.0]), after)
    steps = speed[:, None] * dirs
    steps[0] = 0.0
    return np.array([0.3, -0.1, 0.9]) + np.cumsum(steps, axis=0)


@pytest.mark.parametrize("k", [30, 42, 58])
def test_flowhoi_finds_the_stop_before_a_right_angle_turn(k: int) -> None:
    frame, diag = flowhoi_transition_frame(_turning_path(90, k, 90.0), FPS)
    assert frame is not None and abs(frame - k) <= 1
    assert diag.half_window == 15
    assert diag.direction_change_deg[k, 0] == pytest.approx(90.0, abs=5.0)
    assert diag.per_hand_frame == [frame] and diag.candidates == [[frame]]


def test_flowhoi_ignores_a_pause_on_a_straight_line_and_small_turns() -> None:
    k = 45
    assert flowhoi_transition_frame(_turning_path(90, k, 0.0), FPS)[0] is None
    assert flowhoi_transition_frame(_turning_path(90, k, 20.0), FPS)[0] is None
    frame, _ = flowhoi_transition_frame(_turning_path(90, k, 45.0), FPS)
    assert frame is not None and abs(frame - k) <= 1
    # The threshold is a parameter: 45 degrees no longer counts above 60.
    assert (
        flowhoi_transition_frame(_turning_path(90, k, 45.0), FPS, min_direction_change_deg=60)[0]
        is None
    )


def test_flowhoi_needs_a_speed_minimum_not_just_a_turn() -> None:
    # Constant speed around a circle: the heading turns ~90 degrees per window, but the speed
    # never dips, so there is no transition.
    theta = np.linspace(0.0, 2.5 * np.pi, 120)
    circle = np.stack([0.2 * np.cos(theta), 0.2 * np.sin(theta), np.full_like(theta, 0.9)], 1)
    frame, diag = flowhoi_transition_frame(circle, FPS)
    assert frame is None
    assert np.nanmin(diag.direction_change_deg[20:100, 0]) > 30.0


def test_flowhoi_is_not_fooled_by_the_rest_pose_or_small_noise() -> None:
    k = 50
    path = _turning_path(100, k, 90.0, rest=15)  # hand at rest for the first 15 frames
    frame, _ = flowhoi_transition_frame(path, FPS)
    assert frame is not None and abs(frame - k) <= 1
    noisy = path + np.random.default_rng(0).normal(scale=3e-4, size=path.shape)
    frame, _ = flowhoi_transition_frame(noisy, FPS)
    assert frame is not None and abs(frame - k) <= 2


def test_flowhoi_two_hands_combine_and_idle_hand() -> None:
    left, right = _turning_path(100, 35, 90.0), _turning_path(100, 60, 90.0)
    idle = np.repeat(np.array([[0.0, 0.3, 0.8]]), 100, axis=0)
    both = np.stack([left, right, idle], axis=1)
    latest, diag = flowhoi_transition_frame(both, FPS)
    earliest, _ = flowhoi_transition_frame(both, FPS, combine="earliest")
    assert abs(latest - 60) <= 1 and abs(earliest - 35) <= 1
    assert diag.per_hand_frame[2] is None
    assert diag.smoothed.shape == (100, 3, 3) and diag.speed.shape == (100, 3)


def test_flowhoi_speed_is_the_consecutive_displacement() -> None:
    path = _turning_path(60, 30, 90.0)
    _, diag = flowhoi_transition_frame(path, FPS, sigma_frames=0.0)
    expected = np.linalg.norm(np.diff(path, axis=0), axis=1)
    np.testing.assert_allclose(diag.speed[1:, 0], expected, atol=1e-12)
    np.testing.assert_allclose(diag.speed[1:, 0], _speed_profile(60, 30, 20, 0.01)[1:], atol=1e-12)


def test_flowhoi_rejects_bad_input() -> None:
    with pytest.raises(HoisynthError, match="wrist_positions"):
        flowhoi_transition_frame(np.zeros((10, 2)), FPS)
    with pytest.raises(HoisynthError, match="combine"):
        flowhoi_transition_frame(np.zeros((10, 3)), FPS, combine="mean")
    with pytest.raises(HoisynthError, match="NaN"):
        flowhoi_transition_frame(np.full((10, 3), np.nan), FPS)
