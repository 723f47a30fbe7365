"""Procedural table-top scenes: table, back wall, shelves and boxes, with goal regions.

:func:`sample_scene` draws a :class:`~hoisynth.scene.format.Scene` from a seed:

- the **table** (top at z = 0, 1.3 m x 1.2 m, front edge at y = -0.45);
- a **back wall** standing on the table at y = 0.48..0.60;
- with probability ``shelf_prob`` a **shelf unit** against the wall: one or two boards between two
  side panels (boards 30-50 cm wide, 14-20 cm deep, the top board 14-40 cm above the table), with
  the goal region ``top_shelf`` ("on the top shelf") on its top board;
- 0-3 coloured **boxes** on the table (each 6-14 cm wide, 6-20 cm tall, turned up to 0.4 rad), kept
  out of the zone where the object starts (within ``keep_out_radius`` of (0, 0.04)) and the
  hands' paths to it (y < 0.12), with the goal regions ``left_of_<box>`` / ``right_of_<box>``
  ("to the left of the red box"; left is -x, the person's left) where the table there is free.

Parts only touch (boards between panels, the wall on the table), so the union SDF is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoisynth.scene.format import GoalRegion, Scene, SceneBox

COLOURS = ("red", "blue", "green", "yellow", "white", "black", "orange", "grey")
#: Where the synthetic objects start (base centre, world frame) and how far obstacles stay.
OBJECT_START = np.array([0.0, 0.04, 0.0])


@dataclass
class SceneSamplerConfig:
    """Ranges of :func:`sample_scene` (metres, probabilities)."""

    shelf_prob: float = 0.75
    two_boards_prob: float = 0.4
    max_boxes: int = 3
    keep_out_radius: float = 0.2
    box_front_y: float = 0.12
    goal_gap: float = 0.1  # distance from a box's side to the centre of its left/right goal


def table_only() -> Scene:
    """The empty table every synthetic sequence without a scene assumes."""
    return Scene([_table()], [], name="table")


def _table() -> SceneBox:
    return SceneBox("table", (0.0, 0.15, -0.02), (0.65, 0.6, 0.02), name="table")


def _footprint(box: SceneBox) -> tuple[np.ndarray, np.ndarray]:
    corners = box.corners()[:, :2]
    return corners.min(0), corners.max(0)


def sample_scene(
    seed: int | np.random.Generator, config: SceneSamplerConfig | None = None
) -> Scene:
    """A random scene (deterministic for an int seed)."""
    cfg = config or SceneSamplerConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    parts = [_table()]
    goals: list[GoalRegion] = []
    wall_y = float(rng.uniform(0.48, 0.6))
    parts.append(SceneBox("wall", (0.0, wall_y + 0.015, 0.45), (0.65, 0.015, 0.45), name="wall"))
    shelf_lo = shelf_hi = None  # footprint of the shelf unit (x range)
    has_shelf = rng.random() < cfg.shelf_prob
    if has_shelf:
        width = float(rng.uniform(0.3, 0.5))
        depth = float(rng.uniform(0.14, 0.2))
        xc = float(rng.uniform(-0.2, 0.2))
        yc = wall_y - depth / 2
        if rng.random() < cfg.two_boards_prob:
            low = float(rng.uniform(0.12, 0.18))
            heights = [low, low + float(rng.uniform(0.16, 0.22))]
        else:
            heights = [float(rng.uniform(0.14, 0.28))]
        for i, h in enumerate(heights):
            name = "shelf_top" if i == len(heights) - 1 else f"shelf_{i}"
            parts.append(
                SceneBox("shelf", (xc, yc, h - 0.01), (width / 2, depth / 2, 0.01), name=name)
            )
        top = heights[-1]
        for side, sign in (("left", -1.0), ("right", 1.0)):
            parts.append(
                SceneBox(
                    "shelf",
                    (xc + sign * (width / 2 + 0.01), yc, top / 2),
                    (0.01, depth / 2, top / 2),
                    name=f"shelf_{side}_panel",
                )
            )
        shelf_lo, shelf_hi = xc - width / 2 - 0.02, xc + width / 2 + 0.02
        goals.append(
            GoalRegion(
                "top_shelf",
                "on the top shelf",
                (xc, yc, top),
                (max(width / 2 - 0.08, 0.02), max(depth / 2 - 0.06, 0.01), 0.004),
                support="shelf_top",
            )
        )
    n_boxes = int(rng.integers(0 if has_shelf else 1, cfg.max_boxes + 1))
    colours = list(rng.permutation(COLOURS))
    boxes: list[SceneBox] = []
    for _ in range(n_boxes * 20):  # rejection sampling of free spots
        if len(boxes) == n_boxes:
            break
        half = np.array([rng.uniform(0.03, 0.07), rng.uniform(0.03, 0.07), rng.uniform(0.03, 0.1)])
        yaw = float(rng.uniform(-0.4, 0.4))
        x = float(rng.uniform(-0.45, 0.45))
        back = wall_y
        if shelf_lo is not None and shelf_lo - 0.1 < x < shelf_hi + 0.1:
            back = wall_y - 0.2  # in front of the shelf
        r_xy = float(np.hypot(half[0], half[1]))
        lo_y, hi_y = cfg.box_front_y + r_xy, back - r_xy - 0.01
        if hi_y <= lo_y:
            continue
        y = float(rng.uniform(lo_y, hi_y))
        if np.hypot(x - OBJECT_START[0], y - OBJECT_START[1]) < cfg.keep_out_radius + r_xy:
            continue
        box = SceneBox(
            f"{colours[len(boxes)]} box", (x, y, half[2]), half, yaw, name=f"box_{len(boxes)}"
        )
        if any(
            np.hypot(*(box.center[:2] - b.center[:2])) < r_xy + np.hypot(*b.half_size[:2]) + 0.05
            for b in boxes
        ):
            continue
        boxes.append(box)
    parts.extend(boxes)
    scene = Scene(parts, [], name="")
    for box in boxes:
        lo, hi = _footprint(box)
        for side, x in (("left", lo[0] - cfg.goal_gap), ("right", hi[0] + cfg.goal_gap)):
            centre = np.array([x, box.center[1], 0.0])
            if abs(x) > 0.5:
                continue
            # The goal must be free table: nothing within 6 cm around its centre at object height.
            probe = centre + np.array([[0, 0, 0.02], [0, 0, 0.1], [0.0, 0.0, 0.2]])
            if np.min(scene.sdf(probe, exclude=("table",))) < 0.06:
                continue
            if np.hypot(*(centre[:2] - OBJECT_START[:2])) < 0.12:
                continue
            goals.append(
                GoalRegion(
                    f"{side}_of_{box.name}",
                    f"to the {side} of the {box.label}",
                    centre,
                    (0.02, 0.02, 0.004),
                    support="table",
                )
            )
    return Scene(
        parts,
        goals,
        name=f"scene_{rng.integers(1 << 30):09d}" if not isinstance(seed, int) else f"scene_{seed}",
    )


def add_obstacle_in_path(
    scene: Scene,
    start: np.ndarray,
    target: np.ndarray,
    rng: np.random.Generator,
    object_radius: float = 0.05,
    clearance: float = 0.03,
    tries: int = 30,
) -> Scene | None:
    """``scene`` with one more box (``path_box``) on the table between ``start`` and
    ``target`` (base centres of the object, world frame), turned along the line between them:
    6-10 cm wide, 8-12 cm across the path, 6-12 cm tall, at 35-65 % of the way, kept
    ``clearance`` + the object's and its own radius away from both ends and ``clearance`` away
    from every other part (the table aside). A carry path must then go over or around it. None
    when no such box fits (the ends are too close, or the spot is taken)."""
    s, g = np.asarray(start, float), np.asarray(target, float)
    d = g[:2] - s[:2]
    length = float(np.linalg.norm(d))
    if length < 1e-6:
        return None
    yaw = float(np.arctan2(d[1], d[0]))
    used = {p.label.split()[0] for p in scene.parts if p.label.endswith(" box")}
    colour = next((c for c in COLOURS if c not in used), "grey")
    others = [p for p in scene.parts if p.label != "table"]
    for _ in range(tries):
        half = np.array([rng.uniform(0.03, 0.05), rng.uniform(0.04, 0.06), rng.uniform(0.03, 0.06)])
        r_xy = float(np.hypot(half[0], half[1]))
        frac = float(rng.uniform(0.35, 0.65))
        xy = s[:2] + frac * d
        if min(frac, 1.0 - frac) * length < object_radius + r_xy + clearance:
            continue
        box = SceneBox(f"{colour} box", (xy[0], xy[1], half[2]), half, yaw, name="path_box")
        if others:
            probe = np.concatenate([box.corners(), box.center[None]])
            other = Scene(others)
            if np.min(other.sdf(probe)) < clearance:
                continue
            if any(np.min(box.sdf(p.corners())) < clearance for p in others):
                continue
        return Scene([*scene.parts, box], list(scene.goals), scene.name)
    return None
