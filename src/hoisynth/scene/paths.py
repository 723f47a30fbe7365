"""Collision checks and collision-free carry paths against a scene's exact SDF.

- :func:`object_clearance`: per frame, the smallest signed distance of the object's vertices
  (posed by positions + rotations) to the scene: < 0 is penetration.
- :func:`points_clearance`: the same for any per-frame point sets (hand vertices).
- :func:`plan_carry`: a lift - carry - lower path for the object from its start to a goal point
  that clears every part by ``margin`` (only the start and goal supports may be touched, and only
  near the ends), found by trying carry heights from low to high (with jitter) and checking the
  densely sampled path; None when none clears (the caller resamples the goal or the scene).
- :func:`choose_goal_point`: a point in a goal region where the object stands clear of
  everything but its support.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.scene.format import GoalRegion, Scene

if TYPE_CHECKING:  # not imported at run time: scipy.spatial.transform costs ~0.4 s to import,
    # a third of generate --scene's first sequence; a Rotation is recognised by its methods
    from scipy.spatial.transform import Rotation


def points_clearance(points: np.ndarray, scene: Scene, exclude: tuple[str, ...] = ()) -> np.ndarray:
    """(T,) min signed distance of points (T, V, 3) to the scene."""
    p = np.asarray(points, np.float64)
    if p.ndim == 2:
        p = p[None]
    return scene.sdf(p, exclude=exclude).min(axis=1)


def pose_vertices(
    local: np.ndarray, positions: np.ndarray, rotations: Rotation | np.ndarray | None = None
) -> np.ndarray:
    """World vertices (T, V, 3) of object-frame vertices (V, 3) at positions (T, 3) and
    rotations (a scipy Rotation of length T, (T, 3, 3) matrices, or None = upright)."""
    pos = np.asarray(positions, np.float64).reshape(-1, 3)
    v = np.asarray(local, np.float64)
    if rotations is None:
        return v[None] + pos[:, None]
    mats = (
        rotations.as_matrix() if hasattr(rotations, "as_matrix") else np.asarray(rotations, float)
    )
    return np.einsum("tij,vj->tvi", mats.reshape(-1, 3, 3), v) + pos[:, None]


def object_clearance(
    local: np.ndarray,
    positions: np.ndarray,
    scene: Scene,
    rotations: Rotation | np.ndarray | None = None,
    exclude: tuple[str, ...] = (),
) -> np.ndarray:
    """(T,) min signed distance of the posed object to the scene."""
    return points_clearance(pose_vertices(local, positions, rotations), scene, exclude)


def _polyline(points: list[np.ndarray], step: float) -> np.ndarray:
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        out.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.asarray(out)


@dataclass
class CarryPlan:
    """Waypoints of the object's base centre: start, lifted, above the goal, 3 cm above it,
    goal (upright, the object's yaw unchanged); ``clearance`` is the smallest distance to the
    scene away from the ends, ``height`` the carry height (z of the base)."""

    waypoints: list[np.ndarray]
    height: float
    clearance: float


def plan_carry(
    start: np.ndarray,
    goal: np.ndarray,
    local: np.ndarray,
    scene: Scene,
    rng: np.random.Generator,
    margin: float = 0.02,
    step: float = 0.01,
    rotation: Rotation | None = None,
    min_lift: float = 0.06,
    max_height: float = 0.6,
) -> CarryPlan | None:
    """A lift - carry - lower path from ``start`` to ``goal`` (object base centres) clearing
    the scene by ``margin`` except within ``margin`` of its ends (see the module docstring)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    verts = np.asarray(local, float)
    if rotation is not None:
        verts = rotation.apply(verts)
    base = max(start[2], goal[2])
    for extra in np.arange(min_lift, max_height - base + 1e-9, 0.02):
        h = base + extra + float(rng.uniform(0.0, 0.02))
        up = start + np.array([0.0, -0.02, h - start[2]]) + np.append(rng.normal(0, 0.01, 2), 0.0)
        over = goal + np.array([0.0, 0.0, h - goal[2]])
        near = goal + np.array([0.0, 0.0, 0.03])
        way = [start, up, over, near, goal]
        path = _polyline(way, step)
        d_end = np.minimum(
            np.linalg.norm(path - start, axis=1), np.linalg.norm(path - goal, axis=1)
        )
        clear = object_clearance(verts, path, scene)
        need = np.minimum(margin, d_end) - 5e-4
        if np.all(clear >= need):
            far = d_end >= margin
            return CarryPlan(
                way, float(h), float(clear[far].min()) if far.any() else float(clear.min())
            )
    return None


def choose_goal_point(
    goal: GoalRegion,
    local: np.ndarray,
    scene: Scene,
    rng: np.random.Generator,
    margin: float = 0.01,
    tries: int = 20,
) -> np.ndarray | None:
    """A point in the region (at its centre height) where the upright object clears every part
    but its support by ``margin`` and does not sink into the support; None when none does."""
    verts = np.asarray(local, float)
    for _ in range(tries):
        p = goal.center + rng.uniform(-1.0, 1.0, 3) * goal.half_size * np.array([1.0, 1.0, 0.0])
        posed = verts + p
        if scene.sdf(posed, exclude=(goal.support,)).min() < margin:
            continue
        if scene.part(goal.support).sdf(posed).min() < -5e-4:
            continue
        # The object must stand on its support: the support lies under the base centre.
        below = p - np.array([0.0, 0.0, 0.005])
        if scene.part(goal.support).sdf(below) > 1e-6:
            continue
        return p
    return None
