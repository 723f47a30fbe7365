"""Quick physics figures of generated samples (penetration, contact, holding hands)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from hoisynth.data.sequence import HOISequence
from hoisynth.geometry.contact import CONTACT_DISTANCE_M
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.base import HandModel
from hoisynth.pipeline.inputs import mesh_key

if TYPE_CHECKING:
    from hoisynth.geometry.sdf_grid import SDFGrid


def summarize(
    seqs: list[HOISequence],
    hand_model: HandModel,
    stride: int = 2,
    sdf_for: Callable[[ObjectMesh], Any] | None = None,
) -> list[dict[str, Any]]:
    """Quick physics figures per generated sample (every ``stride``-th frame):

    - ``mean_penetration_mm`` / ``max_penetration_mm``: deepest hand vertex inside the object,
      per frame and hand, averaged / at most;
    - ``near_surface_vertex_ratio``: the share of hand vertices within 5 mm of the object's
      surface, over all frames and both hands (how much of the hands touches the object);
    - ``active_hands`` and ``holding_frame_fraction``: per hand, the share of frames after the
      grasp in which it holds the object (at least 10 vertices within 5 mm); a hand holding in at
      least half of them is active.

    ``sdf_for(mesh)`` gives the signed-distance grid of a sequence's object (e.g.
    :meth:`HOIPipeline.object_sdf`, which generation already built); by default one refinement
    grid is built per distinct object.
    """
    from hoisynth.data.stats import active_hands, hand_object_distances

    if sdf_for is None:
        from hoisynth.refine import object_sdf

        grids: dict[str, SDFGrid] = {}

        def sdf_for(mesh: ObjectMesh) -> SDFGrid:
            key = mesh_key(mesh)
            if key not in grids:
                grids[key] = object_sdf(mesh)
            return grids[key]

    rows = []
    for seq in seqs:
        mesh = ObjectMesh(seq.object_vertices, seq.object_faces, name=seq.object_name)
        sdf = sdf_for(mesh)
        frames = np.arange(0, seq.num_frames, stride)
        dist = hand_object_distances(seq, hand_model, frames, sdf)
        depth = np.concatenate([np.maximum(-d.min(axis=1), 0.0) for d in dist.values()])
        near = np.mean([(np.abs(d) < CONTACT_DISTANCE_M).mean() for d in dist.values()])
        label, fraction = active_hands(seq, hand_model, stride=stride, sdf=sdf)
        rows.append(
            {
                "mean_penetration_mm": round(float(depth.mean()) * 1000, 3),
                "max_penetration_mm": round(float(depth.max()) * 1000, 3),
                "near_surface_vertex_ratio": round(float(near), 4),
                "active_hands": label,
                "holding_frame_fraction": {k: round(v, 3) for k, v in fraction.items()},
            }
        )
    return rows
