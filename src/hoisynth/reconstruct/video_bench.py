"""``hoisynth bench reconstruct --video``: render synthetic sequences, run the video path, compare.

Each ground-truth sequence with one active hand is rendered with an explicit camera
(:func:`bench_camera`: 640x480, 60 deg vertical field of view, 0.7 m from a point 8 cm above the
object's start, 55 deg above the table, on the person's side: a head-mounted view), showing the
table, the object, the active hand only (single hand, unoccluded by the other) and drop shadows.
The frames go through MediaPipe's landmarker, :func:`~hoisynth.reconstruct.video.lift_landmarks`
(PnP rotation, the position from the hand model's rigid palm) and the tracks back end with only the object's initial pose. Figures per sequence: the fraction
of frames where the hand was found, 2D landmark error (pixels, against the ground-truth keypoints
projected by the same camera), MPJPE of the lifted 3D keypoints and of the fitted hand (world and
root-relative), grasp and release frame error, object position error while held, acceptance, the
landmarker's time per frame.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.data.sequence import HOISequence
from hoisynth.reconstruct.video import Camera, Landmarks, look_at

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel
    from hoisynth.reconstruct.pipeline import ReconstructConfig

__all__ = [
    "VideoBenchRow",
    "bench_camera",
    "format_video_table",
    "render_frames",
    "run_video_benchmark",
    "write_recording",
]


def bench_camera(
    seq: HOISequence, width: int = 640, height: int = 480, fov_deg: float = 60.0,
    distance: float = 0.7, elevation_deg: float = 55.0,
) -> Camera:  # fmt: skip
    """A fixed head-mounted-like camera looking at a point 8 cm above the object's start."""
    f = 0.5 * height / np.tan(np.radians(fov_deg) / 2)
    k = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    target = np.asarray(seq.object_transl[0], np.float64) + [0.0, 0.0, 0.08]
    el = np.radians(elevation_deg)
    eye = target + distance * np.array([0.0, -np.cos(el), np.sin(el)])
    return Camera(k, look_at(eye, target), width, height)


def render_frames(
    seq: HOISequence,
    hand: HandModel,
    camera: Camera,
    sides: tuple[str, ...],
) -> Iterator[np.ndarray]:
    """The sequence's frames seen by ``camera`` (fixed), with the hands ``sides`` only."""
    from hoisynth.viz import scene as S
    from hoisynth.viz.render import render_with_camera

    if len(camera.world_to_camera) != 1:
        raise ValueError("render_frames needs a fixed camera")
    sc = S.build_scene(seq, hand)
    sc.hand_vertices = {s: v for s, v in sc.hand_vertices.items() if s in sides}
    k, e = camera.intrinsics, camera.world_to_camera[0]
    world = lambda ms: [(v @ S.Z_UP_TO_Y_UP, f, c) for v, f, c in ms]  # noqa: E731
    table = render_with_camera(world(sc.table()), k, e, width=camera.width, height=camera.height)
    for t in range(sc.num_frames):
        meshes = world(S.frame_meshes(sc, t, highlight_contacts=False, table=False))
        yield render_with_camera(meshes, k, e, width=camera.width, height=camera.height,
                                 background=table)  # fmt: skip


def write_recording(
    seq: HOISequence, out: str | os.PathLike[str], hand: HandModel, camera: Camera,
    sides: tuple[str, ...],
) -> Path:  # fmt: skip
    """Write the rendered frames and ``recording.json`` of ``seq`` (a video recording folder
    that ``hoisynth data reconstruct --video`` reads; the object mesh as ``object.obj``)."""
    import trimesh

    from hoisynth._io import atomic_write_text
    from hoisynth.viz.render import save_png

    root = Path(out)
    (root / "frames").mkdir(parents=True, exist_ok=True)
    for t, img in enumerate(render_frames(seq, hand, camera, sides)):
        save_png(img, root / "frames" / f"{t:05d}.png")
    mesh = trimesh.Trimesh(np.asarray(seq.object_vertices), np.asarray(seq.object_faces),
                           process=False)  # fmt: skip
    atomic_write_text(root / "object.obj", mesh.export(file_type="obj"))
    meta = {
        "fps": float(seq.fps), **camera.to_json(),
        "object_initial_transl": np.asarray(seq.object_transl[0], float).tolist(),
        "object_initial_orient": np.asarray(seq.object_orient[0], float).tolist(),
        "object_mesh": "object.obj", "object_name": seq.object_name,
        "text": (seq.texts.get("simple") or [""])[0], "action": str(seq.labels.get("action", "")),
    }  # fmt: skip
    atomic_write_text(root / "recording.json", json.dumps(meta, indent=1))
    return root


@dataclass
class VideoBenchRow:
    """One sequence (lengths in mm, frames; NaN where not measurable)."""

    name: str
    side: str
    frames: int
    found: float
    error_2d_px: float
    mpjpe_lift: float
    mpjpe_fit: float
    mpjpe_fit_root: float
    filled: float
    mpjpe_filled: float
    grasp_err: float
    release_err: float
    object_err_held_cm: float
    accepted: bool
    reason: str
    ms_per_frame: float


def single_hand_sequences(sequences: list[HOISequence]) -> list[HOISequence]:
    """Those whose one active hand holds the object (``active_hands`` right or left)."""
    return [s for s in sequences if s.labels.get("active_hands") in ("right", "left")]


def run_video_benchmark(
    sequences: list[HOISequence], config: ReconstructConfig | None = None,
    landmarks_cache: str | Path | None = None, fit_cache: str | Path | None = None,
    palm_offsets: bool = True,
) -> list[VideoBenchRow]:  # fmt: skip
    """Render, detect, lift and reconstruct every single-hand sequence (module docstring).

    ``landmarks_cache``: a folder where each sequence's landmarks are kept (``<name>.npz``)
    and read back on a later run (re-measures the back end without the landmarker).
    ``fit_cache``: a folder where the hand fits are kept and reused while the lifted
    keypoints and the fit settings are the same (:func:`~hoisynth.reconstruct.bench.cached_fits`).
    ``palm_offsets``: lift with the landmarker's palm offsets
    (:func:`~hoisynth.reconstruct.video.landmark_palm_offsets`; False: the model's own palm,
    as before session 9).
    """
    from tqdm import tqdm

    from hoisynth import hands
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.reconstruct.pipeline import ReconstructConfig, reconstruct
    from hoisynth.reconstruct.tracks import TrackSequence
    from hoisynth.reconstruct.video import (
        detect_landmarks,
        fix_sides,
        landmark_palm_offsets,
        lift_landmarks,
        model_hand_size,
        rest_keypoints,
    )

    config = (config or ReconstructConfig()).for_video()
    hand = hands.create("openhand", flat_hand_mean=True)
    rows = []
    for i, seq in enumerate(tqdm(sequences, desc="video", unit="seq", leave=False)):
        side = str(seq.labels["active_hands"])
        name = str(seq.metadata.get("name", f"seq{i:03d}"))
        cam = bench_camera(seq)
        cache = None if landmarks_cache is None else Path(landmarks_cache) / f"{i:03d}.npz"
        if cache is not None and cache.is_file():
            lm = _load_landmarks(cache)
            fix_sides(lm)
        else:
            lm = detect_landmarks(render_frames(seq, hand, cam, (side,)), seq.fps, seq.num_frames)
            if cache is not None:
                _save_landmarks(cache, lm)
        gt = seq.hand_outputs(hand, keypoints_only=True)[side].joints.detach().double().numpy()
        found = lm.score[side] > 0
        err2d = np.linalg.norm(lm.image[side][found] - cam.project(gt)[found], axis=-1)
        size = model_hand_size(hand, side)
        palm = {side: rest_keypoints(hand, side, size)}
        offsets = {side: landmark_palm_offsets(hand, side, size)} if palm_offsets else None
        hands_kp, _ = lift_landmarks(lm, cam, size, palm=palm, palm_offsets=offsets)
        row = dict(name=name, side=side, frames=seq.num_frames, found=float(found.mean()),
                   error_2d_px=float(np.median(err2d)) if err2d.size else np.nan,
                   ms_per_frame=lm.seconds_per_frame * 1000)  # fmt: skip
        if side not in hands_kp:
            rows.append(VideoBenchRow(**row, mpjpe_lift=np.nan, mpjpe_fit=np.nan,
                                      mpjpe_fit_root=np.nan, filled=np.nan,
                                      mpjpe_filled=np.nan, grasp_err=np.inf,
                                      release_err=np.inf, object_err_held_cm=np.nan,
                                      accepted=False, reason="hand not found"))  # fmt: skip
            continue
        kp = hands_kp[side].keypoints
        tracks = TrackSequence(
            fps=seq.fps, hands={side: hands_kp[side]},
            object_initial_transl=np.asarray(seq.object_transl[0], np.float64),
            object_initial_orient=np.asarray(seq.object_orient[0], np.float64),
            object_name=seq.object_name, name=name,
        )  # fmt: skip
        mesh = ObjectMesh(np.asarray(seq.object_vertices, np.float64), seq.object_faces)
        fits = None
        if fit_cache is not None:
            from hoisynth.reconstruct.bench import cached_fits

            fits = cached_fits(Path(fit_cache) / f"{i:03d}.npz", tracks, hand, config.fit)
        rec = reconstruct(tracks, mesh, hand, config, fits=fits)
        fj = rec.fits[side].joints if side in rec.fits else np.full_like(gt, np.nan)
        # observed frames and the frames the fit filled in (the hand not found) apart
        filled = rec.fits[side].filled if side in rec.fits else ~found
        err = np.linalg.norm(fj - gt, axis=-1)
        err_root = np.linalg.norm((fj - fj[:, :1]) - (gt - gt[:, :1]), axis=-1)
        gh = seq.labels["hold_frames"][side]
        hold = next(((g, r) for s, g, r in rec.holds if s == side), None)
        obj_err = np.nan
        if rec.sequence is not None:
            held = np.arange(gh[0], gh[1] + 1)
            d = np.asarray(rec.sequence.object_transl)[held] - np.asarray(seq.object_transl)[held]
            obj_err = float(np.linalg.norm(d, axis=1).mean()) * 100
        rows.append(VideoBenchRow(
            **row,
            mpjpe_lift=float(np.linalg.norm(kp[found] - gt[found], axis=-1).mean()) * 1000,
            mpjpe_fit=float(err[~filled].mean()) * 1000,
            mpjpe_fit_root=float(err_root[~filled].mean()) * 1000,
            filled=float(filled.mean()),
            mpjpe_filled=float(err[filled].mean()) * 1000 if filled.any() else np.nan,
            grasp_err=np.inf if hold is None else float(abs(hold[0] - gh[0])),
            release_err=np.inf if hold is None else float(
                abs((seq.num_frames - 1 if hold[1] is None else hold[1]) - gh[1])),
            object_err_held_cm=obj_err, accepted=rec.accepted, reason=rec.reason,
        ))  # fmt: skip
    return rows


def _save_landmarks(path: Path, lm: Landmarks) -> None:
    from hoisynth._io import atomic_save_npz

    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"{k}_{s}": getattr(lm, k)[s] for k in ("image", "world", "score") for s in lm.score}
    atomic_save_npz(path, seconds_per_frame=np.float64(lm.seconds_per_frame), **arrays)


def _load_landmarks(path: Path) -> Landmarks:
    with np.load(path, allow_pickle=False) as z:
        sides = ("right", "left")
        return Landmarks(*[{s: z[f"{k}_{s}"] for s in sides} for k in ("image", "world", "score")],
                         seconds_per_frame=float(z["seconds_per_frame"]))  # fmt: skip


def format_video_table(rows: list[VideoBenchRow]) -> str:
    """A markdown table: one line per sequence, then the mean (grasp/release: within +-3).
    MPJPE fit and root-rel. are over the frames where the hand was found; "filled" is the
    share of frames the fit filled in (hand not found) and their MPJPE."""
    head = ("| sequence | hand | frames | found | 2D err (px) | MPJPE lifted (mm) | MPJPE fit (mm) "
            "| MPJPE fit root-rel. (mm) | filled: frames, MPJPE (mm) | grasp err (frames) "
            "| release err (frames) | object err held (cm) | accepted | landmarker ms/frame |")  # fmt: skip
    lines = [head, "|" + " --- |" * 14]
    for r in rows:
        lines.append(
            f"| {r.name} | {r.side} | {r.frames} | {r.found:.0%} | {r.error_2d_px:.1f} | "
            f"{r.mpjpe_lift:.1f} | {r.mpjpe_fit:.1f} | {r.mpjpe_fit_root:.1f} | "
            f"{r.filled:.0%}, {r.mpjpe_filled:.1f} | {r.grasp_err:g} | "
            f"{r.release_err:g} | {r.object_err_held_cm:.2f} | "
            f"{'yes' if r.accepted else 'no: ' + r.reason} | {r.ms_per_frame:.0f} |"
        )
    if rows:
        g = np.array([r.grasp_err for r in rows])
        rel = np.array([r.release_err for r in rows])
        m = lambda k: float(np.nanmean([getattr(r, k) for r in rows]))  # noqa: E731
        lines.append(
            f"| **mean of {len(rows)}** | | | {m('found'):.0%} | {m('error_2d_px'):.1f} | "
            f"{m('mpjpe_lift'):.1f} | {m('mpjpe_fit'):.1f} | {m('mpjpe_fit_root'):.1f} | "
            f"{m('filled'):.0%}, {m('mpjpe_filled'):.1f} | {(g <= 3).mean():.0%} within +-3 | {(rel <= 3).mean():.0%} within +-3 | "
            f"{m('object_err_held_cm'):.2f} | {sum(r.accepted for r in rows)}/{len(rows)} | "
            f"{m('ms_per_frame'):.0f} |"
        )
    return "\n".join(lines)
