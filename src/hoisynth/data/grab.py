"""GRAB preprocessing: raw GRAB ``.npz`` recordings -> :class:`HOISequence` files (DiffH2O style).

GRAB (https://grab.is.tue.mpg.de, licensed: users download it themselves) stores one recording
per file, ``grab/s<N>/<object>_<intent>[_<k>][_Retake].npz`` at 120 fps, next to ``tools/``
(object, table and per-subject meshes). Facts this reader relies on, from the GRAB release:

- Each array in the npz is 0-d; the nested parts (``rhand``, ``lhand``, ``object``, ``table``,
  ``body``, ``contact``) are pickled dicts inside 0-d object arrays. Pickles can run code, so they
  are read here with an unpickler that only rebuilds numpy arrays (:func:`read_grab_npz`);
  ``np.load(allow_pickle=True)`` is never called.
- Hands: ``{"params": {"global_orient" (T,3), "hand_pose" (T,24) PCA, "transl" (T,3),
  "fullpose" (T,45)}, "vtemp": "tools/subject_meshes/<gender>/s<N>_rhand.ply"}``. GRAB poses MANO
  with ``flat_hand_mean=True`` and 24 PCA components, and with the subject's hand template in place
  of betas. ``fullpose`` is used when present, else the PCA coefficients are decoded with the MANO
  model's components (no mean pose added).
- Objects and the table: ``{"params": {"global_orient", "transl"}, "object_mesh" | "table_mesh":
  "tools/object_meshes/contact_meshes/<name>.ply"}`` in metres. GRAB's object model computes
  ``v_world = v @ R(global_orient) + transl``, i.e. it applies the *transposed* rotation, so the
  object orientation here is ``-global_orient``.
- The world is z-up (the floor at z = 0, the table top roughly 0.7-1 m high).

Conversion to hoisynth's frame (metres, z-up, table top at z = 0, person at -y facing +y):

1. Hand shape: per-subject templates are projected on the model's shape space (least-squares
   betas); the hand translation is corrected so the wrist joint stays exactly where GRAB has it.
   The fit's RMS error goes to ``metadata["hand_shape"]``. Without a template the mean shape is
   used and ``metadata["warnings"]`` says so.
2. World frame: a rotation about z turns the subject to face +y (from the SMPL-X body's
   orientation at frame 0: SMPL-X bodies face their +z axis), then a translation puts the table
   top (highest table vertex at frame 0; else the object's lowest point) at z = 0 and the
   object's starting position at x = y = 0. The transform is recorded in
   ``metadata["world_transform"]``.

DiffH2O preprocessing (:func:`prepare_grab`): downsample (20 or 30 fps), grasp frame with
DiffH2O's heuristic (:func:`~hoisynth.data.boundary.diffh2o_grasp_boundary`) on the downsampled
sequence, active hands from contact, a left/right mirrored copy of every sequence (x -> -x of
hands and object, object mesh included; DiffH2O's ``M`` ids), texts from DiffH2O's annotation
files, the unseen-object and unseen-subject splits, ``index.json`` and ``splits.json``.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import zipfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from hoisynth._io import atomic_write_text
from hoisynth._pickle import ArrayUnpickler
from hoisynth.data.boundary import contact_counts, diffh2o_grasp_boundary
from hoisynth.data.grab_annotations import (
    GRAB_ACTION_NAMES,
    UNSEEN_TEST_OBJECTS,
    GrabAnnotations,
    SequenceTexts,
    parse_sequence_name,
    read_csv_texts,
)
from hoisynth.data.index import DatasetIndex, IndexRecord
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import AnnotationError, HoisynthError, MissingAssetError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M, CONTACT_MIN_VERTICES, STILL_SPEED_M_S
from hoisynth.hands.mirror import mirror_axis_angle_np, mirror_pose
from hoisynth.hands.model_data import NUM_POSE_PARAMS
from hoisynth.hands.parametric import ParametricHand

__all__ = [
    "GRAB_URL",
    "GrabConfigError",
    "GrabFormatError",
    "GrabLayout",
    "PrepareResult",
    "detect_interaction",
    "find_grab_layout",
    "fit_betas_to_template",
    "grab_sequence_name",
    "list_grab_sequences",
    "load_grab_sequence",
    "mirror_sequence",
    "prepare_grab",
    "read_grab_npz",
]

GRAB_URL = "https://grab.is.tue.mpg.de"
GRAB_FPS = 120.0
#: GRAB hand keys -> hoisynth sides.
HAND_KEYS: dict[str, str] = {"rhand": "right", "lhand": "left"}
#: Top-level keys every GRAB sequence must have (``table``, ``body``, ``contact`` are optional).
REQUIRED_KEYS: tuple[str, ...] = (
    "sbj_id",
    "obj_name",
    "motion_intent",
    "framerate",
    "n_frames",
    "rhand",
    "lhand",
    "object",
)
#: MANO's vertex count: GRAB's hand templates have MANO's open topology.
MANO_NUM_VERTS = 778
#: Fit residual (RMS, metres) above which the hand-template fit is flagged in the metadata.
SHAPE_FIT_WARN_M = 0.002
#: A hand is "active" if it touches the object in at least this share of interaction frames.
ACTIVE_FRACTION = 0.1
#: SMPL-X bodies face +z in their own frame.
_BODY_FORWARD = np.array([0.0, 0.0, 1.0])
_MIRROR = np.array([-1.0, 1.0, 1.0])
_GRAB_HINT = f"download GRAB from {GRAB_URL} (free registration)"


class GrabFormatError(HoisynthError):
    """A GRAB file is unreadable, unsafe, or lacks a key or has a wrong shape."""


class GrabConfigError(HoisynthError):
    """A GRAB preprocessing argument (folder, fps, split name) is invalid."""


# ============================================================================ safe npz reading
def _fmt_err(path: Path, problem: str, fix: str = "re-download it") -> GrabFormatError:
    return GrabFormatError(" ".join(f"GRAB file {path}: {problem}; {fix}".split()))


def _read_header(fp: Any, path: Path, key: str) -> tuple[tuple[int, ...], np.dtype]:
    """Read a ``.npy`` magic string and header; return ``(shape, dtype)``."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = fmt.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, _, dtype = fmt.read_array_header_2_0(fp)
        else:
            raise ValueError(f"unsupported npy version {version}")
    except ValueError as exc:
        raise _fmt_err(path, f"array {key!r} is not a valid .npy ({exc})") from None
    return tuple(shape), dtype


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, path: Path, key: str) -> np.ndarray:
    """One ``.npy`` member; object arrays go through :class:`hoisynth._pickle.ArrayUnpickler`."""
    with zf.open(info) as fp:
        shape, dtype = _read_header(fp, path, key)
        if dtype.hasobject:
            # What follows the header of an object array is a pickle of the whole array.
            try:
                value = ArrayUnpickler(fp, encoding="latin1").load()
            except pickle.UnpicklingError as exc:
                raise _fmt_err(
                    path, f"array {key!r} holds unsafe or corrupt pickled data ({exc})"
                ) from None
            except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
                raise _fmt_err(
                    path, f"array {key!r} is truncated or corrupt ({type(exc).__name__})"
                ) from None
            if not isinstance(value, np.ndarray) or value.shape != shape:
                raise _fmt_err(path, f"array {key!r} does not unpickle to a {shape} array")
            return value
    with zf.open(info) as fp:
        try:
            return np.lib.format.read_array(fp, allow_pickle=False)
        except ValueError as exc:
            raise _fmt_err(path, f"array {key!r} is corrupt ({exc})") from None


def _plain(value: Any, path: Path, key: str) -> Any:
    """Check that a GRAB value is made of dicts, numeric/str arrays, str and numbers only."""
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise _fmt_err(path, f"{key} has a non-string key {k!r}")
            out[k] = _plain(v, path, f"{key}.{k}")
        return out
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            if value.ndim == 0:
                return _plain(value.item(), path, key)
            raise _fmt_err(path, f"{key} is an object array of shape {value.shape}")
        if value.dtype.kind not in "biufUS":
            raise _fmt_err(path, f"{key} has unsupported dtype {value.dtype}")
        return value
    if isinstance(value, np.generic):
        if value.dtype.hasobject:
            raise _fmt_err(path, f"{key} is an object scalar")
        return value
    if value is None or isinstance(value, str | bytes | bool | int | float):
        return value
    if isinstance(value, list | tuple):
        return [_plain(v, path, f"{key}[{i}]") for i, v in enumerate(value)]
    raise _fmt_err(path, f"{key} holds a {type(value).__name__}, not arrays")


def read_grab_npz(
    path: str | os.PathLike[str], grab_dir: str | os.PathLike[str] | None = None
) -> dict[str, Any]:
    """Read a raw GRAB sequence file into nested dicts of numpy arrays, without unsafe pickles.

    Args:
        path: a ``.npz`` file.
        grab_dir: if given, ``path`` must lie inside this folder (the user's GRAB download): the
            pickled parts of GRAB files are only ever read from there.

    Returns:
        top-level key -> value: 0-d object arrays are unwrapped (``.item()``) into dicts, strings
        or numbers; other arrays are returned as they are (0-d string arrays become ``str``).

    Raises:
        GrabFormatError: not a zip of ``.npy`` arrays, a pickled global other than numpy's array
            helpers, or values that are not dicts/arrays/strings/numbers.
    """
    p = Path(path)
    if p.suffix != ".npz" or not p.is_file():
        raise _fmt_err(p, "is not an existing .npz file", "pass a GRAB sequence file s<N>/*.npz")
    if grab_dir is not None:
        root = Path(grab_dir).resolve()
        if not p.resolve().is_relative_to(root):
            raise _fmt_err(p, f"is outside the GRAB folder {root}", "keep GRAB files there")
    try:
        zf = zipfile.ZipFile(p)
    except (zipfile.BadZipFile, OSError) as exc:
        raise _fmt_err(p, f"is not a readable npz archive ({exc})") from None
    out: dict[str, Any] = {}
    with zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                raise _fmt_err(p, f"contains {info.filename!r}, not a .npy array")
            key = info.filename[:-4]
            arr = _read_member(zf, info, p, key)
            value = _plain(arr, p, key)
            if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "US":
                value = str(value.item() if value.dtype.kind == "U" else value.item().decode())
            out[key] = value
    return out


# ============================================================================ layout and names
@dataclass(frozen=True)
class GrabLayout:
    """Where a GRAB download keeps things.

    Attributes:
        seq_dir: the folder holding ``s1/ ... s10/`` (GRAB's ``grab/``).
        roots: folders against which GRAB's relative mesh paths (``tools/...``) are resolved,
            in order (the parent of ``seq_dir`` first).
    """

    seq_dir: Path
    roots: tuple[Path, ...]


def _subject_dirs(folder: Path) -> list[Path]:
    return sorted(
        (d for d in folder.glob("s*") if d.is_dir() and re.fullmatch(r"s\d+", d.name)),
        key=lambda d: int(d.name[1:]),
    )


def find_grab_layout(grab_dir: str | os.PathLike[str]) -> GrabLayout:
    """Locate the subject folders: ``grab_dir/s<N>/`` or ``grab_dir/grab/s<N>/``.

    Raises:
        MissingAssetError: the folder does not exist or has no ``s<N>/`` folders.
    """
    root = Path(grab_dir).expanduser()
    if not root.is_dir():
        raise MissingAssetError(
            f"GRAB folder {str(root)!r} does not exist; {_GRAB_HINT} and pass the folder "
            "holding grab/ and tools/ as --grab-dir"
        )
    if _subject_dirs(root):
        return GrabLayout(root, (root.parent, root))
    if (root / "grab").is_dir() and _subject_dirs(root / "grab"):
        return GrabLayout(root / "grab", (root, root / "grab"))
    raise MissingAssetError(
        f"GRAB folder {str(root)!r} has no s<N>/ subject folders (nor grab/s<N>/); "
        f"{_GRAB_HINT} and unzip the subject archives there"
    )


def list_grab_sequences(grab_dir: str | os.PathLike[str]) -> list[Path]:
    """All ``s<N>/*.npz`` files, by subject number then name.

    Raises:
        MissingAssetError: no folder, no subject folders, or no sequence files in them.
    """
    layout = find_grab_layout(grab_dir)
    files = [f for d in _subject_dirs(layout.seq_dir) for f in sorted(d.glob("*.npz"))]
    if not files:
        raise MissingAssetError(
            f"GRAB folder {str(layout.seq_dir)!r} has s<N>/ folders but no .npz sequences; "
            f"{_GRAB_HINT} and unzip the subject archives there"
        )
    return files


def grab_sequence_name(npz_path: str | os.PathLike[str]) -> str:
    """DiffH2O's name of a GRAB file: ``s1/mug_lift.npz`` -> ``s1_mug_pick_all``.

    Raises:
        GrabFormatError: the file is not named ``s<N>/<object>_<intent>[_<k>][_Retake].npz``.
    """
    p = Path(npz_path)
    to_diffh2o = {grab: ours for ours, grab in GRAB_ACTION_NAMES.items()}
    try:
        parsed = parse_sequence_name(f"{p.parent.name}_{p.stem}")
    except AnnotationError:
        raise _fmt_err(
            p, "is not named s<N>/<object>_<intent>[_<k>].npz", "keep GRAB's file names"
        ) from None
    if not re.fullmatch(r"s\d+", p.parent.name):
        raise _fmt_err(p, "is not inside a subject folder s<N>/", "keep GRAB's folder layout")
    action = to_diffh2o.get(parsed.action, parsed.action)
    parts = [f"s{parsed.subject}", parsed.object, action]
    if parsed.take is not None:
        parts.append(str(parsed.take))
    if parsed.retake:
        parts.append("Retake")
    return "_".join(parts)


def _resolve(rel: str, layout: GrabLayout) -> Path | None:
    for root in layout.roots:
        candidate = root / rel
        if candidate.is_file():
            return candidate
    return None


# ============================================================================ field access
def _get(data: dict[str, Any], dotted: str, path: Path) -> Any:
    value: Any = data
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            raise _fmt_err(path, f"lacks key {dotted!r}", "re-download this GRAB sequence")
        value = value[part]
    return value


def _array(data: dict[str, Any], dotted: str, path: Path, width: int | None, t: int) -> np.ndarray:
    """A finite (t, width) float64 array (``width`` None: any width)."""
    value = _get(data, dotted, path)
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiu":
        raise _fmt_err(path, f"{dotted!r} is a {type(value).__name__}, not a numeric array")
    if value.ndim != 2 or value.shape[0] != t or (width is not None and value.shape[1] != width):
        shown = f"({t}, {width if width is not None else 'K'})"
        raise _fmt_err(path, f"{dotted!r} has shape {value.shape}, expected {shown}")
    out = value.astype(np.float64)
    if not np.isfinite(out).all():
        raise _fmt_err(path, f"{dotted!r} contains NaN or inf")
    return out


def _text(data: dict[str, Any], dotted: str, path: Path) -> str:
    value = _get(data, dotted, path)
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "US":
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if not isinstance(value, str):
        raise _fmt_err(path, f"{dotted!r} is a {type(value).__name__}, expected a string")
    return value


def _number(data: dict[str, Any], key: str, path: Path) -> float:
    value = _get(data, key, path)
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "fiu":
        value = value.item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _fmt_err(path, f"{key!r} is {value!r}, expected a number")
    return float(value)


def _load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:
        raise GrabFormatError(
            f"cannot read mesh {path} ({type(exc).__name__}); re-download GRAB's tools/"
        ) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0:
        raise GrabFormatError(f"mesh {path} has no vertices; re-download GRAB's tools/")
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


# ============================================================================ hands
def _require_parametric(mano: Any) -> ParametricHand:
    if not isinstance(mano, ParametricHand):
        raise GrabConfigError(
            f"GRAB needs a MANO model (hoisynth.hands.mano.MANOModel), got {type(mano).__name__}; "
            "build one with MANOModel.from_dir(mano_dir)"
        )
    if mano.use_pca:
        raise GrabConfigError(
            "the MANO model was built with use_pca=True; build it with use_pca=False (the "
            "default): GRAB sequences store full 45-D poses"
        )
    return mano


def fit_betas_to_template(
    mano: ParametricHand, side: str, template: np.ndarray
) -> tuple[np.ndarray, float]:
    """Least-squares shape coefficients reproducing a subject's rest hand template.

    Args:
        mano: the hand model (its first 778 vertices must be MANO's).
        side: ``"right"`` or ``"left"``.
        template: (778, 3) rest vertices in metres (a GRAB ``s<N>_rhand.ply``).

    Returns:
        ``(betas (S,), rms)``: ``v_template + shapedirs @ betas`` is closest to ``template``;
        ``rms`` is the per-vertex RMS distance left over, in metres.
    """
    data = mano.model_data(side)  # type: ignore[arg-type]
    n = template.shape[0]
    base = data.v_template[:n]
    dirs = data.shapedirs[:n].reshape(n * 3, -1)
    betas, *_ = np.linalg.lstsq(dirs, (template - base).reshape(-1), rcond=None)
    fit = base + (dirs @ betas).reshape(n, 3)
    rms = float(np.sqrt(((fit - template) ** 2).sum(1).mean()))
    return betas, rms


def _rest_wrist(mano: ParametricHand, side: str, betas: np.ndarray | None) -> np.ndarray:
    """(3,) float64 rest wrist joint of the model shaped by ``betas`` (None: mean shape)."""
    data = mano.model_data(side)  # type: ignore[arg-type]
    verts = data.v_template
    if betas is not None and betas.size:
        verts = verts + data.shapedirs[:, :, : betas.size] @ betas
    return data.j_regressor[0] @ verts


@dataclass
class _RawHand:
    global_orient: np.ndarray  # (T, 3), GRAB world
    full_pose: np.ndarray  # (T, 45)
    transl: np.ndarray  # (T, 3), for the fitted shape
    betas: np.ndarray  # (S,)
    shape_info: dict[str, Any]


def _read_hand(
    data: dict[str, Any], key: str, t: int, mano: ParametricHand, layout: GrabLayout, path: Path
) -> _RawHand:
    side = HAND_KEYS[key]
    go = _array(data, f"{key}.params.global_orient", path, 3, t)
    transl = _array(data, f"{key}.params.transl", path, 3, t)
    params = _get(data, f"{key}.params", path)
    if "fullpose" in params:
        full = _array(data, f"{key}.params.fullpose", path, NUM_POSE_PARAMS, t)
        pose_source = "fullpose"
    else:
        coeffs = _array(data, f"{key}.params.hand_pose", path, None, t)
        k = coeffs.shape[1]
        n_comps = data.get("n_comps")
        if not 1 <= k <= NUM_POSE_PARAMS or (n_comps is not None and int(n_comps) != k):
            raise _fmt_err(path, f"'{key}.params.hand_pose' has {k} PCA coefficients")
        comps = mano.model_data(side).pca_components[:k]  # type: ignore[arg-type]
        full = coeffs @ comps  # flat_hand_mean=True: no mean pose added
        pose_source = f"hand_pose ({k} PCA components, flat hand mean)"

    info: dict[str, Any] = {"pose_source": pose_source}
    betas = np.zeros(mano.num_betas)
    template = None
    vtemp = _get(data, key, path).get("vtemp")
    if vtemp is not None:
        rel = _text(data, f"{key}.vtemp", path)
        found = _resolve(rel, layout)
        info["template"] = rel
        if found is None:
            info["warning"] = f"hand template {rel} not found: mean MANO shape used"
        else:
            verts, _ = _load_mesh(found)
            if verts.shape != (MANO_NUM_VERTS, 3):
                info["warning"] = (
                    f"hand template {rel} has {verts.shape[0]} vertices, not "
                    f"{MANO_NUM_VERTS}: mean MANO shape used"
                )
            else:
                template = verts
    else:
        info["warning"] = f"no {key}.vtemp in the file: mean MANO shape used"
    if template is not None:
        betas, rms = fit_betas_to_template(mano, side, template)
        info["fit_rms_m"] = rms
        info["method"] = "template projected on the shape space (least squares)"
        if rms > SHAPE_FIT_WARN_M:
            info["warning"] = f"hand template fit leaves {rms * 1000:.1f} mm RMS error"
        # GRAB's wrist is J0(template) + transl: keep it exactly with the fitted shape.
        subj_wrist = mano.model_data(side).j_regressor[0, :MANO_NUM_VERTS] @ template  # type: ignore[arg-type]
        transl = transl + subj_wrist - _rest_wrist(mano, side, betas)
    else:
        info["method"] = "mean shape (zero betas)"
    return _RawHand(go, full, transl, betas, info)


# ============================================================================ world frame
def _world_transform(
    data: dict[str, Any],
    obj_world0: np.ndarray,
    layout: GrabLayout,
    path: Path,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Rotation Q (3, 3) about z and offset o (3,) taking GRAB's world to hoisynth's."""
    info: dict[str, Any] = {}
    yaw = 0.0
    body = data.get("body")
    go = body.get("params", {}).get("global_orient") if isinstance(body, dict) else None
    if isinstance(go, np.ndarray) and go.ndim == 2 and go.shape[1] == 3 and len(go):
        forward = Rotation.from_rotvec(go[0].astype(np.float64)).apply(_BODY_FORWARD)
        if np.linalg.norm(forward[:2]) > 0.3:
            yaw = math.pi / 2 - math.atan2(forward[1], forward[0])
            info["yaw_source"] = "SMPL-X body orientation at frame 0 (subject faces +y)"
        else:
            info["yaw_source"] = "none: body not upright at frame 0, GRAB's yaw kept"
    else:
        info["yaw_source"] = "none: no body.params.global_orient, GRAB's yaw kept"
    yaw = math.remainder(yaw, 2 * math.pi)
    q = Rotation.from_rotvec([0.0, 0.0, yaw]).as_matrix()

    table_top = None
    table = data.get("table")
    if isinstance(table, dict) and "table_mesh" in table:
        found = _resolve(_text(data, "table.table_mesh", path), layout)
        tp = table.get("params", {})
        t_go, t_tr = tp.get("global_orient"), tp.get("transl")
        if found is not None and isinstance(t_go, np.ndarray) and isinstance(t_tr, np.ndarray):
            verts, _ = _load_mesh(found)
            # GRAB's object model: v @ R + t (the transposed rotation).
            rot = Rotation.from_rotvec(t_go[0].astype(np.float64)).as_matrix()
            table_top = float((verts @ rot + t_tr[0]).max(0)[2])
            info["z_source"] = "table top (highest table vertex at frame 0)"
    if table_top is None:
        table_top = float(obj_world0[:, 2].min())
        info["z_source"] = "object's lowest point at frame 0 (no table mesh)"
    start = (obj_world0.min(0) + obj_world0.max(0)) / 2 @ q.T
    offset = np.array([-start[0], -start[1], -table_top])
    info.update(yaw_rad=yaw, offset_m=offset.tolist())
    info["rule"] = "x_ours = Rz(yaw) @ x_grab + offset"
    return q, offset, info


def _rotate_track(
    q: np.ndarray, offset: np.ndarray, go: np.ndarray, transl: np.ndarray, wrist: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``x -> q x + offset`` to a hand posed about its rest ``wrist`` joint."""
    rot = Rotation.from_matrix(q) * Rotation.from_rotvec(go)
    new_t = (wrist + transl) @ q.T + offset - wrist
    return rot.as_rotvec(), new_t


# ============================================================================ loading
def _load_annotations(
    annotations: str | os.PathLike[str] | GrabAnnotations | None,
) -> _TextSource:
    if isinstance(annotations, _TextSource):
        return annotations
    return _TextSource.load(annotations)


def load_grab_sequence(
    npz_path: str | os.PathLike[str],
    grab_root: str | os.PathLike[str],
    mano: ParametricHand,
    annotations: str | os.PathLike[str] | GrabAnnotations | None = None,
) -> HOISequence:
    """Read one raw GRAB sequence as a 120 fps :class:`HOISequence` in hoisynth's world frame.

    Args:
        npz_path: ``.../s<N>/<object>_<intent>[_<k>].npz`` inside ``grab_root``.
        grab_root: the GRAB folder (holding ``grab/`` and ``tools/``) or its ``grab/`` folder.
        mano: a :class:`~hoisynth.hands.mano.MANOModel` (``use_pca=False``; any
            ``flat_hand_mean``): its PCA basis decodes ``hand_pose``, its shape space fits the
            subject templates.
        annotations: DiffH2O's annotation folder, its csv, or a loaded
            :class:`GrabAnnotations`; None leaves the texts empty.

    Returns:
        The sequence: ``fps`` = GRAB's framerate, both hands present (``hand_pose`` (T, 45)
        applied axis-angle, betas fitted), object mesh embedded (object frame, metres), labels
        ``action`` (DiffH2O's name: ``pick_all`` for GRAB's ``lift``), ``sequence``, ``subject``,
        ``object_family``, ``intent``; metadata with the source file and frame transform.

    Raises:
        MissingAssetError: the GRAB folder or the object mesh is missing.
        GrabFormatError: a key is missing, an array has the wrong shape, or the file is unsafe.
    """
    mano = _require_parametric(mano)
    layout = find_grab_layout(grab_root)
    path = Path(npz_path)
    data = read_grab_npz(path, layout.seq_dir)
    for key in REQUIRED_KEYS:
        _get(data, key, path)
    name = grab_sequence_name(path)
    parsed = parse_sequence_name(name)
    fps = _number(data, "framerate", path)
    if fps <= 0:
        raise _fmt_err(path, f"'framerate' is {fps}")
    raw_t = _get(data, "object.params.transl", path)
    t_frames = raw_t.shape[0] if isinstance(raw_t, np.ndarray) and raw_t.ndim == 2 else -1
    t = _array(data, "object.params.transl", path, 3, max(t_frames, 0))
    n_frames = int(_number(data, "n_frames", path))
    if n_frames != t_frames or t_frames < 2:
        raise _fmt_err(path, f"'n_frames' is {n_frames} but object.params.transl has {t_frames}")
    obj_go = _array(data, "object.params.global_orient", path, 3, t_frames)
    obj_rel = _text(data, "object.object_mesh", path)
    obj_file = _resolve(obj_rel, layout)
    if obj_file is None:
        raise MissingAssetError(
            f"object mesh {obj_rel} (used by {path.parent.name}/{path.name}) not found under "
            f"{' or '.join(str(r) for r in layout.roots)}; unzip GRAB's tools/object_meshes "
            f"next to grab/ ({GRAB_URL})"
        )
    obj_v, obj_f = _load_mesh(obj_file)

    # GRAB's object model applies R^T: v_world = v @ R(go) + t, so the orientation is -go.
    obj_rot = Rotation.from_rotvec(-obj_go)
    obj_world0 = obj_rot[0].apply(obj_v) + t[0]
    q, offset, frame_info = _world_transform(data, obj_world0, layout, path)
    obj_orient = (Rotation.from_matrix(q) * obj_rot).as_rotvec()
    obj_transl = t @ q.T + offset

    hands: dict[str, HandTrack] = {}
    shape_info: dict[str, Any] = {}
    warnings_list: list[str] = []
    for key, side in HAND_KEYS.items():
        raw = _read_hand(data, key, t_frames, mano, layout, path)
        wrist = _rest_wrist(mano, side, raw.betas)
        go, tr = _rotate_track(q, offset, raw.global_orient, raw.transl, wrist)
        hands[side] = HandTrack(
            global_orient=go,
            hand_pose=raw.full_pose,
            transl=tr,
            betas=raw.betas,
        )
        shape_info[side] = raw.shape_info
        if "warning" in raw.shape_info:
            warnings_list.append(f"{side} hand: {raw.shape_info['warning']}")

    subject = _text(data, "sbj_id", path)
    seq = HOISequence(
        fps=fps,
        object_name=_text(data, "obj_name", path),
        object_transl=obj_transl,
        object_orient=obj_orient,
        hands=hands,
        hand_model="mano",
        object_vertices=obj_v,
        object_faces=obj_f,
        labels={
            "action": parsed.action,
            "sequence": name,
            "subject": subject,
            "object_family": parsed.object,
            "intent": _text(data, "motion_intent", path),
            "mirrored": False,
        },
        metadata={
            "source": "GRAB",
            "source_path": f"{path.parent.name}/{path.name}",
            "framerate": fps,
            "object_mesh": obj_rel,
            "gender": _text(data, "gender", path) if "gender" in data else None,
            "hand_shape": shape_info,
            "world_transform": frame_info,
            "warnings": warnings_list,
        },
    )
    if annotations is not None:
        source = _load_annotations(annotations)
        ident, texts = source.texts_for(name, mirrored=False)
        seq.texts = texts
        seq.metadata["annotation_id"] = ident
    seq.validate()
    return seq


# ============================================================================ mirroring
def _swap_sides(text: str) -> str:
    return re.sub(r"\b(left|right)\b", lambda m: "right" if m.group(1) == "left" else "left", text)


def mirror_sequence(
    seq: HOISequence, mano: ParametricHand, texts: dict[str, list[str]] | None = None
) -> HOISequence:
    """The left/right mirror image of a sequence across the plane x = 0 (DiffH2O's mirroring).

    The object mesh, its trajectory and both hands are reflected (``x -> -x``); the right hand's
    track becomes the left hand's and vice versa (:func:`~hoisynth.hands.mirror.mirror_pose`,
    with ``mano``'s rest wrists so posed meshes are exact mirror images when the two MANO sides
    mirror each other). Betas move with their hand.

    Args:
        seq: the sequence (``hand_model == "mano"``).
        mano: the MANO model (``use_pca=False``).
        texts: texts of the mirrored copy (DiffH2O's ``M`` ids); None swaps the words "left"
            and "right" in the original's texts.

    Returns:
        A new sequence; labels get ``mirrored`` toggled and ``active_hands`` swapped.
    """
    mano = _require_parametric(mano)
    hands: dict[str, HandTrack] = {}
    for side, track in seq.hands.items():
        other = "left" if side == "right" else "right"
        if not track.present:
            hands[other] = HandTrack.absent(seq.num_frames, track.betas.size)
            continue
        dtype = mano.dtype
        go = torch.as_tensor(track.global_orient, dtype=dtype)
        full = torch.as_tensor(track.hand_pose, dtype=dtype)
        betas = torch.as_tensor(track.betas, dtype=dtype) if track.betas.size else None
        m_go, m_hp, m_tr = mirror_pose(
            go,
            mano.encode_hand_pose(full, side),  # type: ignore[arg-type]
            torch.as_tensor(track.transl, dtype=dtype),
            model=mano,
            betas=betas,
            from_side=side,
        )
        hands[other] = HandTrack(
            global_orient=m_go.detach().cpu().numpy(),
            hand_pose=mano.decode_hand_pose(m_hp, other).detach().cpu().numpy(),  # type: ignore[arg-type]
            transl=m_tr.detach().cpu().numpy(),  # type: ignore[union-attr]
            betas=track.betas.copy(),
            scale=track.scale,
        )
    labels = dict(seq.labels)
    labels["mirrored"] = not bool(labels.get("mirrored", False))
    swap = {"right": "left", "left": "right", "both": "both"}
    if "active_hands" in labels:
        labels["active_hands"] = swap[labels["active_hands"]]
    if texts is None:
        texts = {lv: [_swap_sides(s) for s in phr] for lv, phr in seq.texts.items()}
    mesh = seq.object_mesh_trimesh()
    out = HOISequence(
        fps=seq.fps,
        object_name=seq.object_name,
        object_transl=seq.object_transl * _MIRROR,
        object_orient=mirror_axis_angle_np(seq.object_orient.astype(np.float64)),
        hands=hands,
        hand_model=seq.hand_model,
        object_vertices=np.asarray(mesh.vertices) * _MIRROR,
        # A reflection flips orientation: re-wind so normals still point outwards.
        object_faces=np.asarray(mesh.faces)[:, [0, 2, 1]],
        texts={lv: list(v) for lv, v in texts.items()},
        labels=labels,
        metadata={**json.loads(json.dumps(seq.metadata)), "mirrored": labels["mirrored"]},
    )
    out.validate()
    return out


# ============================================================================ grasp detection
def _object_distance_fn(seq: HOISequence) -> Callable[[np.ndarray, int], np.ndarray]:
    """``fn(points (N, 3) world, frame) -> (N,)`` signed distance to the object's surface."""
    from hoisynth.geometry.mesh import ObjectMesh

    mesh = seq.object_mesh_trimesh()
    # Raw GRAB meshes need not be watertight; ObjectMesh's winding number copes with that.
    obj = ObjectMesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), name=seq.object_name)
    rots = seq.object_rotations()
    transl = seq.object_transl.astype(np.float64)

    def dist(points: np.ndarray, frame: int) -> np.ndarray:
        local = (np.asarray(points, np.float64) - transl[frame]) @ rots[frame]  # R^T (p - t)
        return obj.signed_distance(local)

    return dist


def detect_interaction(
    seq: HOISequence,
    mano: ParametricHand,
    contact_threshold: float = CONTACT_DISTANCE_M,
    min_contact_vertices: int = CONTACT_MIN_VERTICES,
) -> tuple[int | None, str, dict[str, Any]]:
    """Grasp frame (DiffH2O's heuristic) and active hands of a sequence.

    The grasp frame is :func:`~hoisynth.data.boundary.diffh2o_grasp_boundary` with the exact
    distance to the object's surface. A hand is active when it has at least
    ``min_contact_vertices`` vertices within ``contact_threshold`` of the object in at least
    :data:`ACTIVE_FRACTION` of the frames from the grasp frame on (all frames if none).

    Returns:
        ``(grasp_frame or None, active_hands, info)``; ``info`` has per-hand contact fractions.
    """
    mano = _require_parametric(mano)
    outs = seq.hand_outputs(mano)
    sides = [s for s in ("right", "left") if s in outs]
    hands = [outs[s].vertices.detach().cpu().numpy().astype(np.float64) for s in sides]
    dist = _object_distance_fn(seq)
    grasp = diffh2o_grasp_boundary(
        seq.object_transl,
        seq.fps,
        hands,
        dist,
        contact_threshold=contact_threshold,
        min_contact_vertices=min_contact_vertices,
    )
    start = 0 if grasp is None else grasp
    frames = list(range(start, seq.num_frames))
    counts = contact_counts(hands, dist, contact_threshold, frames=frames)[frames]
    touching = (counts >= min_contact_vertices).mean(0)
    fractions = {s: float(f) for s, f in zip(sides, touching, strict=True)}
    active = [s for s in sides if fractions[s] >= ACTIVE_FRACTION]
    if not active:
        active = [sides[int(np.argmax(touching))]]
    active_hands = "both" if len(active) == 2 else active[0]
    mm = contact_threshold * 1000
    rule = f"DiffH2O ({STILL_SPEED_M_S:g} m/s, {min_contact_vertices} vertices, {mm:g} mm)"
    info = {"contact_fraction": fractions, "grasp_rule": rule}
    return grasp, active_hands, info


# ============================================================================ texts and splits
class _TextSource:
    """Texts and split membership of DiffH2O names, from the annotation folder or csv alone."""

    def __init__(self, ann: GrabAnnotations | None, csv_texts: dict[str, str], origin: str):
        self.ann = ann
        self.csv_texts = csv_texts
        self.origin = origin
        self._split_ids: dict[tuple[str, str], set[str]] = {}
        if ann is not None:
            for name in ("objects", "subjects"):
                for part in ("train", "test"):
                    self._split_ids[(name, part)] = set(ann.split(name, part))

    @classmethod
    def load(cls, annotations: str | os.PathLike[str] | GrabAnnotations | None) -> _TextSource:
        if annotations is None:
            return cls(None, {}, "none")
        if isinstance(annotations, GrabAnnotations):
            return cls(annotations, annotations.csv_texts, "annotation folder")
        path = Path(annotations).expanduser()
        if path.is_file():
            folder = path.parent
            if all((folder / f).is_file() for f in ("file_names.txt", "text_annotations.zip")):
                ann = GrabAnnotations.load(folder)
                return cls(ann, ann.csv_texts, "annotation folder")
            return cls(None, read_csv_texts(path), "csv only")
        if path.is_dir():
            ann = GrabAnnotations.load(path)
            return cls(ann, ann.csv_texts, "annotation folder")
        raise MissingAssetError(
            f"GRAB annotations {str(path)!r} do not exist; pass DiffH2O's dataset/ folder or "
            "its grab_annotations.csv as --annotations"
        )

    def record(self, name: str, mirrored: bool) -> SequenceTexts | None:
        if self.ann is None:
            return None
        try:
            return self.ann.by_sequence(name, mirrored=mirrored)
        except AnnotationError:
            return None

    def texts_for(self, name: str, mirrored: bool) -> tuple[str | None, dict[str, list[str]]]:
        """``(DiffH2O id or None, level -> captions)`` of a sequence or its mirrored copy."""
        rec = self.record(name, mirrored)
        if rec is not None:
            detailed = list(rec.detailed)
            base = None if mirrored else self.record(name, False)
            csv_text = base.csv_text if base is not None else None
            # The csv holds the revised human description of unmirrored sequences.
            if csv_text and rec.description in detailed and csv_text not in detailed:
                detailed[detailed.index(rec.description)] = csv_text
            return rec.id, {
                "simple": list(rec.simple),
                "detailed": detailed,
                "grasp": list(rec.grasp),
            }
        text = self.csv_texts.get(name)
        detailed = [] if text is None else [_swap_sides(text) if mirrored else text]
        return None, {"simple": [], "detailed": detailed, "grasp": []}

    def in_test(self, split: str, ident: str | None, name: str) -> bool:
        """Whether a (mirrored) id / name is in the test part of an unseen split."""
        if ident is not None and self._split_ids:
            test = self._split_ids[(split, "test")]
            train = self._split_ids[(split, "train")]
            if ident in test or ident in train:
                return ident in test
        parsed = parse_sequence_name(name)
        if split == "objects":
            return parsed.object in UNSEEN_TEST_OBJECTS
        return parsed.subject == 10  # the IMoS unseen-subject split holds out subject 10


# ============================================================================ prepare
SPLIT_NAMES: tuple[str, ...] = ("objects", "subjects")


@dataclass
class PrepareResult:
    """What :func:`prepare_grab` did.

    Attributes:
        out_dir: the output folder.
        written: files written by this run.
        skipped: files that already existed and were kept.
        index: the dataset index written to ``index.json`` (one record per file; ``split``
            is the part in the first chosen split, ``"objects"`` by default).
        splits: split -> part -> file names, as in ``splits.json``.
        warnings: per-sequence warnings (templates missing, no grasp frame found, ...).
    """

    out_dir: Path
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    index: DatasetIndex | None = None
    splits: dict[str, dict[str, list[str]]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _file_labels(path: Path) -> tuple[dict[str, Any], int]:
    """Labels and frame count of a written HOISequence (reads only two of its entries)."""
    with np.load(path, allow_pickle=False) as npz:
        return json.loads(str(npz["labels"])), int(npz["object_transl"].shape[0])


def _check_prepare_args(fps: float, splits: Iterable[str]) -> tuple[float, tuple[str, ...]]:
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps <= GRAB_FPS:
        raise GrabConfigError(
            f"fps={fps!r} is not a frame rate in (0, {GRAB_FPS:g}]; use 30 or 20 like DiffH2O"
        )
    chosen = tuple(splits)
    bad = [s for s in chosen if s not in SPLIT_NAMES]
    if bad:
        raise GrabConfigError(f"unknown split {bad[0]!r}; use 'objects' and/or 'subjects'")
    return float(fps), chosen


def prepare_grab(
    grab_dir: str | os.PathLike[str],
    mano_dir: str | os.PathLike[str] | None,
    annotations: str | os.PathLike[str] | GrabAnnotations | None,
    out_dir: str | os.PathLike[str],
    fps: float = 30,
    mirror: bool = True,
    splits: Sequence[str] = SPLIT_NAMES,
    progress: bool = True,
) -> PrepareResult:
    """Convert a GRAB download into DiffH2O-style :class:`HOISequence` files.

    For every ``s<N>/*.npz``: load (:func:`load_grab_sequence`), downsample to ``fps``, detect
    the grasp frame and active hands (:func:`detect_interaction`), attach texts, write
    ``<id>.npz``; with ``mirror`` also the mirrored copy ``M<id>.npz`` (grasp frame kept, hands
    swapped, texts of the ``M`` id). ``<id>`` is DiffH2O's id from ``file_names.txt`` when the
    sequence is annotated, else its DiffH2O-style name (``s1_mug_drink_1`` / ``..._m``).
    Existing output files are kept (re-running resumes); all writes are atomic.

    Also written: ``index.json`` (a :class:`~hoisynth.data.index.DatasetIndex`: per file its
    split, object, action, active hands, frames, grasp frame, sequence, subject, mirrored and
    its part in each split; ``hand_model`` "mano") and ``splits.json`` (split ->
    ``train``/``test`` -> file names) for DiffH2O's unseen-object and the IMoS unseen-subject
    splits. The index's ``split`` is the part in the first of ``splits``.

    Args:
        grab_dir: GRAB folder (with ``grab/`` and ``tools/``) or its ``grab/`` folder.
        mano_dir: folder with ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (None: ``$HOISYNTH_MANO_DIR``).
        annotations: DiffH2O's ``dataset/`` folder, its ``grab_annotations.csv``, a loaded
            :class:`GrabAnnotations`, or None (no texts; splits by rule).
        out_dir: output folder (created).
        fps: target frame rate (DiffH2O: 30 or 20).
        mirror: also write mirrored copies.
        splits: which of ``"objects"``, ``"subjects"`` to write.
        progress: show a progress bar.

    Raises:
        MissingAssetError: GRAB, MANO, an object mesh or the annotations are missing.
        GrabFormatError: a GRAB file is malformed. GrabConfigError: bad ``fps`` or split.
    """
    from tqdm import tqdm

    from hoisynth import hands
    from hoisynth.hands.mano import MANOModel

    fps, chosen = _check_prepare_args(fps, splits)
    layout = find_grab_layout(grab_dir)
    files = list_grab_sequences(grab_dir)
    out = Path(out_dir).expanduser()
    if out.exists() and not out.is_dir():
        raise GrabConfigError(f"output path {str(out)!r} is a file; pass a folder for --out")
    out.mkdir(parents=True, exist_ok=True)
    texts = _TextSource.load(annotations)
    mano: MANOModel | None = None  # loaded lazily: a fully done run needs no MANO
    result = PrepareResult(out_dir=out)
    entries: list[tuple[str, str, bool]] = []  # (id, name, mirrored)

    for path in tqdm(files, desc="GRAB", unit="seq", disable=not progress):
        name = grab_sequence_name(path)
        variants = [False, True] if mirror else [False]
        ids = {}
        for m in variants:
            ident, _ = texts.texts_for(name, m)
            ids[m] = ident if ident is not None else name + ("_m" if m else "")
        targets = {m: out / f"{ids[m]}.npz" for m in variants}
        for m in variants:
            entries.append((ids[m], name, m))
        if all(t.is_file() for t in targets.values()):
            result.skipped += [t.name for t in targets.values()]
            continue
        if mano is None:
            mano = hands.create("mano", mano_dir, flat_hand_mean=True)  # type: ignore[assignment]
        seq = load_grab_sequence(path, layout.seq_dir, mano).downsample(fps)
        grasp, active, info = detect_interaction(seq, mano)
        seq.labels["active_hands"] = active
        if grasp is None:
            seq.labels.pop("grasp_frame", None)
            seq.metadata["warnings"].append("no grasp frame: never lifted while touched")
        else:
            seq.labels["grasp_frame"] = int(grasp)
        seq.metadata["interaction"] = info
        result.warnings += [f"{name}: {w}" for w in seq.metadata["warnings"]]
        for m in variants:
            ident, level_texts = texts.texts_for(name, m)
            item = seq if not m else mirror_sequence(seq, mano, level_texts)
            item.texts = level_texts
            item.metadata["annotation_id"] = ident
            item.metadata["text_source"] = texts.origin
            if not targets[m].is_file():
                item.save(targets[m])
                result.written.append(targets[m].name)
            else:
                result.skipped.append(targets[m].name)

    parts_of: dict[str, dict[str, str]] = {ident: {} for ident, _, _ in entries}
    for split in chosen:
        parts: dict[str, list[str]] = {"train": [], "test": []}
        for ident, name, _ in entries:
            part = "test" if texts.in_test(split, ident, name) else "train"
            parts[part].append(f"{ident}.npz")
            parts_of[ident][split] = part
        result.splits[split] = parts
    scheme = chosen[0] if chosen else "none"
    records = []
    for ident, name, m in entries:
        file = f"{ident}.npz"
        labels, frames = _file_labels(out / file)
        parsed = parse_sequence_name(name)
        records.append(
            IndexRecord(
                file=file,
                split=parts_of[ident].get(scheme, "train"),
                object=parsed.object,
                action=parsed.action,
                active_hands=labels.get("active_hands"),
                frames=frames,
                grasp_frame=labels.get("grasp_frame"),
                extra={
                    "id": ident,
                    "sequence": name,
                    "subject": f"s{parsed.subject}",
                    "mirrored": m,
                    "splits": parts_of[ident],
                },
            )
        )
    result.index = DatasetIndex(
        records,
        source="grab",
        hand_model="mano",
        fps=fps,
        split_scheme=scheme,
        info={"text_source": texts.origin, "mirror": bool(mirror)},
    )
    atomic_write_text(out / "splits.json", json.dumps(result.splits, indent=1) + "\n")
    result.index.write(out)  # last: a folder with an index is a finished dataset
    return result
