"""Reconstruct a folder of track files into a dataset folder (``hoisynth data reconstruct``).

Output: ``OUT/train/<name>.npz`` for every accepted recording, ``OUT/index.json`` (a
:class:`~hoisynth.data.index.DatasetIndex`, so ``hoisynth train --data OUT`` reads it) and
``OUT/report.json`` (per recording: accepted or rejected and why, the figures behind it). Every
file is written atomically; a recording that fails writes nothing.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from hoisynth._io import atomic_write_text
from hoisynth.data.index import DatasetIndex, IndexRecord
from hoisynth.errors import HoisynthError
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.reconstruct.pipeline import ReconstructConfig, Reconstruction, reconstruct
from hoisynth.reconstruct.tracks import load_tracks

__all__ = ["reconstruct_folder"]


def _mesh_for(tracks, mesh: ObjectMesh | None) -> ObjectMesh:  # noqa: ANN001
    if tracks.object_vertices is not None:
        return ObjectMesh(tracks.object_vertices, tracks.object_faces, name=tracks.object_name)
    if mesh is None:
        raise HoisynthError(f"tracks {tracks.name}: no object mesh in the file; pass --object MESH")
    return mesh


def reconstruct_folder(
    tracks_dir: str | Path,
    out_dir: str | Path,
    hand,  # noqa: ANN001 - HandModel (flat_hand_mean=True)
    mesh: ObjectMesh | None = None,
    config: ReconstructConfig = ReconstructConfig(),
    progress: Callable[[Reconstruction], None] | None = None,
) -> list[Reconstruction]:
    """Reconstruct every ``*.npz`` in ``tracks_dir`` (sorted) into ``out_dir``."""
    src, out = Path(tracks_dir), Path(out_dir)
    if not src.is_dir():
        raise HoisynthError(f"--tracks {src} is not a folder; give the folder of .npz track files")
    files = sorted(src.glob("*.npz"))
    if not files:
        raise HoisynthError(f"--tracks {src} holds no .npz track files; see docs/reconstruction.md")
    if DatasetIndex.exists(out):
        raise HoisynthError(f"{out} already holds a dataset (index.json); pass an empty --out")
    loaded = [load_tracks(p) for p in files]  # every file checked before any work
    meshes = [_mesh_for(t, mesh) for t in loaded]
    results, records, report = [], [], []
    for tracks, m in zip(loaded, meshes, strict=True):
        rec = reconstruct(tracks, m, hand, config)
        results.append(rec)
        entry = {"name": tracks.name, "accepted": rec.accepted, "reason": rec.reason,
                 "holds": [list(h) for h in rec.holds], **rec.info}  # fmt: skip
        if rec.accepted and rec.sequence is not None:
            rel = f"train/{tracks.name}.npz"
            rec.sequence.save(out / rel)
            lab = rec.sequence.labels
            records.append(IndexRecord(file=rel, split="train", object=tracks.object_name,
                                       action=lab["action"], active_hands=lab["active_hands"],
                                       frames=rec.sequence.num_frames,
                                       grasp_frame=lab["grasp_frame"]))  # fmt: skip
            entry["file"] = rel
        report.append(entry)
        if progress is not None:
            progress(rec)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "report.json", json.dumps(report, indent=2))
    DatasetIndex(records, source="reconstruct", hand_model=hand.name,
                 fps=loaded[0].fps, split_scheme="objects").write(out)  # fmt: skip
    return results
