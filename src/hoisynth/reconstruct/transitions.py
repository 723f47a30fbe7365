"""Grasp and release detection from the wrist track (FlowHOI Supp. C, plus a proximity gate).

The paper's rule: smooth the wrist trajectory with a Gaussian (sigma = 2 frames), take the wrist
speed, and mark frames where the speed is the minimum of a 1 s window around them and the wrist
orientation changes by more than 30 deg across that window. hoisynth adds a **proximity gate**:
a grasp needs the thumb and at least two more fingertips within ``gate_distance`` of the object
surface. Without the gate, wrists that barely rotate on the approach (as in the synthetic data)
give no candidate at all, and any pause of the hand in the air counts as a grasp; so the
orientation test is optional (``require_orientation``), the gate is not.

Release: after at least ``min_hold_s`` of holding, the hand opens: the first frame from which the
mean distance of the ``min_fingertips`` nearest tips (with the object fixed in the hand, smoothed)
stays above ``release_distance`` for ``persist`` frames; the release is the end of the still phase of the last wrist-speed minimum in
the second before that (the hand stops, lets go, then moves away).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

__all__ = [
    "TransitionConfig",
    "detect_grasp",
    "detect_release",
    "gate_open",
    "orientation_change",
    "speed_minima",
    "wrist_speed",
]


@dataclass(frozen=True)
class TransitionConfig:
    """Settings of the transition rule (frames and seconds, metres, degrees)."""

    sigma: float = 2.0
    window_s: float = 1.0
    min_orientation_deg: float = 30.0
    require_orientation: bool = False
    gate_distance: float = 0.03
    release_distance: float = 0.02
    min_fingertips: int = 3
    min_hold_s: float = 0.5
    persist: int = 3
    still_tolerance: float = 0.02


def wrist_speed(positions: np.ndarray, fps: float, sigma: float = 2.0) -> np.ndarray:
    """(T,) speed in m/s of the Gaussian-smoothed (T, 3) wrist positions (central differences)."""
    p = gaussian_filter1d(np.asarray(positions, np.float64), sigma, axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(p, axis=0), axis=1) * fps


def speed_minima(speed: np.ndarray, half_window: int) -> np.ndarray:
    """Frames whose speed is the minimum of the window [t - half_window, t + half_window]."""
    T = len(speed)
    out = [
        t
        for t in range(T)
        if speed[t] <= speed[max(0, t - half_window) : min(T, t + half_window + 1)].min()
    ]
    return np.asarray(out, np.int64)


def orientation_change(rotations: np.ndarray, t: int, half_window: int, sigma: float) -> float:
    """Degrees between the (smoothed) wrist orientations at both ends of the window around t."""
    rv = Rotation.from_matrix(rotations).as_rotvec()
    rv = gaussian_filter1d(rv, sigma, axis=0, mode="nearest")
    T = len(rv)
    a, b = (
        Rotation.from_rotvec(rv[max(0, t - half_window)]),
        Rotation.from_rotvec(rv[min(T - 1, t + half_window)]),
    )
    return float(np.degrees((a.inv() * b).magnitude()))


def gate_open(tip_distance: np.ndarray, distance: float, min_tips: int) -> np.ndarray:
    """(T,) bool: the thumb and ``min_tips - 1`` other tips of (T, 5) distances are within."""
    near = np.abs(tip_distance) <= distance
    return near[:, 0] & (near[:, 1:].sum(1) >= min_tips - 1)


def detect_grasp(
    wrist_positions: np.ndarray,
    wrist_rotations: np.ndarray,
    tip_distance: np.ndarray,
    fps: float,
    config: TransitionConfig = TransitionConfig(),
    start: int = 0,
) -> int | None:
    """The first grasp frame at or after ``start``, or None.

    Args:
        wrist_positions: (T, 3); wrist_rotations: (T, 3, 3).
        tip_distance: (T, 5) signed distances of the thumb..pinky tips to the object surface
            at the object's pose in each frame (metres).
    """
    half = max(1, int(round(config.window_s * fps / 2)))
    speed = wrist_speed(wrist_positions, fps, config.sigma)
    gate = gate_open(gaussian_filter1d(tip_distance, 1.0, axis=0, mode="nearest"),
                     config.gate_distance, config.min_fingertips)  # fmt: skip
    for t in speed_minima(speed, half):
        if t < start or not gate[t]:
            continue
        if config.require_orientation and (
            orientation_change(wrist_rotations, int(t), half, config.sigma)
            <= config.min_orientation_deg
        ):
            continue
        return int(t)
    return None


def detect_release(
    wrist_positions: np.ndarray,
    tip_distance_held: np.ndarray,
    grasp: int,
    fps: float,
    config: TransitionConfig = TransitionConfig(),
) -> int | None:
    """The release frame after ``grasp``, or None when the hand holds on to the end.

    Args:
        tip_distance_held: (T, 5) tip distances to the object as the hand would carry it
            (fixed in the hand from the grasp frame).
    """
    T = len(wrist_positions)
    half = max(1, int(round(config.window_s * fps / 2)))
    first = grasp + max(1, int(round(config.min_hold_s * fps)))
    # robust to one badly tracked finger: the mean of the nearest ``min_fingertips`` tips
    nearest = np.sort(np.abs(tip_distance_held), axis=1)[:, : config.min_fingertips].mean(1)
    held = gaussian_filter1d(nearest, config.sigma, mode="nearest") <= config.release_distance
    t_open = None
    for t in range(first, T - config.persist + 1):
        if not held[t : t + config.persist].any():
            t_open = t
            break
    if t_open is None:
        return None
    speed = wrist_speed(wrist_positions, fps, config.sigma)
    lo = max(first, t_open - 2 * half)
    minima = [int(t) for t in speed_minima(speed, half) if lo <= t <= t_open]
    if not minima:
        return int(t_open)
    t = minima[-1]
    floor = speed[t] + config.still_tolerance
    while t + 1 < t_open and speed[t + 1] <= floor:
        t += 1
    return int(t)
