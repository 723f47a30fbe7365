"""Scene metrics: hand-scene and object-scene penetration, collisions, goal reaching.

FlowHOI shows scene compliance only in pictures; these put numbers on it.

- **Penetration** of a point set (hand or object vertices per frame) into the scene: the depth
  of a vertex is ``max(-sdf_scene(v), 0)`` with the scene's exact box SDF; per frame the deepest
  vertex counts. ``max_depth_mm`` is the deepest over the sequence, ``mean_depth_mm`` the mean of
  the per-frame depths, ``collision_frames`` the share of frames deeper than ``threshold``
  (2 mm by default) and ``collision`` whether any frame is. Vertices are the probe, so a scene
  edge that cuts between an object's vertices without containing one is not seen (the objects'
  meshes have vertices every few mm).
- **Goal reaching**: the object's base centre (its frame origin) at the last frame must lie in
  the goal region: ``goal_success``; ``goal_distance_m`` is its distance to the region (0
  inside); ``fde_m`` the final displacement error to a reference end position (FlowHOI's FDE,
  when the ground truth is known).

:func:`sequence_scene_metrics` computes all of them for a :class:`HOISequence`;
:func:`summarize` aggregates over sequences (collision rate = share of sequences with a
collision, goal success rate, means).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.scene.format import GoalRegion, Scene

if TYPE_CHECKING:
    from hoisynth.data.sequence import HOISequence
    from hoisynth.hands.base import HandModel

COLLISION_DEPTH = 0.002


@dataclass
class Penetration:
    max_depth_mm: float
    mean_depth_mm: float
    collision_frames: float
    collision: bool


def penetration(
    vertices: np.ndarray,
    scene: Scene,
    threshold: float = COLLISION_DEPTH,
    exclude: tuple[str, ...] = (),
) -> Penetration:
    """Penetration of vertices (T, V, 3) (or (V, 3), one frame) into the scene."""
    v = np.asarray(vertices, np.float64)
    if v.ndim == 2:
        v = v[None]
    return _from_sdf(scene.sdf(v, exclude=exclude), threshold)


def _from_sdf(sdf: np.ndarray, threshold: float) -> Penetration:
    depth = np.maximum(-sdf, 0.0).max(axis=1)  # (T,) the deepest vertex per frame
    return Penetration(
        max_depth_mm=float(depth.max() * 1000.0),
        mean_depth_mm=float(depth.mean() * 1000.0),
        collision_frames=float((depth > threshold).mean()),
        collision=bool((depth > threshold).any()),
    )


@dataclass
class GoalResult:
    goal_success: bool
    goal_distance_m: float
    fde_m: float | None = None


def goal_reaching(
    final_position: np.ndarray, goal: GoalRegion, reference: np.ndarray | None = None
) -> GoalResult:
    """Does the object's final base centre (3,) lie in the goal region?"""
    p = np.asarray(final_position, np.float64).reshape(3)
    fde = None if reference is None else float(np.linalg.norm(p - np.asarray(reference, float)))
    return GoalResult(bool(goal.contains(p, tol=1e-6)), float(goal.distance(p)), fde)


def sequence_scene_metrics(
    seq: HOISequence,
    scene: Scene,
    hand_model: HandModel | None = None,
    goal: str | GoalRegion | None = None,
    reference: HOISequence | np.ndarray | None = None,
    threshold: float = COLLISION_DEPTH,
    frame_stride: int = 1,
    obstacles: bool = False,
) -> dict[str, float | bool | None]:
    """Hand-scene and object-scene penetration (+ goal reaching when ``goal`` is given) of a
    sequence. ``hand_model`` defaults to the one the sequence names (OpenHand for synthetic
    data); ``reference`` is a sequence or (3,) end position for the FDE. ``obstacles`` adds
    ``*_obstacle_collision``: the same with the table left out (wall, shelves, boxes)."""
    frames = np.arange(0, seq.num_frames, max(int(frame_stride), 1))
    posed = {"object": seq.object_vertices_world()[frames].astype(np.float64)}
    if seq.present_sides:
        if hand_model is None:
            from hoisynth.hands import create

            hand_model = create(seq.hand_model, flat_hand_mean=True)
        outs = seq.hand_outputs(hand_model, frames)
        posed["hand"] = np.concatenate(
            [o.vertices.detach().double().numpy() for o in outs.values()], axis=1
        )
    table = tuple(p.name for p in scene.parts if p.label == "table")
    rest = tuple(p.name for p in scene.parts if p.label != "table")
    out: dict[str, float | bool | None] = {}
    for what, v in posed.items():
        if table and rest:  # the union's SDF as the min of the table's and the obstacles'
            d_obs = scene.sdf(v, exclude=table)
            d_all = np.minimum(d_obs, scene.sdf(v, exclude=rest))
        else:
            d_all, d_obs = scene.sdf(v), None
        out.update(
            {f"{what}_scene_{k}": val for k, val in asdict(_from_sdf(d_all, threshold)).items()}
        )
        if obstacles and d_obs is not None:
            out[f"{what}_obstacle_collision"] = _from_sdf(d_obs, threshold).collision
    if goal is not None:
        region = scene.goal(goal) if isinstance(goal, str) else goal
        if reference is not None and hasattr(reference, "object_transl"):
            reference = reference.object_transl[-1]
        res = goal_reaching(seq.object_transl[-1], region, reference)
        out.update(asdict(res))
    return out


def summarize(rows: list[dict]) -> dict[str, float]:
    """Rates and means over sequences: ``*_collision`` -> share of sequences with a collision,
    ``goal_success`` -> success rate, numbers -> mean (``*_max_depth_mm`` also as the max)."""
    out: dict[str, float] = {"sequences": float(len(rows))}
    keys = sorted({k for r in rows for k in r})
    for k in keys:
        vals = [r[k] for r in rows if r.get(k) is not None]
        if not vals:
            continue
        if isinstance(vals[0], bool):
            out[
                k.replace("collision", "collision_rate") if k.endswith("collision") else k + "_rate"
            ] = float(np.mean(vals))
        else:
            out[k] = float(np.mean(vals))
            if k.endswith("max_depth_mm"):
                out[k.replace("max_depth", "worst_depth")] = float(np.max(vals))
    return out


def dataset_scene_report(
    folder: str | Path, max_items: int | None = None, frame_stride: int = 1, progress: bool = True
) -> dict[str, float]:
    """Scene metrics of a dataset folder's sequences, recomputed from the files: each sequence's
    scene from ``metadata["scene"]`` (the bare table when it has none), its goal from
    ``labels["scene_goal"]``. Adds the same penetration with the table left out
    (``*_obstacle_*``: wall, shelves, boxes) and the share of fallback sequences."""
    from pathlib import Path

    from tqdm import tqdm

    from hoisynth.data.index import DatasetIndex
    from hoisynth.data.sequence import HOISequence
    from hoisynth.hands import create
    from hoisynth.scene.sampler import table_only

    folder = Path(folder)
    records = DatasetIndex.read(folder).records()
    if max_items is not None:
        records = records[:max_items]
    hands: dict = {}
    rows = []
    for rec in tqdm(records, desc="scene metrics", unit="seq", disable=not progress):
        seq = HOISequence.load(folder / rec.file)
        scene = Scene.from_dict(seq.metadata["scene"]) if "scene" in seq.metadata else table_only()
        if seq.hand_model not in hands:
            hands[seq.hand_model] = create(seq.hand_model, flat_hand_mean=True)
        goal = seq.labels.get("scene_goal")
        row = sequence_scene_metrics(
            seq, scene, hands[seq.hand_model], goal, frame_stride=frame_stride, obstacles=True
        )
        row["scene_fallback"] = bool(seq.labels.get("scene_fallback", False))
        row["in_scene"] = "scene" in seq.metadata and len(scene.parts) > 1
        rows.append(row)
    return summarize(rows)
