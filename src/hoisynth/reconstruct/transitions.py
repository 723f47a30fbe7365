"""Grasp and release detection from the fitted hand tracks (FlowHOI Supp. C, plus contact cues).

The paper's rule: smooth the wrist trajectory with a Gaussian (sigma = 2 frames), take the wrist
speed, and mark frames where the speed is the minimum of a 1 s window around them and the wrist
orientation changes by more than 30 deg across that window. On its own it finds no candidate
when the wrist barely rotates on the approach, counts any pause in the air as a grasp, and lands
anywhere on the still phase of a grasp (often frames after the hand has closed). hoisynth
therefore adds cues the fitted tracks give:

- **Contact score**: the mean distance of the ``contact_tips`` (2) fingertips nearest the object
  surface (signed distances from the object's SDF, smoothed with sigma = 1 frame). Two tips, not
  "the thumb and two more": precision grasps touch with the thumb and index only, and a fitted
  thumb tip of a power grasp can sit 2-3 cm off the surface.
- **Proximity gate**: a grasp needs the contact score within ``gate_distance`` (3 cm) and the
  thumb tip within ``thumb_gate`` (5 cm) of the surface.
- **Grasp completion** = the start of the wrist's still phase: from the paper's speed minimum,
  back-dated while the speed stays within ``still_tolerance`` of it and the gate stays open (the
  hand stops when the fingers close; the minimum itself falls later on the plateau).
- **Release**: after at least ``min_hold_s`` of holding, the hand opens: the contact score with
  the object held fixed in the hand rises ``release_rise`` (1.5 cm) above its level during the
  hold (relative, so grasps whose fitted tips sit 2 cm off the surface are not released at once)
  for ``persist`` frames; the release is the end of the still phase of the last wrist-speed
  minimum before that (the hand stops, lets go, then moves away), moved later by the lag of the
  smoothing (:func:`smoothing_lag`: a hand that pulls back faster than it set the object down
  has its smoothed speed minimum 1-2 frames early). A giver in a handover is released when its
  fingertips leave the object the receiver carries (``handover_from`` of
  :func:`detect_release`).

``method="paper"`` keeps the earlier rule (the first speed minimum with the thumb and two more
tips within the gate, release at an absolute 2 cm) for comparison; docs/reconstruction.md has
the figures of both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from hoisynth.errors import HoisynthError

__all__ = [
    "TransitionConfig",
    "contact_score",
    "detect_grasp",
    "detect_release",
    "gate_open",
    "hand_shape_change",
    "orientation_change",
    "smoothing_lag",
    "speed_minima",
    "wrist_speed",
]


@dataclass(frozen=True)
class TransitionConfig:
    """Settings of the transition rule (frames and seconds, metres, degrees).

    Attributes:
        method: ``"contact"`` (default, see the module docstring) or ``"paper"`` (the earlier
            rule: first speed minimum with the thumb and two more tips near, absolute release
            distance).
        sigma: Gaussian smoothing of the wrist track (frames; the paper's 2).
        window_s: the speed-minimum window (the paper's 1 s).
        min_orientation_deg, require_orientation: the paper's > 30 deg orientation test
            (optional: synthetic and many real approaches barely rotate the wrist).
        gate_distance: contact score (``contact_tips`` nearest tips) at most this at a grasp.
        thumb_gate: the thumb tip within this of the surface at a grasp (``"contact"``).
        contact_tips: how many nearest tips make the contact score.
        still_tolerance: m/s above the minimum speed that still counts as still.
        release_still_tolerance: m/s above the last stop's speed that still counts as the
            stop before the release (``"contact"``).
        release_rise: the contact score with the object fixed in the hand rises this much above
            its level during the hold when the hand opens (``"contact"``).
        shape_rise: the fingertips in the wrist frame move this much (mean) from where they
            were at the grasp when the hand opens (``"contact"``; 0, the default, turns the
            cue off: at 10 mm noise it opened hands during the hold).
        leave_distance: when the hand never visibly opens but the object it carries rests on
            the table at a stop and the wrist then moves this far away, that stop is the
            release (``"contact"``, needs ``supported``).
        release_distance, min_fingertips: the ``"paper"`` rule's gate / release distance and
            tip count.
        min_hold_s: no release earlier than this after the grasp.
        persist: frames the opening must last.
        release_debias: move the release found on the smoothed speed later by the smoothing's
            lag (:func:`smoothing_lag`): a hand that sets an object down slowly and pulls back
            fast has its smoothed speed minimum 1-2 frames before it lets go (``"contact"``).
        release_refine: frames each side of the release over which the slowing and the
            leaving are measured for ``release_debias``.
        pass_margin: a giver in a handover lets go at the last frame before the opening where
            its contact score with the object carried by the receiver is within this of its
            level while both hold (``"contact"``, :func:`detect_release`'s ``handover_from``).
    """

    method: str = "contact"
    sigma: float = 2.0
    window_s: float = 1.0
    min_orientation_deg: float = 30.0
    require_orientation: bool = False
    gate_distance: float = 0.03
    thumb_gate: float = 0.05
    contact_tips: int = 2
    still_tolerance: float = 0.04
    release_rise: float = 0.015
    release_still_tolerance: float = 0.02
    shape_rise: float = 0.0
    leave_distance: float = 0.05
    release_distance: float = 0.02
    min_fingertips: int = 3
    min_hold_s: float = 0.5
    persist: int = 5
    release_debias: bool = True
    release_refine: int = 4
    pass_margin: float = 0.005


def wrist_speed(positions: np.ndarray, fps: float, sigma: float = 2.0) -> np.ndarray:
    """(T,) speed in m/s of the Gaussian-smoothed (T, 3) wrist positions (central differences)."""
    p = gaussian_filter1d(np.asarray(positions, np.float64), sigma, axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(p, axis=0), axis=1) * fps


def _lag_ratio(x: float) -> float:
    """g(x) Phi(x) / (g(-x) Phi(-x)), g(x) = x Phi(x) + phi(x): see :func:`smoothing_lag`."""
    from scipy.stats import norm

    def g(y: float) -> float:
        return y * norm.cdf(y) + norm.pdf(y)

    return g(x) * norm.cdf(x) / (g(-x) * norm.cdf(-x))


def smoothing_lag(before: float, after: float, sigma: float, max_sigmas: float = 1.0) -> int:
    """Frames by which the Gaussian-smoothed wrist speed's minimum precedes a stop.

    A wrist that slows to a stop with deceleration ``before`` and leaves with acceleration
    ``after`` (m/s per frame, directions about perpendicular) has, after smoothing its path
    with sigma frames, its speed minimum at -x sigma frames, where
    g(x) Phi(x) / (g(-x) Phi(-x)) = (before / after)^2 (g(x) = x Phi(x) + phi(x), Phi / phi
    the normal cdf / pdf): 0 for a symmetric stop, up to ``max_sigmas`` sigma when the hand
    leaves much faster than it came (a release: set down slowly, let go, pull back).
    """
    from scipy.optimize import brentq

    if after <= before or sigma <= 0:
        return 0
    rho = (before / after) ** 2
    if rho <= _lag_ratio(-max_sigmas):
        x = -max_sigmas
    else:
        x = brentq(lambda y: _lag_ratio(y) - rho, -max_sigmas, 0.0)
    return int(round(-x * sigma))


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


def contact_score(tip_distance: np.ndarray, tips: int = 2, sigma: float = 1.0) -> np.ndarray:
    """(T,) mean |distance| of the ``tips`` tips nearest the surface, smoothed (sigma frames)."""
    near = np.sort(np.abs(np.asarray(tip_distance, np.float64)), axis=1)[:, :tips].mean(1)
    return gaussian_filter1d(near, sigma, mode="nearest") if sigma > 0 else near


def gate_open(tip_distance: np.ndarray, distance: float, min_tips: int) -> np.ndarray:
    """(T,) bool: the thumb and ``min_tips - 1`` other tips of (T, 5) distances are within."""
    near = np.abs(tip_distance) <= distance
    return near[:, 0] & (near[:, 1:].sum(1) >= min_tips - 1)


def _gate(tip_distance: np.ndarray, config: TransitionConfig) -> np.ndarray:
    if config.method == "paper":
        smooth = gaussian_filter1d(
            np.asarray(tip_distance, np.float64), 1.0, axis=0, mode="nearest"
        )
        return gate_open(smooth, config.gate_distance, config.min_fingertips)
    if config.method != "contact":
        raise HoisynthError(
            f"unknown transition method {config.method!r}; use 'contact' or 'paper'"
        )
    score = contact_score(tip_distance, config.contact_tips)
    thumb = gaussian_filter1d(
        np.abs(np.asarray(tip_distance, np.float64)[:, 0]), 1.0, mode="nearest"
    )
    return (score <= config.gate_distance) & (thumb <= config.thumb_gate)


def detect_grasp(
    wrist_positions: np.ndarray,
    wrist_rotations: np.ndarray,
    tip_distance: np.ndarray,
    fps: float,
    config: TransitionConfig = TransitionConfig(),
    start: int = 0,
) -> int | None:
    """The first grasp-completion frame at or after ``start``, or None.

    Args:
        wrist_positions: (T, 3); wrist_rotations: (T, 3, 3).
        tip_distance: (T, 5) signed distances of the thumb..pinky tips to the object surface
            at the object's pose in each frame (metres).
    """
    half = max(1, int(round(config.window_s * fps / 2)))
    speed = wrist_speed(wrist_positions, fps, config.sigma)
    gate = _gate(tip_distance, config)
    for t in speed_minima(speed, half):
        if t < start or not gate[t]:
            continue
        if config.require_orientation and (
            orientation_change(wrist_rotations, int(t), half, config.sigma)
            <= config.min_orientation_deg
        ):
            continue
        if config.method == "paper":
            return int(t)
        u = int(t)  # back to the start of the still phase, while the gate stays open
        floor = speed[t] + config.still_tolerance
        while u - 1 >= start and speed[u - 1] <= floor and gate[u - 1]:
            u -= 1
        return u
    return None


def hand_shape_change(tips_in_hand: np.ndarray, grasp: int, first: int) -> np.ndarray:
    """(T,) mean displacement of the (T, 5, 3) fingertips in the wrist frame from their median
    over the start of the hold [grasp, first), smoothed (sigma = 1 frame): the hand opening."""
    ref = np.median(tips_in_hand[grasp : max(first, grasp + 1)], axis=0)
    change = np.linalg.norm(tips_in_hand - ref, axis=-1).mean(1)
    return gaussian_filter1d(change, 1.0, mode="nearest")


def _opening_frame(
    tip_distance_held: np.ndarray,
    first: int,
    grasp: int,
    config: TransitionConfig,
    tips_in_hand: np.ndarray | None = None,
) -> int | None:
    """The first frame >= ``first`` from which the hand stays open for ``persist`` frames (at
    least 2 at the end of the recording), or None."""
    T = len(tip_distance_held)
    if config.method == "paper":
        nearest = np.sort(np.abs(tip_distance_held), axis=1)[:, : config.min_fingertips].mean(1)
        held = gaussian_filter1d(nearest, config.sigma, mode="nearest") <= config.release_distance
    else:
        score = contact_score(tip_distance_held, config.contact_tips)
        level = float(np.median(score[grasp : max(first, grasp + 1)]))
        held = score <= level + config.release_rise
        if tips_in_hand is not None and config.shape_rise > 0:
            change = hand_shape_change(tips_in_hand, grasp, first)
            base = float(np.median(change[grasp : max(first, grasp + 1)]))
            held &= change <= base + config.shape_rise
    for t in range(first, T - min(2, config.persist) + 1):
        if not held[t : t + config.persist].any():  # shorter at the very end of the recording
            return t
    return None


def detect_release(
    wrist_positions: np.ndarray,
    tip_distance_held: np.ndarray,
    grasp: int,
    fps: float,
    config: TransitionConfig = TransitionConfig(),
    tips_in_hand: np.ndarray | None = None,
    supported: np.ndarray | None = None,
    handover_from: int | None = None,
) -> int | None:
    """The release frame after ``grasp``, or None when the hand holds on to the end.

    Args:
        tip_distance_held: (T, 5) tip distances to the object as the hand would carry it
            (fixed in the hand from the grasp frame); for a giver in a handover
            (``handover_from``), as the receiver carries it from then on.
        tips_in_hand: (T, 5, 3) fingertips in the wrist frame, optional: the hand also counts
            as open when they move ``shape_rise`` from where they were at the grasp.
        supported: (T,) bool, optional: frames where the object, carried by this hand, would
            rest on the table; used when no opening is seen (``leave_distance``): the release
            is then the last stop (a speed minimum within +-0.15 s, at most 0.3 of the speed
            the hand reaches within the next second) on the table that the wrist leaves.
        handover_from: the frame from which another hand (the receiver) holds the object:
            this hand is the giver, and once its fingertips leave the object the receiver
            carries, the release is the last frame before that where its contact score was
            still within ``pass_margin`` of its level over the ``persist`` frames up to
            ``handover_from`` (the giver lets go while both hold it still, then pulls back
            fast; the smoothed wrist speed starts rising 2-5 frames before the giver leaves,
            so the stop rule lands early).
    """
    half = max(1, int(round(config.window_s * fps / 2)))
    first = grasp + max(1, int(round(config.min_hold_s * fps)))
    t_open = _opening_frame(
        np.asarray(tip_distance_held, np.float64), first, grasp, config, tips_in_hand
    )
    speed = wrist_speed(wrist_positions, fps, config.sigma)
    h = max(1, int(round(0.15 * fps)))
    if t_open is None:
        if config.method == "paper" or supported is None:
            return None
        # no visible opening: the last stop with the object on the table, after which the
        # wrist goes away (a resting hand does not keep an object floating beside it)
        p = np.asarray(wrist_positions, np.float64)
        for u in reversed(speed_minima(speed, h).tolist()):
            if u < first:
                break
            away = np.linalg.norm(p[u:] - p[u], axis=1).max()
            after = speed[u : u + 2 * half].max()  # a stop: the hand then speeds up well
            if supported[u] and away >= config.leave_distance and speed[u] <= 0.3 * after:
                t = int(u)
                while (
                    t + 1 < len(speed) and speed[t + 1] <= speed[u] + config.release_still_tolerance
                ):
                    t += 1
                return _debiased(t, int(u), speed, config)
        return None
    if handover_from is not None and config.method == "contact":
        score = contact_score(np.asarray(tip_distance_held, np.float64), config.contact_tips)
        g = int(np.clip(handover_from, grasp, t_open))
        level = float(np.median(score[max(grasp, g - config.persist) : g + 1]))
        t = int(t_open)
        while t > g and score[t] > level + config.pass_margin:
            t -= 1
        return t
    if config.method == "paper":
        lo = max(first, t_open - 2 * half)
        minima = [int(t) for t in speed_minima(speed, half) if lo <= t <= t_open]
        if not minima:
            return int(t_open)
        t = minima[-1]
        while t + 1 < t_open and speed[t + 1] <= speed[minima[-1]] + 0.02:
            t += 1
        return int(t)
    # the last stop before the hand opens: the last local speed minimum (+-0.15 s) at or before
    # the opening, then the end of that still phase
    stops = [int(u) for u in speed_minima(speed, h) if first <= u <= t_open]
    if not stops:
        return int(t_open)
    t = stops[-1]
    floor = speed[t] + config.release_still_tolerance
    while t + 1 < t_open and speed[t + 1] <= floor:
        t += 1
    return _debiased(t, stops[-1], speed, config)


def _debiased(t: int, stop: int, speed: np.ndarray, config: TransitionConfig) -> int:
    """The release ``t`` (the end of the still phase of the speed minimum ``stop``) found on the
    smoothed speed, at least the minimum moved later by the smoothing's lag
    (:func:`smoothing_lag`, from the mean slopes over ``release_refine`` frames each side)."""
    if not config.release_debias:
        return int(t)
    k = config.release_refine
    a1 = max(0.0, float(speed[max(0, stop - k)] - speed[stop])) / k
    a2 = max(0.0, float(speed[min(len(speed) - 1, stop + k)] - speed[stop])) / k
    return int(min(max(t, stop + smoothing_lag(a1, a2, config.sigma)), len(speed) - 1))
