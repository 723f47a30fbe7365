"""Turn :class:`~hoisynth.data.sequence.HOISequence` objects into the web viewer's JSON payload.

The page (``static/viewer.js``) draws meshes, so the payload carries geometry, not parameters:

- per hand and frame the posed vertices, computed here with the hand model (so any
  :class:`~hoisynth.hands.base.HandModel`, MANO pose correctives included, shows exactly), plus
  the hand's faces once;
- the object mesh once (object frame) and its per-frame rotation (T, 3, 3) and translation (T, 3);
- per hand vertex and frame a contact flag: the vertex is within ``contact_threshold`` (5 mm) of
  the object surface or inside it;
- texts, labels, fps, a display label and a role (``ground_truth`` / ``generated`` / ``sequence``);
- for a sequence made in a scene (``metadata["scene"]``, :mod:`hoisynth.scene`), the scene's parts
  but the table (wall, shelves, boxes) as one static triangle mesh (``scene``: ``vertices``,
  ``faces``, ``labels``; every face its own vertices, so each box is shaded flat).

Size: hand vertices dominate (2 hands x 3202 vertices x 3 x T). They are quantised to uint16 on a
per-hand bounding box with a step of at least :data:`MIN_STEP_M` (error <= step / 2, 25 um for
hands that stay inside a 3 m box), delta-coded along time, laid out component-major then
vertex-major (so one vertex's trajectory is contiguous), split into low/high byte planes and
zlib-compressed. A 200-frame two-hand sequence is well under a megabyte this way.

Every array travels as a *blob*: ``{"dtype": "<f4"|"<u4"|"|u1", "shape": [...], "codec":
"zlib", "b64": ...}``; the page inflates blobs with the browser's ``DecompressionStream``.
:func:`decode_payload` is the exact Python inverse, used by the tests.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
import math
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoisynth.data.sequence import SIDES, HOISequence
from hoisynth.errors import MeshError, ViewerError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M
from hoisynth.hands.base import HandModel
from hoisynth.viz.scene import scene_box_mesh

__all__ = [
    "CONTACT_THRESHOLD_M",
    "MIN_STEP_M",
    "PAYLOAD_FORMAT",
    "PAYLOAD_VERSION",
    "ROLES",
    "DecodedSequence",
    "SequenceInput",
    "build_payload",
    "contact_flags",
    "decode_payload",
    "default_hand_model",
    "load_sequences",
    "payload_to_json",
]

PAYLOAD_FORMAT = "hoisynth-viewer"
PAYLOAD_VERSION = 1
CONTACT_THRESHOLD_M = CONTACT_DISTANCE_M
"""A hand vertex is *in contact* when its signed distance to the object is below this (metres)."""
MIN_STEP_M = 5e-5
"""Smallest quantisation step of hand vertices (metres); the decoding error is at most half."""
ROLES: tuple[str, ...] = ("ground_truth", "generated", "sequence")
LAYOUTS: tuple[str, ...] = ("side", "overlay")
_ZLIB_LEVEL = 6
_SDF_RESOLUTION = 40

SequenceInput = HOISequence | str | os.PathLike[str]


# ---------------------------------------------------------------------------------- blobs


def _blob(array: np.ndarray, dtype: str) -> dict[str, Any]:
    """Encode ``array`` as little-endian ``dtype``, zlib-compressed and base64'd."""
    arr = np.ascontiguousarray(array, dtype=np.dtype(dtype))
    data = zlib.compress(arr.tobytes(), _ZLIB_LEVEL)
    return {
        "dtype": np.dtype(dtype).str,
        "shape": list(arr.shape),
        "codec": "zlib",
        "b64": base64.b64encode(data).decode("ascii"),
    }


def _unblob(blob: dict[str, Any]) -> np.ndarray:
    try:
        raw = zlib.decompress(base64.b64decode(blob["b64"]))
        return np.frombuffer(raw, dtype=np.dtype(blob["dtype"])).reshape(blob["shape"]).copy()
    except (KeyError, TypeError, ValueError, zlib.error) as exc:
        raise ViewerError(f"viewer payload blob is corrupt ({exc}); rebuild the payload") from None


def _encode_vertices(verts: np.ndarray) -> dict[str, Any]:
    """(T, V, 3) metres -> delta-coded uint16 byte planes (see the module docstring)."""
    v = np.asarray(verts, dtype=np.float64)
    lo = v.reshape(-1, 3).min(axis=0)
    hi = v.reshape(-1, 3).max(axis=0)
    step = np.maximum((hi - lo) / 65535.0, MIN_STEP_M)
    q = np.rint((v - lo) / step).astype(np.int64)  # (T, V, 3) in [0, 65535]
    delta = q.copy()
    delta[1:] -= q[:-1]
    planar = np.ascontiguousarray((delta % 65536).astype("<u2").transpose(2, 1, 0))  # (3, V, T)
    planes = planar.view(np.uint8).reshape(-1, 2).T  # row 0: low bytes, row 1: high bytes
    return {
        "encoding": "delta-u16-planes",
        "shape": list(v.shape),
        "origin": lo.tolist(),
        "step": step.tolist(),
        "data": _blob(planes, "|u1"),
    }


def _decode_vertices(enc: dict[str, Any]) -> np.ndarray:
    t, nv, _ = enc["shape"]
    planes = _unblob(enc["data"]).reshape(2, -1).astype(np.int64)
    delta = (planes[0] | (planes[1] << 8)).reshape(3, nv, t)
    q = np.cumsum(delta, axis=2) % 65536
    pos = q.transpose(2, 1, 0) * np.asarray(enc["step"]) + np.asarray(enc["origin"])
    return pos.astype(np.float32)


# ---------------------------------------------------------------------------------- inputs


@functools.lru_cache(maxsize=2)
def default_hand_model(name: str) -> HandModel:
    """The hand model a sequence's ``hand_model`` name needs when none is passed (cached).

    OpenHand ships with hoisynth; MANO is read from ``$HOISYNTH_MANO_DIR`` (else a one-line
    error says how to point hoisynth at the MANO files).
    """
    from hoisynth import hands

    return hands.create(name, flat_hand_mean=True)


def load_sequences(items: Sequence[SequenceInput]) -> tuple[list[HOISequence], list[str | None]]:
    """Load paths (``.npz``) and pass sequences through; also return each path's file stem.

    Raises:
        ViewerError: no items, or an item that is neither a sequence nor a path.
        SequenceFormatError: a file is missing or not a valid sequence.
    """
    if isinstance(items, HOISequence | str | os.PathLike):
        items = [items]
    if len(items) == 0:
        raise ViewerError("no sequences to show; pass at least one HOISequence or .npz path")
    seqs: list[HOISequence] = []
    stems: list[str | None] = []
    for item in items:
        if isinstance(item, HOISequence):
            item.validate()
            seqs.append(item)
            stems.append(None)
        elif isinstance(item, str | os.PathLike):
            path = Path(item)
            if path.is_dir():
                raise ViewerError(f"{str(path)!r} is a folder; pass the sequence .npz files in it")
            seqs.append(HOISequence.load(path))
            stems.append(path.stem)
        else:
            raise ViewerError(
                f"cannot show a {type(item).__name__}; pass HOISequence objects or .npz paths"
            )
    return seqs, stems


def _role_of(seq: HOISequence) -> str:
    role = seq.metadata.get("role")
    if role in ROLES:
        return str(role)
    # Samples written by hoisynth's generation pipeline record their sampler settings.
    if seq.metadata.get("generated") is True or "sampler" in seq.metadata:
        return "generated"
    return "sequence"


def _display_labels(
    roles: list[str], stems: list[str | None], given: list[str] | None
) -> list[str]:
    if given is not None:
        return list(given)
    counts = {r: roles.count(r) for r in ROLES}
    seen = dict.fromkeys(ROLES, 0)
    out = []
    for i, (role, stem) in enumerate(zip(roles, stems, strict=True)):
        seen[role] += 1
        if role == "sequence":
            out.append(stem or f"sequence {i + 1}")
            continue
        base = role.replace("_", " ")
        if counts[role] > 1:
            base = f"{base} {seen[role]}"
        out.append(f"{base} · {stem}" if stem else base)
    return out


# ---------------------------------------------------------------------------------- contacts


class _ContactGeometry:
    """Exact object mesh plus a coarse SDF grid, in the object frame, for contact tests."""

    def __init__(self, seq: HOISequence, threshold: float) -> None:
        from hoisynth.geometry.mesh import ObjectMesh
        from hoisynth.geometry.sdf_grid import SDFGrid

        tm = seq.object_mesh_trimesh()
        try:
            mesh = ObjectMesh.from_trimesh(tm, name=seq.object_name)
        except MeshError:
            # A broken mesh still has distances; the sign falls back to the winding number.
            mesh = ObjectMesh(np.asarray(tm.vertices), np.asarray(tm.faces), name=seq.object_name)
        self.mesh = mesh
        self.threshold = threshold
        # Padding > threshold keeps every point within `threshold` of the surface inside the grid.
        self.grid = SDFGrid.from_mesh(
            mesh, resolution=_SDF_RESOLUTION, padding=2.0 * threshold + 0.005, dtype=torch.float64
        )
        # Trilinear interpolation of a 1-Lipschitz function errs by at most one cell diagonal.
        self.slack = math.sqrt(3.0) * float(self.grid.spacing)


def contact_flags(
    points_obj: np.ndarray, geometry: _ContactGeometry | HOISequence, threshold: float | None = None
) -> np.ndarray:
    """(...,) bool: points (..., 3) in the object frame within ``threshold`` of the object.

    The SDF grid rejects far points in one vectorised lookup (its error is bounded by a cell
    diagonal, so no contact is missed); the few points in the band get exact mesh distances.
    ``geometry`` is a sequence (its object is used) or a prepared contact geometry.
    """
    if isinstance(geometry, HOISequence):
        geometry = _ContactGeometry(
            geometry, CONTACT_THRESHOLD_M if threshold is None else threshold
        )
    thr = geometry.threshold if threshold is None else threshold
    pts = np.asarray(points_obj, dtype=np.float64)
    flat = pts.reshape(-1, 3)
    with torch.no_grad():
        coarse = geometry.grid.query(torch.from_numpy(flat)).numpy()
    flags = np.zeros(len(flat), dtype=bool)
    cand = np.flatnonzero(coarse < thr + geometry.slack)
    if cand.size:
        flags[cand] = geometry.mesh.signed_distance(flat[cand]) < thr
    return flags.reshape(pts.shape[:-1])


# ---------------------------------------------------------------------------------- payload


def _world_to_object(points: np.ndarray, rot: np.ndarray, transl: np.ndarray) -> np.ndarray:
    """(T, V, 3) world points -> object frame, ``R^T (p - t)`` per frame."""
    return np.einsum("tji,tvj->tvi", rot, points.astype(np.float64) - transl[:, None, :])


def _encode_sequence(
    seq: HOISequence,
    hand_model: HandModel,
    label: str,
    role: str,
    threshold: float,
    geometries: dict[str, _ContactGeometry],
) -> dict[str, Any]:
    rot = seq.object_rotations()  # (T, 3, 3) float64
    transl = seq.object_transl.astype(np.float64)
    tm = seq.object_mesh_trimesh()
    with torch.no_grad():
        outputs = seq.hand_outputs(hand_model)
    geometry = None
    if outputs:
        # Compared sequences usually share the object: build its SDF grid once.
        key = hashlib.sha1(
            np.ascontiguousarray(tm.vertices, np.float64).tobytes()
            + np.ascontiguousarray(tm.faces, np.int64).tobytes()
        ).hexdigest()
        if key not in geometries:
            geometries[key] = _ContactGeometry(seq, threshold)
        geometry = geometries[key]
    hands = []
    for side in SIDES:
        if side not in outputs:
            continue
        out = outputs[side]
        verts = out.vertices.detach().cpu().double().numpy()  # (T, V, 3) world
        flags = contact_flags(_world_to_object(verts, rot, transl), geometry)
        hands.append(
            {
                "side": side,
                "num_vertices": int(verts.shape[1]),
                "faces": _blob(out.faces.detach().cpu().numpy(), "<u4"),
                "vertices": _encode_vertices(verts),
                "contacts": {
                    "encoding": "bits-le",
                    "shape": [int(flags.shape[0]), int(flags.shape[1])],
                    "data": _blob(np.packbits(flags, axis=1, bitorder="little"), "|u1"),
                },
            }
        )
    return {
        "label": label,
        "role": role,
        "object_name": seq.object_name,
        "fps": float(seq.fps),
        "num_frames": seq.num_frames,
        "texts": seq.texts,
        "labels": seq.labels,
        "object": {
            "vertices": _blob(np.asarray(tm.vertices), "<f4"),
            "faces": _blob(np.asarray(tm.faces), "<u4"),
            "rotation": _blob(rot, "<f4"),
            "translation": _blob(transl, "<f4"),
        },
        "hands": hands,
        **_encode_scene(seq),
    }


def _encode_scene(seq: HOISequence) -> dict[str, Any]:
    mesh = scene_box_mesh((seq.metadata or {}).get("scene"))
    if mesh is None:
        return {}
    v, f, labels = mesh
    return {"scene": {"vertices": _blob(v, "<f4"), "faces": _blob(f, "<u4"), "labels": labels}}


def build_payload(
    seqs: SequenceInput | Sequence[SequenceInput],
    hand_model: HandModel | None = None,
    *,
    labels: Sequence[str] | None = None,
    roles: Sequence[str] | None = None,
    title: str | None = "hoisynth",
    layout: str = "side",
    contact_threshold: float = CONTACT_THRESHOLD_M,
) -> dict[str, Any]:
    """The viewer payload (a JSON-ready dict) for one or several sequences.

    Args:
        seqs: sequences or ``.npz`` paths, shown in this order (ground truth moved first when
            both ground truth and generated motions are given).
        hand_model: poses the hands; default: OpenHand for ``"openhand"`` sequences (MANO
            sequences need a ``MANOModel``).
        labels: one display label per sequence; default from the role and file name.
        roles: one of :data:`ROLES` per sequence; default ``metadata["role"]`` when it is one,
            ``"generated"`` when ``metadata["generated"]`` is True or ``metadata`` records a
            ``"sampler"`` (generation output), else ``"sequence"``.
        title: page title; None: "hoisynth · " and the objects' names.
        layout: ``"side"`` (one viewport per sequence) or ``"overlay"`` (all in one).
        contact_threshold: contact distance in metres (default 5 mm).

    Raises:
        ViewerError: bad arguments (no sequences, label/role count, unknown role or layout).
    """
    items = [seqs] if isinstance(seqs, HOISequence | str | os.PathLike) else list(seqs)
    sequences, stems = load_sequences(items)
    n = len(sequences)
    if layout not in LAYOUTS:
        raise ViewerError(f"unknown viewer layout {layout!r}; use one of {', '.join(LAYOUTS)}")
    if not (isinstance(contact_threshold, int | float) and 0 < contact_threshold < 0.1):
        raise ViewerError(
            f"contact_threshold={contact_threshold!r} m is not in (0, 0.1); use e.g. 0.005"
        )
    for name, given in (("labels", labels), ("roles", roles)):
        if given is not None and (isinstance(given, str) or len(given) != n):
            raise ViewerError(f"{name} must be a list with one entry per sequence ({n}); fix it")
    role_list = list(roles) if roles is not None else [_role_of(s) for s in sequences]
    for role in role_list:
        if role not in ROLES:
            raise ViewerError(f"unknown sequence role {role!r}; use one of {', '.join(ROLES)}")
    label_list = _display_labels(role_list, stems, list(labels) if labels is not None else None)
    order = list(range(n))
    if "ground_truth" in role_list and "generated" in role_list:
        order.sort(key=lambda i: role_list[i] != "ground_truth")

    models: dict[str, HandModel] = {}
    geometries: dict[str, _ContactGeometry] = {}
    encoded = []
    for i in order:
        seq = sequences[i]
        if hand_model is not None:
            model = hand_model
        else:
            if seq.hand_model not in models:
                models[seq.hand_model] = default_hand_model(seq.hand_model)
            model = models[seq.hand_model]
        encoded.append(
            _encode_sequence(
                seq, model, label_list[i], role_list[i], float(contact_threshold), geometries
            )
        )
    if title is None:
        names = dict.fromkeys(s["object_name"] for s in encoded)
        title = "hoisynth · " + ", ".join(names)
    return {
        "format": PAYLOAD_FORMAT,
        "version": PAYLOAD_VERSION,
        "title": str(title),
        "layout": layout,
        "contact_threshold_m": float(contact_threshold),
        "sequences": encoded,
    }


def payload_to_json(payload: dict[str, Any]) -> str:
    """Compact JSON safe to embed in an HTML ``<script>`` element (``<`` is escaped)."""
    text = json.dumps(payload, separators=(",", ":"), ensure_ascii=False, allow_nan=False)
    # Escaping '<' makes '</script>' and '<!--' in texts harmless; U+2028/9 break old JS parsers.
    return text.replace("<", "\\u003c").replace("\u2028", "\\u2028").replace("\u2029", "\\u2029")


# ---------------------------------------------------------------------------------- decoding


@dataclass
class DecodedSequence:
    """Arrays of one payload sequence, decoded (the tests' view of what the page draws).

    Attributes:
        label, role, fps, num_frames, texts, labels: as in the payload.
        hand_vertices: side -> (T, V, 3) float32 world vertices (metres).
        hand_faces: side -> (F, 3) int64.
        contacts: side -> (T, V) bool.
        object_vertices: (V, 3) float32, object frame; object_faces (F, 3) int64.
        object_rotation: (T, 3, 3) float32; object_translation (T, 3) float32.
        scene_vertices, scene_faces: the scene's parts but the table (world frame), or None.
    """

    label: str
    role: str
    fps: float
    num_frames: int
    texts: dict[str, list[str]]
    labels: dict[str, Any]
    object_vertices: np.ndarray
    object_faces: np.ndarray
    object_rotation: np.ndarray
    object_translation: np.ndarray
    hand_vertices: dict[str, np.ndarray] = field(default_factory=dict)
    hand_faces: dict[str, np.ndarray] = field(default_factory=dict)
    contacts: dict[str, np.ndarray] = field(default_factory=dict)
    scene_vertices: np.ndarray | None = None
    scene_faces: np.ndarray | None = None


def decode_payload(payload: dict[str, Any] | str) -> list[DecodedSequence]:
    """Inverse of :func:`build_payload` (accepts the dict or its JSON text)."""
    if isinstance(payload, str):
        try:
            payload = json.loads(payload)
        except json.JSONDecodeError as exc:
            raise ViewerError(f"viewer payload is not JSON ({exc.msg}); rebuild it") from None
    if not isinstance(payload, dict) or payload.get("format") != PAYLOAD_FORMAT:
        raise ViewerError("not a hoisynth viewer payload; build one with build_payload")
    if payload.get("version") != PAYLOAD_VERSION:
        raise ViewerError(
            f"viewer payload version {payload.get('version')!r} is not {PAYLOAD_VERSION}; rebuild"
        )
    out = []
    for s in payload["sequences"]:
        obj = s["object"]
        dec = DecodedSequence(
            label=s["label"],
            role=s["role"],
            fps=s["fps"],
            num_frames=s["num_frames"],
            texts=s["texts"],
            labels=s["labels"],
            object_vertices=_unblob(obj["vertices"]),
            object_faces=_unblob(obj["faces"]).astype(np.int64),
            object_rotation=_unblob(obj["rotation"]),
            object_translation=_unblob(obj["translation"]),
        )
        for hand in s["hands"]:
            side = hand["side"]
            dec.hand_vertices[side] = _decode_vertices(hand["vertices"])
            dec.hand_faces[side] = _unblob(hand["faces"]).astype(np.int64)
            t, nv = hand["contacts"]["shape"]
            bits = _unblob(hand["contacts"]["data"])
            dec.contacts[side] = np.unpackbits(bits, axis=1, bitorder="little")[:, :nv].astype(bool)
        if "scene" in s:
            dec.scene_vertices = _unblob(s["scene"]["vertices"])
            dec.scene_faces = _unblob(s["scene"]["faces"]).astype(np.int64)
        out.append(dec)
    return out
