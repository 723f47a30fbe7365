"""Named evaluation protocols: the papers' frame selection, aggregation and metric definitions.

A protocol is a table of (i) which frames are evaluated, (ii) how a per-frame quantity becomes
a per-hand number and (iii) how the hands are combined (summed or averaged). The per-frame
quantities are always hoisynth's (:mod:`hoisynth.eval.physical`): exact signed distances with a
robust inside test and a solid voxel lattice for the volume, unless ``shell_voxels`` asks for the
released DiffH2O code's surface-shell voxels. Numbers of different protocols are **not**
comparable with each other; each is comparable with its paper's tables only as far as the
definitions below match (see the readings and the ``docs/benchmark.md`` section "Protocols").

``hoisynth`` (the default; columns ``iv_cm3``, ``id_max_mm``, ``cr``):
    every evaluated frame (all, or every ``frame_stride``-th), per-hand means over frames,
    **mean over the present hands** (module docstring of :mod:`hoisynth.eval.physical`).

``diffh2o`` (columns ``diffh2o_iv_cm3``, ``diffh2o_id_mm``, ``diffh2o_cr``): the released
evaluation code of DiffH2O (``eval/eval_grab.py`` and ``eval/metrics/`` of
facebookresearch/diffh2o; the paper's Sec. 5.3.1 only names the metrics):

- Frames: 15 frames of the interaction phase. The code drops the first frame of the interaction
  sample (the pre-transition frame), caps the sample length at ``L = min(len, 150)`` frames and
  takes ``arange(0, L, L // 15)[:15]``. Here the interaction sample is frames ``g..T-1`` with
  ``g`` the interaction start (the sequence's ``grasp_frame`` label, else DiffH2O's grasp
  boundary, :func:`~hoisynth.eval.physical.interaction_start_frame`), so the frames are
  ``g + 1 + k * (L // 15)``, ``k = 0..14``, with ``L = min(T - g, 150)`` (frames, not
  seconds: DiffH2O's GRAB runs at 20 fps, hoisynth's synthetic data at 30). [Readings: with
  ``L < 15`` (where the code's step would be 0) every interaction frame is used; a motion whose
  interaction phase has no frame after ``g`` uses its last frame.]
- IV [cm^3]: per frame, the voxel volume inside both meshes (hoisynth's solid lattice, 5 mm
  pitch as the code); mean over the 15 frames; **summed over the two hands** (the code adds
  the left and right values).
- ID [mm]: per frame the deepest penetration ``max_v max(0, -d(v))`` (0 without penetration),
  mean over the 15 frames, **summed over the hands** (the code's reported depth adds the two
  hands' frame means of the per-frame maximum; the paper calls it "maximum interpenetration
  depth").
- CR [ratio]: per frame the share of hand vertices whose **unsigned** distance to the object
  surface is **< 5 mm** (a vertex deeper than 5 mm inside does not count), averaged only over
  the frames on which some vertex penetrates (the code sets the ratio of a frame without a
  penetrating vertex to 0 and reports the mean over penetrating frames; a hand that never
  penetrates scores 0); **mean over the hands**.
- What is *not* reproduced: the code's one-ray parity inside test (one fixed direction, rays
  nearly parallel to a triangle skipped), which flags vertices far outside the object as inside
  and inflates ID; its 1 % quadric decimation of GRAB's object meshes; and its use of the first
  15 consecutive object poses against the 15 down-sampled hand frames (the hands are evaluated
  on the down-sampled frames, the object vertices on frames ``0..14`` of the interaction
  sample). hoisynth evaluates hand and object on the same frame, the evident intent.
- ``shell_voxels=True`` reproduces the code's volume: the object's **surface shell** is
  voxelised (trimesh ``voxelized``: the mesh is midpoint-subdivided until every edge is at most
  half the pitch, and the voxels are ``round(vertex / pitch)`` of the subdivided vertices, in
  the posed object's world coordinates), and the shell voxel centres inside the hand mesh are
  counted times pitch^3. Light contact then counts volume and deep penetration is undercounted
  (only the shell, not the object's interior, is sampled): use it to compare with DiffH2O's
  published tables, not to measure penetration.

``flowhoi`` (columns ``flowhoi_iv_cm3``, ``flowhoi_id_cm``, ``flowhoi_cr_pct``,
``flowhoi_ivu``): FlowHOI supplementary Sec. H.A (S2-S7), in the units of its Table I:

- Frames: every evaluated frame ("averaged over time", S3; ``frame_stride`` applies).
- IV [cm^3]: ``Vol(M_h ∩ M_o)`` per frame (hoisynth's solid lattice; FlowHOI names no method
  or pitch), mean over frames.
- ID [cm]: per frame the mean depth over the penetrating vertices (S4), "temporally averaged
  over all frames". [Reading: a frame without a penetrating vertex counts 0, as the
  ``max(0, .)`` of S4 suggests; the alternative, averaging only over penetrating frames, gives
  larger numbers.]
- CR [%]: S5 with signed distance ``d <= 5 mm`` (penetrating vertices count), averaged over the
  contact frames ``CR_t > 0`` (hoisynth's ``cr_contact``).
- IVU [cm]: S6-S7, ``IV_t / (CR_t * Area(M_h))`` over the contact frames.
- Hands: "computed independently for each hand and then averaged across hands"; a hand with no
  contact frame has no CR/IVU and is left out of that average (if no hand has one: NaN).

Python: ``evaluate_folder(..., config=EvalConfig(protocols=("hoisynth", "diffh2o")))``, or
:func:`protocol_metrics` on one sequence; CLI ``hoisynth eval --protocol diffh2o`` (repeatable,
or comma-separated) and ``--shell-voxels``.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from hoisynth.errors import EvaluationError
from hoisynth.eval.physical import (
    M3_TO_CM3,
    HandPhysicalMetrics,
    PhysicalConfig,
    SequencePhysicalMetrics,
    object_mesh_of,
    physical_metrics,
)
from hoisynth.geometry.mesh import ObjectMesh

__all__ = [
    "DIFFH2O_MAX_FRAMES",
    "DIFFH2O_NUM_FRAMES",
    "PROTOCOLS",
    "EvalProtocol",
    "ProtocolMetric",
    "check_shell_voxels",
    "diffh2o_frames",
    "get_protocol",
    "parse_protocols",
    "protocol_columns",
    "protocol_metrics",
    "protocol_values",
    "shell_points",
    "shell_voxel_iv",
]

#: Frames DiffH2O's released code evaluates per motion, and its cap on the interaction length.
DIFFH2O_NUM_FRAMES = 15
DIFFH2O_MAX_FRAMES = 150

HandReducer = Callable[[HandPhysicalMetrics, np.ndarray], float]


def _mean_iv(h: HandPhysicalMetrics, iv: np.ndarray) -> float:
    return float(iv.mean())


def _mean_depth_max_mm(h: HandPhysicalMetrics, iv: np.ndarray) -> float:
    return float(h.depth_max_mm.mean())


def _mean_depth_mean_cm(h: HandPhysicalMetrics, iv: np.ndarray) -> float:
    return float(h.depth_mean_mm.mean()) / 10.0


def _cr_penetrating_unsigned(h: HandPhysicalMetrics, iv: np.ndarray) -> float:
    if h.surface_vertices is None:  # pragma: no cover - always set by hand_physical_metrics
        raise EvaluationError("the hand metrics lack surface_vertices; recompute them")
    pen = h.penetrating_vertices > 0
    if not pen.any():
        return 0.0
    return float((h.surface_vertices[pen] / float(h.num_vertices)).mean())


def _cr_contact_pct(h: HandPhysicalMetrics, iv: np.ndarray) -> float:
    c = h.contact_frames
    return float(h.contact_ratio[c].mean()) * 100.0 if c.any() else float("nan")


def _ivu_cm(h: HandPhysicalMetrics, iv: np.ndarray) -> float:
    c = h.contact_frames
    if not c.any():
        return float("nan")
    return float(np.mean(iv[c] / (h.contact_ratio[c] * h.hand_area_cm2)))


@dataclass(frozen=True)
class ProtocolMetric:
    """One column of a protocol.

    Attributes:
        key: the column's key in reports (``<protocol>_<metric>_<unit>``).
        label, unit, better, source: how it is printed (:class:`~hoisynth.eval.report.MetricInfo`).
        per_hand: per-hand value from that hand's per-frame metrics and per-frame IV (cm^3).
        hands: ``"sum"`` or ``"mean"`` over the present hands (NaN hands left out of a mean).
    """

    key: str
    label: str
    unit: str
    better: Literal["lower", "higher", "closer"]
    source: str
    per_hand: HandReducer
    hands: Literal["sum", "mean"]


@dataclass(frozen=True)
class EvalProtocol:
    """A named protocol (see the module docstring for each one's definitions).

    Attributes:
        name: ``"hoisynth"``, ``"diffh2o"`` or ``"flowhoi"``.
        title: one line for docs and tables.
        frames: ``"evaluated"`` (every evaluated frame: all, or the config's stride) or
            ``"diffh2o_15"`` (:func:`diffh2o_frames`).
        metrics: the columns this protocol adds (empty for ``hoisynth``, whose columns are the
            default physical metrics).
        columns: the report keys of its physical columns, in table order.
    """

    name: str
    title: str
    frames: Literal["evaluated", "diffh2o_15"]
    metrics: tuple[ProtocolMetric, ...]
    columns: tuple[str, ...]


_DIFFH2O_SRC = "DiffH2O released eval code"
_FLOWHOI_SRC = "FlowHOI supp. H.A"

PROTOCOLS: dict[str, EvalProtocol] = {
    "hoisynth": EvalProtocol(
        "hoisynth",
        "every evaluated frame, mean over hands, robust inside test, solid voxels",
        "evaluated",
        (),
        ("iv_cm3", "id_max_mm", "cr"),
    ),
    "diffh2o": EvalProtocol(
        "diffh2o",
        "15 interaction frames, IV and ID summed over hands, CR on penetrating frames",
        "diffh2o_15",
        (
            ProtocolMetric(
                "diffh2o_iv_cm3",
                "IV DiffH2O",
                "cm^3",
                "lower",
                f"{_DIFFH2O_SRC}: 15 frames, sum over hands",
                _mean_iv,
                "sum",
            ),
            ProtocolMetric(
                "diffh2o_id_mm",
                "ID DiffH2O",
                "mm",
                "lower",
                f"{_DIFFH2O_SRC}: per-frame max depth, 15 frames, sum over hands",
                _mean_depth_max_mm,
                "sum",
            ),
            ProtocolMetric(
                "diffh2o_cr",
                "CR DiffH2O",
                "ratio",
                "higher",
                f"{_DIFFH2O_SRC}: |d| < 5 mm on penetrating frames, mean over hands",
                _cr_penetrating_unsigned,
                "mean",
            ),
        ),
        ("diffh2o_iv_cm3", "diffh2o_id_mm", "diffh2o_cr"),
    ),
    "flowhoi": EvalProtocol(
        "flowhoi",
        "every evaluated frame, mean over hands, FlowHOI Table I units (ID cm, CR %)",
        "evaluated",
        (
            ProtocolMetric(
                "flowhoi_iv_cm3",
                "IV FlowHOI",
                "cm^3",
                "lower",
                f"{_FLOWHOI_SRC} S2-S3",
                _mean_iv,
                "mean",
            ),
            ProtocolMetric(
                "flowhoi_id_cm",
                "ID FlowHOI",
                "cm",
                "lower",
                f"{_FLOWHOI_SRC} S4 (mean depth, all frames)",
                _mean_depth_mean_cm,
                "mean",
            ),
            ProtocolMetric(
                "flowhoi_cr_pct",
                "CR FlowHOI",
                "%",
                "higher",
                f"{_FLOWHOI_SRC} S5 (contact frames)",
                _cr_contact_pct,
                "mean",
            ),
            ProtocolMetric(
                "flowhoi_ivu",
                "IVU FlowHOI",
                "cm",
                "lower",
                f"{_FLOWHOI_SRC} S6-S7",
                _ivu_cm,
                "mean",
            ),
        ),
        ("flowhoi_iv_cm3", "flowhoi_id_cm", "flowhoi_cr_pct", "flowhoi_ivu"),
    ),
}


def get_protocol(name: str) -> EvalProtocol:
    """The protocol called ``name`` (case-insensitive); a clear error naming the choices."""
    key = str(name).strip().lower()
    if key not in PROTOCOLS:
        raise EvaluationError(
            f"unknown protocol {name!r}; use one of {', '.join(PROTOCOLS)} (e.g. --protocol diffh2o)"
        )
    return PROTOCOLS[key]


def parse_protocols(values: Iterable[str] | str | None) -> tuple[str, ...]:
    """Protocol names from repeated and/or comma-separated values, checked, duplicates dropped,
    in the given order; ``("hoisynth",)`` when none is given."""
    if values is None:
        return ("hoisynth",)
    items = [values] if isinstance(values, str) else list(values)
    names: list[str] = []
    for item in items:
        for part in str(item).split(","):
            if part.strip():
                name = get_protocol(part).name
                if name not in names:
                    names.append(name)
    return tuple(names) if names else ("hoisynth",)


def protocol_columns(protocols: Iterable[str]) -> tuple[str, ...]:
    """The physical table columns of these protocols, in order."""
    return tuple(k for p in parse_protocols(list(protocols)) for k in get_protocol(p).columns)


def diffh2o_frames(num_frames: int, interaction_start: int) -> np.ndarray:
    """DiffH2O's 15 evaluated frames of a ``num_frames`` motion whose interaction phase starts
    at ``interaction_start`` (``g``): ``g + 1 + k * (L // 15)``, ``k < 15``, with
    ``L = min(num_frames - g, 150)``; every frame after ``g`` when ``L < 15``; the last frame
    when none follows ``g`` (module docstring)."""
    t, g = int(num_frames), int(interaction_start)
    if t < 1 or not 0 <= g < t:
        raise EvaluationError(f"interaction start {g} is outside a {t}-frame motion")
    length = min(t - g, DIFFH2O_MAX_FRAMES)
    step = length // DIFFH2O_NUM_FRAMES
    if step == 0:
        frames = np.arange(g + 1, t, dtype=np.int64)
    else:
        frames = g + 1 + np.arange(0, length, step, dtype=np.int64)[:DIFFH2O_NUM_FRAMES]
    frames = frames[frames < t]
    return frames if frames.size else np.array([t - 1], np.int64)


# ----------------------------------------------------------------------------------------------
# Surface-shell voxels (the released DiffH2O code's volume)
# ----------------------------------------------------------------------------------------------

_SHELL_CACHE: OrderedDict[tuple[str, float], np.ndarray] = OrderedDict()


def shell_points(mesh: ObjectMesh, pitch_m: float = 0.005, max_iter: int = 10) -> np.ndarray:
    """(N, 3) object-frame points whose rounded lattice indices give the shell voxels.

    Equivalent to midpoint-subdividing every triangle until its edges are at most
    ``pitch_m / 2`` (at most ``max_iter`` times, as trimesh's ``voxelize_subdivide``): a face
    whose longest edge is ``e`` is split ``k = ceil(log2(e / (pitch / 2)))`` times, and its
    subdivided vertices are the barycentric grid ``(i, j) / 2**k``. Cached per mesh and pitch.
    """
    key = (mesh.fingerprint, float(pitch_m))
    hit = _SHELL_CACHE.get(key)
    if hit is not None:
        return hit
    v = np.asarray(mesh.vertices, np.float64)
    tri = v[np.asarray(mesh.faces, np.int64)]
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    max_edge = 0.5 * float(pitch_m)
    ratio = np.maximum(edges / max_edge, 1.0)
    k = np.clip(np.ceil(np.log2(ratio) - 1e-12), 0, max_iter).astype(int)
    parts = [v]
    for level in np.unique(k):
        if level == 0:
            continue
        n = 1 << int(level)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        a, b = i[keep] / n, j[keep] / n  # barycentric weights of v1 and v2
        sel = tri[k == level]
        e1, e2 = sel[:, 1] - sel[:, 0], sel[:, 2] - sel[:, 0]
        pts = sel[:, None, 0] + a[None, :, None] * e1[:, None] + b[None, :, None] * e2[:, None]
        parts.append(pts.reshape(-1, 3))
    out = np.concatenate(parts)
    _SHELL_CACHE[key] = out
    while len(_SHELL_CACHE) > 16:
        _SHELL_CACHE.popitem(last=False)
    return out


def shell_voxel_iv(
    hand_vertices: np.ndarray | list[np.ndarray],
    hand_faces: np.ndarray,
    shell: np.ndarray,
    object_rotations: np.ndarray,
    object_translations: np.ndarray,
    pitch_m: float = 0.005,
) -> np.ndarray:
    """(F,) DiffH2O-code volume in cm^3: shell voxel centres of the posed object (world lattice
    ``index * pitch``) inside the hand mesh (generalised winding number > 1/2), times pitch^3.

    Args:
        hand_vertices: (F, V, 3) world hand vertices (or (H, F, V, 3) for H hands sharing
            ``hand_faces``: the result is then (H, F)); hand_faces: (M, 3) their triangles.
        shell: (N, 3) object-frame points from :func:`shell_points`.
        object_rotations, object_translations: (F, 3, 3) / (F, 3), ``x = R x_obj + t``.
        pitch_m: voxel pitch (5 mm in DiffH2O's code).
    """
    import igl

    hv = np.asarray(hand_vertices, np.float64)
    single = hv.ndim == 3
    hv = hv[None] if single else hv
    hf = np.ascontiguousarray(hand_faces, np.int64)
    r = np.asarray(object_rotations, np.float64)
    t = np.asarray(object_translations, np.float64)
    out = np.zeros(hv.shape[:2])
    for f in range(hv.shape[1]):
        # Voxel indices of the posed shell; only those in some hand's box can be inside it.
        lo = np.floor(hv[:, f].min(axis=1).min(axis=0) / pitch_m) - 1
        hi = np.ceil(hv[:, f].max(axis=1).max(axis=0) / pitch_m) + 1
        # Shell points that can round into the hands' boxes (object-frame box + one pitch).
        local = (hv[:, f].reshape(-1, 3) - t[f]) @ r[f]
        near = np.all(
            (shell >= local.min(axis=0) - pitch_m) & (shell <= local.max(axis=0) + pitch_m), 1
        )
        idx = np.round((shell[near] @ r[f].T + t[f]) / pitch_m)
        idx = idx[np.all((idx >= lo) & (idx <= hi), axis=1)].astype(np.int64)
        if idx.size == 0:
            continue
        span = (hi - lo + 1).astype(np.int64)
        key = (idx[:, 0] - int(lo[0])) * span[1] * span[2] + (idx[:, 1] - int(lo[1])) * span[2]
        key += idx[:, 2] - int(lo[2])
        _, first = np.unique(key, return_index=True)
        centres = idx[first] * pitch_m
        for h in range(hv.shape[0]):
            box = np.all((centres >= hv[h, f].min(axis=0)) & (centres <= hv[h, f].max(axis=0)), 1)
            if not box.any():
                continue
            w = igl.fast_winding_number(np.ascontiguousarray(hv[h, f]), hf, centres[box])
            out[h, f] = np.count_nonzero(w > 0.5) * pitch_m**3 * M3_TO_CM3
    return out[0] if single else out


# ----------------------------------------------------------------------------------------------
# Protocol values of a sequence
# ----------------------------------------------------------------------------------------------


def _combine(values: list[float], how: str) -> float:
    x = np.asarray(values, np.float64)
    if how == "sum":
        return float(x.sum())
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def protocol_values(
    protocol: EvalProtocol, physical: SequencePhysicalMetrics, iv: dict[str, np.ndarray]
) -> dict[str, float]:
    """The protocol's columns from per-hand metrics on its frames and per-hand per-frame IV."""
    out: dict[str, float] = {}
    for m in protocol.metrics:
        per_hand = [m.per_hand(h, iv[side]) for side, h in physical.hands.items()]
        out[m.key] = _combine(per_hand, m.hands)
    return out


def protocol_metrics(
    seq: object,
    hand_model: object,
    protocols: Iterable[str] | str = ("diffh2o", "flowhoi"),
    config: PhysicalConfig | None = None,
    evaluated: SequencePhysicalMetrics | None = None,
    interaction_start: int | None = None,
    shell_voxels: bool = False,
    object_mesh: ObjectMesh | None = None,
) -> dict[str, float]:
    """The columns of ``protocols`` for one ``HOISequence`` (``hoisynth`` adds none).

    Args:
        seq: the motion; hand_model: its hand model (``use_pca=False``).
        protocols: protocol names.
        config: physical settings (pitch, contact threshold, frame stride of ``"evaluated"``).
        evaluated: the sequence's :func:`~hoisynth.eval.physical.physical_metrics` with the same
            ``config``, reused for ``"evaluated"`` frames and for the interaction start.
        interaction_start: the interaction start for DiffH2O's frames (default: ``evaluated``'s,
            else :func:`~hoisynth.eval.physical.interaction_start_frame`).
        shell_voxels: IV by the released DiffH2O code's surface-shell voxels.
        object_mesh: the object (default: the sequence's mesh).
    """
    cfg = config or PhysicalConfig()
    names = parse_protocols(protocols)
    chosen = [get_protocol(n) for n in names if get_protocol(n).metrics]
    if not chosen:
        return {}
    mesh = object_mesh if object_mesh is not None else object_mesh_of(seq)
    if evaluated is None and (
        interaction_start is None or any(p.frames == "evaluated" for p in chosen)
    ):
        evaluated = physical_metrics(seq, hand_model, mesh, cfg, interaction_start)
    start = interaction_start if interaction_start is not None else evaluated.interaction_start
    out: dict[str, float] = {}
    for p in chosen:
        if p.frames == "diffh2o_15":
            frames = diffh2o_frames(int(seq.num_frames), start)  # type: ignore[attr-defined]
            res = physical_metrics(seq, hand_model, mesh, cfg, start, frames=frames)
        else:
            res = evaluated
        iv = {side: h.iv_cm3 for side, h in res.hands.items()}
        if shell_voxels:
            iv = _shell_iv(seq, hand_model, mesh, res.frames, cfg.pitch_m)
        out.update(protocol_values(p, res, iv))
    return out


def _shell_iv(
    seq: object, hand_model: object, mesh: ObjectMesh, frames: np.ndarray, pitch_m: float
) -> dict[str, np.ndarray]:
    shell = shell_points(mesh, pitch_m)
    rot = seq.object_rotations()[frames]  # type: ignore[attr-defined]
    transl = np.asarray(seq.object_transl, np.float64)[frames]  # type: ignore[attr-defined]
    with torch.inference_mode():
        outputs = seq.hand_outputs(hand_model, frames=frames)  # type: ignore[attr-defined]
    sides = list(outputs)
    faces = [outputs[s].faces.detach().cpu().numpy() for s in sides]
    verts = np.stack([outputs[s].vertices.detach().cpu().double().numpy() for s in sides])
    if all(np.array_equal(faces[0], f) for f in faces[1:]):  # both hands in one pass
        iv = shell_voxel_iv(verts, faces[0], shell, rot, transl, pitch_m)
    else:  # pragma: no cover - hand models with different left/right triangulations
        iv = np.stack(
            [
                shell_voxel_iv(v, f, shell, rot, transl, pitch_m)
                for v, f in zip(verts, faces, strict=True)
            ]
        )
    return {side: iv[k] for k, side in enumerate(sides)}


def check_shell_voxels(protocols: Iterable[str], shell_voxels: bool) -> None:
    """``shell_voxels`` needs a protocol with its own IV column (diffh2o or flowhoi)."""
    if shell_voxels and not any(get_protocol(p).metrics for p in parse_protocols(protocols)):
        raise EvaluationError(
            "--shell-voxels changes the IV of the diffh2o/flowhoi protocols only; add "
            "--protocol diffh2o"
        )
