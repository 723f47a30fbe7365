"""``hoisynth bench reconstruct``: reconstruct perturbed synthetic sequences, compare with truth.

Tracks are made from ground-truth keypoints plus seeded Gaussian noise (``noise_mm`` standard
deviation per axis, independent per keypoint and frame); only the object's initial pose is
given. Figures per noise level: MPJPE (world and root-relative) of the hand fit and of the
output sequence (after alignment), grasp and release frame error (fraction of ground-truth
holds within +-2 frames), object position error while held (ground-truth held frames), penetration
and contact after alignment (:func:`hoisynth.data.stats.sequence_quality`), acceptance.

:func:`baseline_config` is the rule before issue 17's second round (the paper's transition rule
with the thumb-and-two-tips gate, the object carried in the newest holder's wrist frame, the
alignment offset on the object, the paper's contact hypotheses): ``hoisynth bench reconstruct
--method paper`` measures it on the same tracks.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.data.sequence import HOISequence
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.reconstruct.fit import FitConfig, HandFit, fit_hand
from hoisynth.reconstruct.pipeline import ReconstructConfig, reconstruct
from hoisynth.reconstruct.tracks import HandKeypoints, TrackSequence

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

__all__ = [
    "BenchRow",
    "baseline_config",
    "cached_fits",
    "format_table",
    "run_reconstruct_benchmark",
    "tracks_from_sequence",
]


def baseline_config() -> ReconstructConfig:
    """The earlier settings (see the module docstring), for before/after figures."""
    from hoisynth.reconstruct.align import AlignConfig
    from hoisynth.reconstruct.transitions import TransitionConfig

    return ReconstructConfig(
        transitions=TransitionConfig(method="paper", persist=3),
        align=AlignConfig(paper_contacts=True),
        align_moves="object",
        carry="wrist",
    )


def tracks_from_sequence(
    seq: HOISequence, hand: HandModel, noise_m: float, seed: int
) -> TrackSequence:
    """Tracks of ``seq``'s present hands: its keypoints plus N(0, noise_m^2) per axis."""
    rng = np.random.default_rng(seed)
    outs = seq.hand_outputs(hand, keypoints_only=True)
    hands = {}
    for side in ("right", "left"):
        if side in outs:
            j = outs[side].joints.detach().double().numpy()
            hands[side] = HandKeypoints(j + rng.normal(0.0, noise_m, j.shape), np.ones(j.shape[:2]))
    return TrackSequence(
        fps=seq.fps, hands=hands,
        object_initial_transl=np.asarray(seq.object_transl[0], np.float64),
        object_initial_orient=np.asarray(seq.object_orient[0], np.float64),
        object_name=seq.object_name, text=(seq.texts.get("simple") or [""])[0],
        action=str(seq.labels.get("action", "")), name=f"seq_seed{seed}",
    )  # fmt: skip


@dataclass
class BenchRow:
    """Figures at one noise level (lengths in mm, frames, fractions)."""

    noise_mm: float
    sequences: int
    accepted: int
    mpjpe: float
    mpjpe_root: float
    mpjpe_out: float
    grasp_within2: float
    release_within2: float
    grasp_err: float
    release_err: float
    object_err_held_cm: float
    penetration_mm: float
    contact_held: float
    gt_penetration_mm: float
    seconds_per_seq: float


def run_reconstruct_benchmark(
    sequences: list[HOISequence], noise_mm: list[float], seed: int = 0,
    config: ReconstructConfig = ReconstructConfig(), fit_cache: str | Path | None = None,
) -> list[BenchRow]:  # fmt: skip
    """Reconstruct every sequence at every noise level.

    ``fit_cache``: a folder where the hand fits are kept (:func:`cached_fits`) and reused, so
    that a change of the transition rule, alignment or filters is re-measured without refitting.
    """
    import time

    from tqdm import tqdm

    from hoisynth import hands
    from hoisynth.data.stats import sequence_quality
    from hoisynth.geometry.sdf_grid import SDFGrid

    hand = hands.create("openhand", flat_hand_mean=True)
    rows = []
    prepared = []
    for seq in sequences:
        mesh = ObjectMesh(np.asarray(seq.object_vertices, np.float64), seq.object_faces)
        sdf = SDFGrid.from_mesh(mesh, resolution=config.sdf_resolution)
        gt_q = sequence_quality(seq, hand, stride=2, sdf=sdf)
        prepared.append((seq, mesh, sdf, gt_q))
    for k, noise in enumerate(noise_mm):
        e_w, e_r, e_o, g_err, r_err, o_err, pen, cont, gpen = ([] for _ in range(9))
        accepted, t0 = 0, time.perf_counter()
        bar = tqdm(prepared, desc=f"reconstruct {noise:g} mm", unit="seq", leave=False)
        for i, (seq, mesh, sdf, gt_q) in enumerate(bar):
            tracks = tracks_from_sequence(seq, hand, noise / 1000.0, seed + 1000 * k + i)
            fits = None
            if fit_cache is not None:
                fits = cached_fits(Path(fit_cache) / f"{i:03d}_{noise:g}mm.npz", tracks, hand,
                                   config.fit)  # fmt: skip
            rec = reconstruct(tracks, mesh, hand, config, sdf=sdf.double(), fits=fits)
            accepted += int(rec.accepted)
            gt = seq.hand_outputs(hand, keypoints_only=True)
            for s, f in rec.fits.items():
                j = gt[s].joints.detach().double().numpy()
                e_w.append(np.linalg.norm(f.joints - j, axis=-1).mean())
                e_r.append(np.linalg.norm((f.joints - f.joints[:, :1]) - (j - j[:, :1]),
                                          axis=-1).mean())  # fmt: skip
            gt_holds = seq.labels.get("hold_frames", {})
            found = {s: (g, r) for s, g, r in rec.holds}
            for s, (a, b) in gt_holds.items():
                if s not in found:
                    g_err.append(np.inf)
                    r_err.append(np.inf)
                    continue
                g, r = found[s]
                g_err.append(abs(g - a))
                r_err.append(abs((seq.num_frames - 1 if r is None else r) - b))
            if rec.sequence is not None:
                out = rec.sequence.hand_outputs(hand, keypoints_only=True)
                for s in rec.fits:
                    j = gt[s].joints.detach().double().numpy()
                    e_o.append(np.linalg.norm(out[s].joints.detach().double().numpy() - j,
                                              axis=-1).mean())  # fmt: skip
                held = sorted({t for a, b in gt_holds.values() for t in range(a, b + 1)})
                if held:
                    d = (
                        np.asarray(rec.sequence.object_transl)[held]
                        - np.asarray(seq.object_transl)[held]
                    )
                    o_err.append(np.linalg.norm(d, axis=1).mean())
                q = sequence_quality(rec.sequence, hand, stride=2, sdf=sdf)
                pen.append(q.mean_penetration)
                if q.hold_frames:
                    cont.append(q.hold_contact_ratio)
                gpen.append(gt_q.mean_penetration)
        g_arr, r_arr = np.asarray(g_err, float), np.asarray(r_err, float)
        rows.append(BenchRow(
            noise_mm=noise, sequences=len(prepared), accepted=accepted,
            mpjpe=float(np.mean(e_w)) * 1000, mpjpe_root=float(np.mean(e_r)) * 1000,
            mpjpe_out=float(np.mean(e_o)) * 1000 if e_o else float("nan"),
            grasp_within2=float((g_arr <= 2).mean()), release_within2=float((r_arr <= 2).mean()),
            grasp_err=float(np.median(g_arr)), release_err=float(np.median(r_arr)),
            object_err_held_cm=float(np.mean(o_err)) * 100 if o_err else float("nan"),
            penetration_mm=float(np.mean(pen)) * 1000 if pen else float("nan"),
            contact_held=float(np.mean(cont)) if cont else float("nan"),
            gt_penetration_mm=float(np.mean(gpen)) * 1000 if gpen else float("nan"),
            seconds_per_seq=(time.perf_counter() - t0) / max(1, len(prepared)),
        ))  # fmt: skip
    return rows


_FIT_FIELDS = ("global_orient", "hand_pose", "transl", "joints", "error", "valid")


#: FitConfig fields added after fits were first cached, with the values that fit as before
#: they existed: left out of the key at those values, so such cached fits stay valid.
_LATER_FIT_FIELDS = {"residual": True, "w_mahalanobis": 0.0}


def _config_key(config: FitConfig) -> str:
    """``repr(config)`` without the later fields at their earlier behaviour's values."""
    from dataclasses import fields

    items = [f"{f.name}={getattr(config, f.name)!r}" for f in fields(config)
             if getattr(config, f.name) != _LATER_FIT_FIELDS.get(f.name, object())]  # fmt: skip
    return f"{type(config).__name__}({', '.join(items)})"


def _fit_key(tracks: TrackSequence, config: FitConfig) -> str:
    """What a cached fit was made from: the fit settings and the tracks' keypoints."""
    h = hashlib.sha256(_config_key(config).encode())
    for side in sorted(tracks.hands):
        h.update(side.encode())
        h.update(np.ascontiguousarray(tracks.hands[side].keypoints, np.float64).tobytes())
        h.update(np.ascontiguousarray(tracks.hands[side].confidence, np.float64).tobytes())
    return h.hexdigest()


def cached_fits(
    path: str | Path, tracks: TrackSequence, hand: HandModel, config: FitConfig
) -> dict[str, HandFit]:
    """The hand fits of ``tracks`` from ``path`` (.npz) when it holds fits of exactly these
    keypoints with these settings, else fitted now and written there (atomically)."""
    from hoisynth._io import atomic_save_npz

    path, key = Path(path), _fit_key(tracks, config)
    if path.is_file():
        with np.load(path) as d:
            if str(d["key"]) == key:
                return {s: HandFit(**{f: d[f"{s}_{f}"] for f in _FIT_FIELDS},
                                   scale=float(d[f"{s}_scale"])) for s in tracks.hands}  # fmt: skip
    fits = {s: fit_hand(hand, s, h, config) for s, h in tracks.hands.items()}
    arrays: dict[str, np.ndarray] = {"key": np.array(key)}
    for s, f in fits.items():
        arrays.update({f"{s}_{n}": np.asarray(getattr(f, n)) for n in _FIT_FIELDS})
        arrays[f"{s}_scale"] = np.float64(f.scale)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(path, **arrays)
    return fits


def format_table(rows: list[BenchRow]) -> str:
    """A markdown table of the rows."""
    head = ("| noise (mm) | accepted | MPJPE world (mm) | MPJPE root-rel. (mm) | MPJPE output (mm) "
            "| grasp +-2 | release +-2 | grasp / release median err (frames) | object err held (cm) "
            "| penetration (mm; GT) | contact while held | s/seq |")  # fmt: skip
    lines = [head, "|" + " --- |" * 12]
    for r in rows:
        lines.append(
            f"| {r.noise_mm:g} | {r.accepted}/{r.sequences} | {r.mpjpe:.1f} | {r.mpjpe_root:.1f} | "
            f"{r.mpjpe_out:.1f} | "
            f"{r.grasp_within2:.0%} | {r.release_within2:.0%} | {r.grasp_err:g} / {r.release_err:g} "
            f"| {r.object_err_held_cm:.2f} | {r.penetration_mm:.2f} ({r.gt_penetration_mm:.2f}) | "
            f"{r.contact_held:.0%} | {r.seconds_per_seq:.1f} |"
        )
    return "\n".join(lines)


def load_sequences(folder: str | Path, limit: int) -> list[HOISequence]:
    """Up to ``limit`` sequences of a dataset folder's test split (else any .npz below it)."""
    root = Path(folder)
    files = sorted((root / "test").glob("*.npz")) or sorted(root.rglob("*.npz"))
    return [HOISequence.load(p) for p in files[:limit]]
