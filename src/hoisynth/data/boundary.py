"""Where the grasping stage ends: two boundary detectors from the papers.

- :func:`diffh2o_grasp_boundary` is DiffH2O's heuristic (Sec. 4.2.1, "Grasping Stage"): "the
  boundary is defined as the first frame where the object's lateral and vertical velocity surpass
  a threshold of 0.01m/s and at least 7 vertices of the hand are in contact with the object".
- :func:`flowhoi_transition_frame` is FlowHOI's wrist-motion detector (supplementary Sec. C.A,
  "Step 1: Transition Frame Detection"): Gaussian-smoothed wrist trajectory (sigma = 2.0), speed
  as the displacement between consecutive frames, candidates where the speed is a local minimum
  within a 1-second window and the orientation changes by more than 30 degrees in the window.

Both take arrays in metres and frames at ``fps`` frames per second and return a frame index into
the input sequence, or ``None`` when no frame qualifies.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from hoisynth.errors import HoisynthError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M, CONTACT_MIN_VERTICES, STILL_SPEED_M_S

DistanceFn = Callable[[np.ndarray, int], np.ndarray]
"""``fn(points (N, 3) metres, frame index) -> (N,)`` distance (or signed distance, negative
inside) from each point to the object surface at that frame, in metres."""


# ----------------------------------------------------------------------------------------------
# Input checking
# ----------------------------------------------------------------------------------------------


def _as_traj(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 2:
        raise HoisynthError(f"{name} must have shape (T, 3) with T >= 2, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise HoisynthError(f"{name} contains NaN or inf; clean the trajectory first")
    return arr


def _check_fps(fps: float) -> float:
    if not np.isfinite(fps) or fps <= 0:
        raise HoisynthError(f"fps must be a positive number, got {fps!r}")
    return float(fps)


def _hands_list(
    hand_vertices: np.ndarray | Sequence[np.ndarray], t: int | None
) -> list[np.ndarray]:
    """Normalise hand vertices to a list of (T, V, 3) arrays, one per hand (T from the first
    hand when ``t`` is None)."""
    if isinstance(hand_vertices, np.ndarray) and hand_vertices.ndim == 3:
        hands = [hand_vertices]
    elif isinstance(hand_vertices, np.ndarray) and hand_vertices.ndim == 4:
        hands = list(hand_vertices)
    else:
        hands = list(hand_vertices)
    out = []
    for i, h in enumerate(hands):
        arr = np.asarray(h, dtype=np.float64)
        if t is None and arr.ndim == 3:
            t = arr.shape[0]
        if arr.ndim != 3 or arr.shape[0] != t or arr.shape[2] != 3:
            raise HoisynthError(
                f"hand_vertices[{i}] must have shape (T, V, 3) with T={t}, got {arr.shape}; "
                "pass one (T, V, 3) array per hand"
            )
        out.append(arr)
    if not out:
        raise HoisynthError("hand_vertices is empty; pass at least one (T, V, 3) hand array")
    return out


# ----------------------------------------------------------------------------------------------
# DiffH2O
# ----------------------------------------------------------------------------------------------


def object_speeds(object_transl: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Lateral and vertical object speeds per frame, in m/s.

    The velocity of frame t is the forward difference ``(x[t+1] - x[t]) * fps`` (the last frame
    repeats the previous one), so the first frame with a non-zero velocity is the last frame at
    which the object is still at rest: the boundary frame belongs to the static grasping stage.

    Args:
        object_transl: (T, 3) object positions in metres, +z up.
        fps: frames per second.

    Returns:
        ``(lateral, vertical)``: (T,) ``|v_xy|`` and (T,) ``|v_z|`` in m/s.
    """
    x = _as_traj(object_transl, "object_transl")
    v = np.diff(x, axis=0) * _check_fps(fps)
    v = np.vstack([v, v[-1:]])
    return np.linalg.norm(v[:, :2], axis=1), np.abs(v[:, 2])


def contact_counts(
    hand_vertices: np.ndarray | Sequence[np.ndarray],
    object_vertices_world: np.ndarray | DistanceFn,
    contact_threshold: float = CONTACT_DISTANCE_M,
    frames: Sequence[int] | None = None,
) -> np.ndarray:
    """Number of hand vertices within ``contact_threshold`` of the object, per frame and hand.

    With an object vertex array the distance is the distance to the nearest object vertex (a
    KD-tree per frame), which approximates the distance to the surface for densely sampled
    meshes; with a :data:`DistanceFn` it is whatever the function returns (signed distances
    below the threshold, including penetration, count as contact).

    Args:
        hand_vertices: (T, V, 3) for one hand, (H, T, V, 3) or a list of (T, V_h, 3) arrays.
        object_vertices_world: (T, Vo, 3) object vertices in world coordinates, or a DistanceFn.
        contact_threshold: contact distance in metres.
        frames: frames to evaluate (default all); other frames get -1.

    Returns:
        (T, H) int64 counts (-1 where not evaluated).
    """
    dist_fn = object_vertices_world if callable(object_vertices_world) else None
    obj = None
    if dist_fn is None:
        obj = np.asarray(object_vertices_world, dtype=np.float64)
        if obj.ndim != 3 or obj.shape[2] != 3:
            raise HoisynthError(
                f"object_vertices_world must have shape (T, Vo, 3) or be a distance function, "
                f"got {obj.shape}"
            )
    hands = _hands_list(hand_vertices, None if obj is None else obj.shape[0])
    t = hands[0].shape[0]
    if not (np.isfinite(contact_threshold) and contact_threshold >= 0):
        raise HoisynthError(f"contact_threshold must be >= 0 metres, got {contact_threshold!r}")
    counts = np.full((t, len(hands)), -1, dtype=np.int64)
    for f in range(t) if frames is None else frames:
        if obj is not None:
            tree = cKDTree(obj[f])
            for h, verts in enumerate(hands):
                d, _ = tree.query(verts[f], k=1, distance_upper_bound=contact_threshold * 1.0001)
                counts[f, h] = int(np.count_nonzero(d <= contact_threshold))
        else:
            for h, verts in enumerate(hands):
                d = np.asarray(dist_fn(verts[f], f), dtype=np.float64).reshape(-1)
                if d.shape[0] != verts.shape[1]:
                    raise HoisynthError(
                        f"distance function returned {d.shape[0]} values for "
                        f"{verts.shape[1]} points; return one distance per point"
                    )
                counts[f, h] = int(np.count_nonzero(d <= contact_threshold))
    return counts


def diffh2o_grasp_boundary(
    object_transl: np.ndarray,
    fps: float,
    hand_vertices: np.ndarray | Sequence[np.ndarray],
    object_vertices_world: np.ndarray | DistanceFn,
    contact_threshold: float = CONTACT_DISTANCE_M,
    min_contact_vertices: int = CONTACT_MIN_VERTICES,
    speed_threshold: float = STILL_SPEED_M_S,
) -> int | None:
    """DiffH2O's grasp/interaction boundary frame (DiffH2O Sec. 4.2.1, "Grasping Stage").

    The paper: "the boundary is defined as the first frame where the object's lateral and
    vertical velocity surpass a threshold of 0.01m/s and at least 7 vertices of the hand are in
    contact with the object". Our reading, all three conditions at the same frame t:

    - lateral speed ``|v_xy(t)| > speed_threshold`` **and** vertical speed
      ``|v_z(t)| > speed_threshold`` (both strictly, "surpass"); z is up and velocities are
      forward differences (see :func:`object_speeds`), so the answer is the last frame before
      the object leaves its rest position. A purely lateral push (sliding) is not a boundary;
    - some hand has at least ``min_contact_vertices`` vertices within ``contact_threshold`` of
      the object ("the hand": any one hand suffices for two-hand input). The paper gives no
      contact distance; 5 mm is ours.

    Args:
        object_transl: (T, 3) object translation in metres (world, +z up).
        fps: frames per second.
        hand_vertices: (T, V, 3) one hand, (H, T, V, 3) or a list of (T, V_h, 3) per hand.
        object_vertices_world: (T, Vo, 3) object vertices in world coordinates, or a
            :data:`DistanceFn` ``fn(points (N, 3), frame) -> (N,)`` distances to the surface.
        contact_threshold: contact distance in metres.
        min_contact_vertices: vertices of one hand that must be in contact.
        speed_threshold: speed in m/s both the lateral and vertical speeds must exceed.

    Returns:
        The boundary frame index, or ``None`` if no frame satisfies all conditions.
    """
    lateral, vertical = object_speeds(object_transl, fps)
    t = lateral.shape[0]
    if min_contact_vertices < 1:
        raise HoisynthError(f"min_contact_vertices must be >= 1, got {min_contact_vertices}")
    if not (np.isfinite(speed_threshold) and speed_threshold >= 0):
        raise HoisynthError(f"speed_threshold must be >= 0 m/s, got {speed_threshold!r}")
    hands = _hands_list(hand_vertices, t)
    if not callable(object_vertices_world):
        obj = np.asarray(object_vertices_world)
        if obj.ndim != 3 or obj.shape[0] != t:
            raise HoisynthError(
                f"object_vertices_world must have shape (T={t}, Vo, 3), got {obj.shape}"
            )
    moving = np.flatnonzero((lateral > speed_threshold) & (vertical > speed_threshold))
    # Contact is the expensive test, so only evaluate it on frames that move, in order.
    for f in moving:
        counts = contact_counts(hands, object_vertices_world, contact_threshold, frames=[int(f)])
        if counts[f].max() >= min_contact_vertices:
            return int(f)
    return None


# ----------------------------------------------------------------------------------------------
# FlowHOI
# ----------------------------------------------------------------------------------------------


@dataclass
class TransitionDiagnostics:
    """What :func:`flowhoi_transition_frame` computed, per hand (H = number of hands).

    Attributes:
        smoothed: (T, H, 3) Gaussian-smoothed wrist positions in metres.
        speed: (T, H) displacement between consecutive smoothed frames, in metres per frame
            (``speed[t] = |p[t] - p[t-1]|``, ``speed[0] = speed[1]``); multiply by fps for m/s.
        direction_change_deg: (T, H) angle between the motion before and after each frame
            within the window (NaN where either displacement is too short to define a direction).
        is_local_min: (T, H) the speed is a local minimum within the window.
        candidates: per hand, the accepted frames (local minimum and direction change), one per
            run of consecutive accepted frames.
        per_hand_frame: per hand, its first candidate or ``None``.
        frame: the returned transition frame or ``None``.
        half_window: half the window in frames.
    """

    smoothed: np.ndarray
    speed: np.ndarray
    direction_change_deg: np.ndarray
    is_local_min: np.ndarray
    candidates: list[list[int]]
    per_hand_frame: list[int | None]
    frame: int | None
    half_window: int


def _runs(mask: np.ndarray) -> list[np.ndarray]:
    """Runs of consecutive True indices in a 1-D mask."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    return np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)


def flowhoi_transition_frame(
    wrist_positions: np.ndarray,
    fps: float,
    sigma_frames: float = 2.0,
    window_s: float = 1.0,
    min_direction_change_deg: float = 30.0,
    min_displacement_m: float = 0.005,
    combine: str = "latest",
) -> tuple[int | None, TransitionDiagnostics]:
    """FlowHOI's grasp-to-manipulation transition frame from wrist motion.

    FlowHOI supplementary Sec. C.A ("Step 1: Transition Frame Detection"): "We first smooth the
    wrist trajectory with a Gaussian kernel (sigma=2.0) and compute wrist speed as the
    displacement between consecutive frames. Candidate transitions are identified at time steps
    where the speed reaches a local minimum within a 1-second window and the orientation changes
    by more than 30 degrees in the window." Our reading:

    1. Smooth each coordinate with ``gaussian_filter1d(sigma=sigma_frames)`` (sigma in frames:
       the paper gives no unit and works per frame; edges use "nearest" padding).
    2. ``speed[t] = |p[t] - p[t-1]|`` on the smoothed trajectory.
    3. A frame t is a local minimum if ``speed[t]`` equals the minimum of ``speed`` over the
       window ``[t - w, t + w]`` (clipped to the sequence), ``w = round(window_s * fps / 2)``,
       and is strictly below the window's maximum (flat stretches are not minima; speeds that
       differ by less than 1e-9 m + 1e-6 of the peak speed count as equal).
    4. "Orientation" is read as the direction of motion (the input has positions only): the
       angle between ``p[t] - p[t - w]`` and ``p[t + w] - p[t]``, which must exceed
       ``min_direction_change_deg``; both displacements must be at least
       ``min_displacement_m`` long, otherwise the direction is undefined (a hand at rest).
    5. Consecutive accepted frames form one candidate at their lowest speed (ties: the middle,
       the earlier of two);
       each hand's transition is its first candidate.

    Args:
        wrist_positions: (T, 3) or (T, H, 3) wrist positions in metres.
        fps: frames per second.
        sigma_frames: Gaussian smoothing sigma in frames (paper: 2.0).
        window_s: window length in seconds (paper: 1 s), centred on the frame.
        min_direction_change_deg: direction change threshold in degrees (paper: 30).
        min_displacement_m: shortest displacement that defines a direction, metres.
        combine: for several hands, ``"latest"`` (grasping ends once every hand that reaches a
            grasp has reached it) or ``"earliest"``.

    Returns:
        ``(frame or None, TransitionDiagnostics)``.
    """
    p = np.asarray(wrist_positions, dtype=np.float64)
    if p.ndim == 2:
        p = p[:, None, :]
    if p.ndim != 3 or p.shape[2] != 3 or p.shape[0] < 3:
        raise HoisynthError(
            f"wrist_positions must have shape (T, 3) or (T, H, 3) with T >= 3, got {p.shape}"
        )
    if not np.all(np.isfinite(p)):
        raise HoisynthError("wrist_positions contains NaN or inf; clean the trajectory first")
    fps = _check_fps(fps)
    if sigma_frames < 0 or window_s <= 0 or not 0 <= min_direction_change_deg < 180:
        raise HoisynthError(
            "need sigma_frames >= 0, window_s > 0 and 0 <= min_direction_change_deg < 180"
        )
    if combine not in ("latest", "earliest"):
        raise HoisynthError(f"combine must be 'latest' or 'earliest', got {combine!r}")
    t, n_hands, _ = p.shape
    sm = gaussian_filter1d(p, sigma_frames, axis=0, mode="nearest") if sigma_frames > 0 else p
    speed = np.empty((t, n_hands))
    speed[1:] = np.linalg.norm(np.diff(sm, axis=0), axis=2)
    speed[0] = speed[1]
    w = max(1, int(round(window_s * fps / 2)))

    # Speeds equal to within rounding count as ties, so flat stretches are not minima.
    tol = 1e-9 + 1e-6 * float(speed.max())
    is_min = np.zeros((t, n_hands), dtype=bool)
    angle = np.full((t, n_hands), np.nan)
    for f in range(t):
        lo, hi = max(0, f - w), min(t - 1, f + w)
        win = speed[lo : hi + 1]
        is_min[f] = (speed[f] <= win.min(axis=0) + tol) & (speed[f] < win.max(axis=0) - tol)
        before = sm[f] - sm[lo]
        after = sm[hi] - sm[f]
        nb, na = np.linalg.norm(before, axis=1), np.linalg.norm(after, axis=1)
        ok = (nb >= min_displacement_m) & (na >= min_displacement_m)
        cos = np.einsum("hd,hd->h", before, after) / np.maximum(nb * na, 1e-300)
        angle[f] = np.where(ok, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))), np.nan)

    accepted = is_min & (np.nan_to_num(angle, nan=-1.0) > min_direction_change_deg)
    candidates: list[list[int]] = []
    per_hand: list[int | None] = []
    for h in range(n_hands):
        cands = []
        for run in _runs(accepted[:, h]):
            s = speed[run, h]
            lowest = run[s <= s.min() + tol]
            cands.append(int(lowest[(len(lowest) - 1) // 2]))
        candidates.append(cands)
        per_hand.append(cands[0] if cands else None)
    found = [f for f in per_hand if f is not None]
    frame = None if not found else (max(found) if combine == "latest" else min(found))
    diag = TransitionDiagnostics(
        smoothed=sm,
        speed=speed,
        direction_change_deg=angle,
        is_local_min=is_min,
        candidates=candidates,
        per_hand_frame=per_hand,
        frame=frame,
        half_window=w,
    )
    return frame, diag
