"""A picture of a scene: its parts as wire boxes, goal regions, optionally object paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoisynth.scene.format import Scene

_COLOURS = {"table": "#8b6f47", "wall": "#9e9e9e", "shelf": "#3f51b5"}
_EDGES = [
    (0, 1),
    (0, 2),
    (0, 4),
    (1, 3),
    (1, 5),
    (2, 3),
    (2, 6),
    (3, 7),
    (4, 5),
    (4, 6),
    (5, 7),
    (6, 7),
]


def plot_scene(
    scene: Scene, path: str | Path, paths: list[np.ndarray] | None = None, title: str | None = None
) -> Path:
    """Write a 3D PNG of ``scene`` (and object base-centre paths (T, 3)) atomically."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hoisynth._io import atomic_write_bytes

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for part in scene.parts:
        colour = _COLOURS.get(part.label, "#d32f2f" if "red" in part.label else "#43a047")
        c = part.corners()
        for a, b in _EDGES:
            ax.plot(*np.stack([c[a], c[b]]).T, color=colour, lw=1.0)
    for goal in scene.goals:
        ax.scatter(*goal.center, color="#ff9800", s=30, marker="*")
        ax.text(*(goal.center + [0, 0, 0.03]), goal.name, fontsize=6)
    for p in paths or []:
        ax.plot(*np.asarray(p).T, color="black", lw=1.5)
    ax.set_xlim(-0.6, 0.6)
    ax.set_ylim(-0.4, 0.8)
    ax.set_zlim(-0.05, 0.75)
    ax.set_box_aspect((1.2, 1.2, 0.8))
    ax.view_init(elev=28, azim=-62)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or scene.name, fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)
