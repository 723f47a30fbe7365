"""Reconstruct a folder of track files (or video recordings) into a dataset folder
(``hoisynth data reconstruct --tracks DIR | --video DIR``).

Output: ``OUT/train/<name>.npz`` for every accepted recording, ``OUT/index.json`` (a
:class:`~hoisynth.data.index.DatasetIndex`, so ``hoisynth train --data OUT`` reads it) and
``OUT/report.json`` (per recording: accepted or rejected and why, the figures behind it). Every
file is written atomically; a recording that fails writes nothing.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hoisynth._io import atomic_write_text
from hoisynth.data.index import DatasetIndex, IndexRecord
from hoisynth.errors import HoisynthError
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.reconstruct.pipeline import ReconstructConfig, Reconstruction, reconstruct
from hoisynth.reconstruct.tracks import TrackSequence, load_tracks

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel
    from hoisynth.reconstruct.video import VideoRecording

__all__ = ["reconstruct_folder", "reconstruct_video_folder"]

#: ``make_tracks()`` of a job: (tracks or None, report entries; ``reason`` when None).
_MakeTracks = Callable[[], tuple[TrackSequence | None, dict[str, Any]]]


def _mesh_for(tracks: TrackSequence, mesh: ObjectMesh | None) -> ObjectMesh:
    if tracks.object_vertices is not None:
        return ObjectMesh(tracks.object_vertices, tracks.object_faces, name=tracks.object_name)
    if mesh is None:
        raise HoisynthError(f"tracks {tracks.name}: no object mesh in the file; pass --object MESH")
    return mesh


def reconstruct_folder(
    tracks_dir: str | Path,
    out_dir: str | Path,
    hand: HandModel,  # flat_hand_mean=True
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
    _check_out(out)
    loaded = [load_tracks(p) for p in files]  # every file checked before any work
    meshes = [_mesh_for(t, mesh) for t in loaded]
    jobs = [(t.name, lambda t=t: (t, {}), m) for t, m in zip(loaded, meshes, strict=True)]
    return _reconstruct_jobs(jobs, out, hand, config, progress, fps=loaded[0].fps)


def reconstruct_video_folder(
    video_dir: str | Path,
    out_dir: str | Path,
    hand: HandModel,  # flat_hand_mean=True
    mesh: ObjectMesh | None = None,
    config: ReconstructConfig = ReconstructConfig(),
    progress: Callable[[Reconstruction], None] | None = None,
    model_path: str | Path | None = None,
) -> list[Reconstruction]:
    """Reconstruct video recordings (:mod:`hoisynth.reconstruct.video`): ``video_dir`` is one
    recording folder or a folder of them. Each is read and checked, and the landmarker found,
    before any work; a recording where no hand is found is reported as rejected."""
    from hoisynth.reconstruct.video import (
        VideoError,
        detect_landmarks,
        find_recordings,
        landmarker_model_path,
        load_video_recording,
        recording_tracks,
    )

    out = Path(out_dir)
    recs = [load_video_recording(p) for p in find_recordings(video_dir)]
    _check_out(out)
    meshes = []
    for r in recs:
        if r.object_mesh is not None:
            meshes.append(ObjectMesh.load(r.object_mesh))
        elif mesh is None:
            raise HoisynthError(f"video {r.name}: recording.json names no object_mesh; pass "
                                "--object MESH")  # fmt: skip
        else:
            meshes.append(mesh)
    model = landmarker_model_path(model_path)
    config = config.for_video()

    def job(r: VideoRecording) -> _MakeTracks:
        def run() -> tuple[TrackSequence | None, dict[str, Any]]:
            lm = detect_landmarks(r.frames(), r.fps, len(r.frame_files), model)
            try:
                tracks, dropped = recording_tracks(r, lm, hand)
            except VideoError as exc:
                return None, {"reason": str(exc)}
            found = {f"found_{s}": round(float((lm.score[s] > 0).mean()), 4) for s in lm.score}
            return tracks, {**found, "dropped_sides": dropped,
                            "landmarker_ms_per_frame": round(lm.seconds_per_frame * 1000, 1)}  # fmt: skip

        return run

    jobs = [(r.name, job(r), m) for r, m in zip(recs, meshes, strict=True)]
    return _reconstruct_jobs(jobs, out, hand, config, progress, fps=recs[0].fps)


def _check_out(out: Path) -> None:
    if DatasetIndex.exists(out):
        raise HoisynthError(f"{out} already holds a dataset (index.json); pass an empty --out")


def _reconstruct_jobs(
    jobs: list[tuple[str, _MakeTracks, ObjectMesh]],
    out: Path,
    hand: HandModel,
    config: ReconstructConfig,
    progress: Callable[[Reconstruction], None] | None,
    fps: float,
) -> list[Reconstruction]:
    """Run (name, make_tracks, mesh) jobs: ``make_tracks()`` gives (tracks or None, report
    entries; ``reason`` when None); write the accepted sequences, the index and the report."""
    results, records, report = [], [], []
    for name, make, m in jobs:
        tracks, extra = make()
        if tracks is None:
            rec = Reconstruction(name, None, False, extra.pop("reason"), info=dict(extra))
        else:
            rec = reconstruct(tracks, m, hand, config)
            rec.info.update(extra)
        results.append(rec)
        entry = {"name": name, "accepted": rec.accepted, "reason": rec.reason,
                 "holds": [list(h) for h in rec.holds], **rec.info}  # fmt: skip
        if rec.accepted and rec.sequence is not None:
            rel = f"train/{name}.npz"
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
                 fps=fps, split_scheme="objects").write(out)  # fmt: skip
    return results
