"""MANO, read from the official ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` without chumpy.

The official files are Python-2 pickles holding numpy arrays, a ``scipy.sparse`` joint regressor
and a chumpy ``Ch`` object for ``shapedirs``. chumpy does not import on Python 3.11, and a pickle
can run arbitrary code, so :class:`_RestrictedUnpickler` resolves only numpy's array
reconstruction helpers, maps scipy sparse matrices and every ``chumpy.*`` class to inert
stand-ins that just keep their pickled state, and refuses everything else.

MANO's mesh is open at the wrist; :func:`close_boundary_loops` fans each boundary loop to a new
centre vertex so downstream code (signed distances, volumes, contacts) gets a watertight mesh.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse
import torch

from hoisynth._pickle import ARRAY_GLOBALS, ArrayUnpickler
from hoisynth.errors import HoisynthError, MissingAssetError
from hoisynth.hands.model_data import (
    MANO_PARENTS,
    MANO_TIP_VERTEX_IDS,
    NUM_POSE_PARAMS,
    NUM_SKELETON_JOINTS,
    HandModelData,
    Side,
)
from hoisynth.hands.parametric import ParametricHand

MANO_DIR_ENV = "HOISYNTH_MANO_DIR"
MANO_URL = "https://mano.is.tue.mpg.de"
MANO_FILES: dict[str, str] = {"right": "MANO_RIGHT.pkl", "left": "MANO_LEFT.pkl"}
_FIX_HINT = (
    f"download MANO from {MANO_URL} (free registration) and pass --mano-dir or set {MANO_DIR_ENV}"
)


class AssetFormatError(HoisynthError):
    """A licensed asset file exists but is unusable (corrupt, truncated, unsafe, wrong format)."""


# --------------------------------------------------------------------------------- unpickling
class _StateHolder:
    """Inert object that only remembers the state a pickle gives it."""

    def __new__(cls, *args: Any, **kwargs: Any) -> _StateHolder:
        obj = object.__new__(cls)
        obj.state = {}
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        # Objects with __slots__ pickle as (dict_state, slot_state).
        if isinstance(state, tuple) and len(state) == 2:
            merged: dict[str, Any] = {}
            for part in state:
                if isinstance(part, dict):
                    merged.update(part)
            state = merged
        self.state = state if isinstance(state, dict) else {"state": state}


class _ChumpyStandIn(_StateHolder):
    """Stand-in for any chumpy class; a ``Ch`` keeps its value in state key ``'x'``."""

    def to_array(self, key: str) -> np.ndarray:
        if "x" not in self.state:
            raise AssetFormatError(
                f"MANO entry {key!r} is a chumpy object without an array value (state keys "
                f"{sorted(self.state)}); re-download the official MANO files from {MANO_URL}"
            )
        value = self.state["x"]
        return value.to_array(key) if isinstance(value, _ChumpyStandIn) else np.asarray(value)


class _SparseStandIn(_StateHolder):
    """Stand-in for a scipy sparse matrix; rebuilt from its raw arrays by :meth:`to_array`."""

    fmt = "csc"

    def to_array(self, key: str) -> np.ndarray:
        s = self.state
        shape = s.get("_shape", s.get("shape"))
        try:
            if self.fmt == "coo":
                mat = scipy.sparse.coo_matrix((s["data"], (s["row"], s["col"])), shape=shape)
            else:
                build = scipy.sparse.csc_matrix if self.fmt == "csc" else scipy.sparse.csr_matrix
                mat = build((s["data"], s["indices"], s["indptr"]), shape=shape)
            return np.asarray(mat.toarray())
        except (KeyError, TypeError, ValueError) as exc:
            raise AssetFormatError(
                f"MANO entry {key!r} is a broken sparse matrix ({exc}); re-download from {MANO_URL}"
            ) from None


_SPARSE_CLASSES: dict[str, type[_SparseStandIn]] = {
    f"{fmt}_{kind}": type(f"{fmt}_{kind}", (_SparseStandIn,), {"fmt": fmt})
    for fmt in ("csc", "csr", "coo")
    for kind in ("matrix", "array")
}


def _safe_reconstructor(cls: type, base: type, state: Any) -> Any:
    """``copyreg._reconstructor`` limited to our inert stand-ins (protocol-0/1 pickles)."""
    if not (isinstance(cls, type) and issubclass(cls, _StateHolder)) or base is not object:
        raise pickle.UnpicklingError(f"refusing to reconstruct {cls!r} from {base!r}")
    return cls.__new__(cls)


def _latin1_encode(text: str, encoding: str = "latin1", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as used by protocol-2 pickles for bytes, restricted to latin-1."""
    if encoding.lower().replace("_", "-") not in ("latin1", "latin-1", "iso-8859-1"):
        raise pickle.UnpicklingError(f"refusing _codecs.encode with encoding {encoding!r}")
    return text.encode("latin-1", errors)


def _allowed_globals() -> dict[tuple[str, str], Any]:
    """The array globals plus what MANO's protocol-0/2 pickles of chumpy objects need."""
    allowed = dict(ARRAY_GLOBALS)
    for mod in ("copy_reg", "copyreg"):
        allowed[(mod, "_reconstructor")] = _safe_reconstructor
    for mod in ("__builtin__", "builtins"):
        # Plain containers only; chumpy objects keep some bookkeeping in sets.
        for name, obj in (("object", object), ("set", set), ("frozenset", frozenset)):
            allowed[(mod, name)] = obj
    allowed[("_codecs", "encode")] = _latin1_encode
    return allowed


_ALLOWED_GLOBALS = _allowed_globals()


class _RestrictedUnpickler(ArrayUnpickler):
    """Unpickler that resolves only numpy arrays, sparse matrices and chumpy stand-ins."""

    allowed = _ALLOWED_GLOBALS

    def find_class(self, module: str, name: str) -> Any:
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyStandIn
        if module == "scipy.sparse" or module.startswith("scipy.sparse."):
            if name in _SPARSE_CLASSES:
                return _SPARSE_CLASSES[name]
        return super().find_class(module, name)


def read_mano_pickle(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a MANO pickle safely; chumpy and sparse values come back as numpy arrays.

    Raises:
        MissingAssetError: the file does not exist.
        AssetFormatError: the file is truncated, corrupt, not a dict, or references code.
    """
    p = Path(path)
    if not p.is_file():
        raise MissingAssetError(f"MANO file {p.name} not found in {p.parent}; {_FIX_HINT}")
    try:
        with p.open("rb") as handle:
            raw = _RestrictedUnpickler(handle, encoding="latin1").load()
    except pickle.UnpicklingError as exc:
        msg = str(exc)
        what = "unsafe content" if msg.startswith("refusing") else "a corrupt pickle"
        raise AssetFormatError(
            f"MANO file {p} has {what} ({msg}); re-download the official files from {MANO_URL}"
        ) from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError) as exc:
        raise AssetFormatError(
            f"MANO file {p} is truncated or corrupt ({type(exc).__name__}: {exc}); "
            f"re-download the official files from {MANO_URL}"
        ) from None
    if not isinstance(raw, dict):
        raise AssetFormatError(
            f"MANO file {p} holds a {type(raw).__name__}, not a dict of arrays; "
            f"re-download the official files from {MANO_URL}"
        )
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if isinstance(value, (_ChumpyStandIn, _SparseStandIn)):
            value = value.to_array(str(key))
        elif isinstance(value, _StateHolder):  # pragma: no cover - defensive
            raise AssetFormatError(f"MANO entry {key!r} has an unexpected type in {p}")
        out[str(key)] = value
    return out


# --------------------------------------------------------------------------------- conversion
_REQUIRED = (
    "v_template",
    "f",
    "J_regressor",
    "weights",
    "posedirs",
    "shapedirs",
    "kintree_table",
    "hands_components",
    "hands_mean",
)


def _parents_from_kintree(kintree: np.ndarray, source: str) -> np.ndarray:
    """(2, 16) MANO kintree table (row 0 parent ids, row 1 joint ids) -> (16,) parent indices."""
    if kintree.shape != (2, NUM_SKELETON_JOINTS):
        raise AssetFormatError(
            f"MANO kintree_table in {source} has shape {kintree.shape}, expected (2, 16)"
        )
    col_of = {int(j): i for i, j in enumerate(kintree[1])}
    parents = [-1] + [col_of.get(int(p), -2) for p in kintree[0, 1:]]
    if tuple(parents) != MANO_PARENTS:
        raise AssetFormatError(
            f"MANO kintree_table in {source} gives parents {parents}, expected {list(MANO_PARENTS)}"
        )
    return np.asarray(parents, dtype=np.int64)


def mano_data_from_dict(raw: dict[str, Any], side: Side, source: str = "<dict>") -> HandModelData:
    """Convert the entries of a MANO pickle into open-wrist :class:`HandModelData`."""
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise AssetFormatError(
            f"MANO file {source} lacks entries {missing}; re-download the official files "
            f"from {MANO_URL}"
        )
    style = raw.get("bs_style", "lbs")
    if style != "lbs":
        raise AssetFormatError(f"MANO file {source} uses blend style {style!r}, expected 'lbs'")

    def arr(key: str, dtype: type = np.float64) -> np.ndarray:
        value = raw[key]
        if scipy.sparse.issparse(value):
            value = value.toarray()
        try:
            return np.asarray(value, dtype=dtype)
        except (TypeError, ValueError) as exc:
            raise AssetFormatError(
                f"MANO entry {key!r} in {source} is not numeric ({exc})"
            ) from None

    v_template = arr("v_template")
    num_verts = v_template.shape[0]
    posedirs = arr("posedirs")
    if posedirs.ndim == 2:  # some exports flatten (V * 3, 135)
        posedirs = posedirs.reshape(num_verts, 3, -1)
    data = HandModelData(
        side=side,
        v_template=v_template,
        faces=arr("f", np.int64),
        j_regressor=arr("J_regressor"),
        skin_weights=arr("weights"),
        shapedirs=arr("shapedirs"),
        posedirs=posedirs,
        parents=_parents_from_kintree(arr("kintree_table", np.int64), source),
        pca_components=arr("hands_components"),
        pca_mean=arr("hands_mean").reshape(-1),
        tip_vertex_ids=np.asarray(MANO_TIP_VERTEX_IDS, dtype=np.int64),
        name="mano",
        extra={"source": source},
    )
    try:
        data.validate()
    except ValueError as exc:
        raise AssetFormatError(f"MANO file {source}: {exc}; re-download from {MANO_URL}") from None
    if data.pca_mean.shape != (NUM_POSE_PARAMS,):  # pragma: no cover - validate covers it
        raise AssetFormatError(f"MANO hands_mean in {source} has the wrong shape")
    if data.faces.min() < 0 or data.faces.max() >= num_verts:
        raise AssetFormatError(f"MANO faces in {source} index outside the {num_verts} vertices")
    if data.tip_vertex_ids.max() >= num_verts:
        raise AssetFormatError(f"MANO mesh in {source} has only {num_verts} vertices, need 778")
    return data


# --------------------------------------------------------------------------------- wrist hole
def boundary_loops(faces: np.ndarray) -> list[list[tuple[int, int]]]:
    """Directed boundary edges of a triangle mesh grouped into closed loops.

    Each edge ``(a, b)`` is oriented as in the one face that uses it; following them visits a
    loop. Raises AssetFormatError for non-manifold boundaries (a vertex with two outgoing edges).
    """
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse.reshape(-1)] == 1]
    nxt: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in nxt:
            raise AssetFormatError(f"mesh boundary is not manifold at vertex {a}")
        nxt[a] = b
    loops: list[list[tuple[int, int]]] = []
    seen: set[int] = set()
    for start in nxt:
        if start in seen:
            continue
        loop: list[tuple[int, int]] = []
        a = start
        while a not in seen:
            seen.add(a)
            if a not in nxt:
                raise AssetFormatError(f"mesh boundary is not a closed loop at vertex {a}")
            loop.append((a, nxt[a]))
            a = nxt[a]
        if a != start:
            raise AssetFormatError(f"mesh boundary loops cross at vertex {a}")
        loops.append(loop)
    return loops


def close_boundary_loops(data: HandModelData) -> HandModelData:
    """Fan every boundary loop (MANO: the wrist) to a new centre vertex; return closed data.

    The centre vertex is the mean of its loop in every per-vertex array (template, shape and
    pose blend shapes, skinning weights), so it moves with the rim under any pose or shape. It has
    a zero joint-regressor column, so joints are unchanged. Each boundary edge ``a -> b`` gets the
    triangle ``(b, a, centre)``, which traverses the shared edge opposite to its face and keeps
    the winding consistent.
    """
    loops = boundary_loops(data.faces)
    if not loops:
        return data
    v_t, shd, psd, w = [data.v_template], [data.shapedirs], [data.posedirs], [data.skin_weights]
    new_faces = [data.faces]
    next_id = data.num_vertices
    for loop in loops:
        ids = np.array([a for a, _ in loop])
        v_t.append(data.v_template[ids].mean(0, keepdims=True))
        shd.append(data.shapedirs[ids].mean(0, keepdims=True))
        psd.append(data.posedirs[ids].mean(0, keepdims=True))
        w.append(data.skin_weights[ids].mean(0, keepdims=True))
        new_faces.append(np.array([(b, a, next_id) for a, b in loop], dtype=np.int64))
        next_id += 1
    extra = dict(data.extra)
    extra["closed_loops"] = str(len(loops))
    extra["closing_vertices"] = ",".join(str(i) for i in range(data.num_vertices, next_id))
    closed = dataclasses.replace(
        data,
        v_template=np.concatenate(v_t),
        faces=np.concatenate(new_faces).astype(np.int64),
        j_regressor=np.concatenate(
            [data.j_regressor, np.zeros((NUM_SKELETON_JOINTS, len(loops)))], axis=1
        ),
        skin_weights=np.concatenate(w),
        shapedirs=np.concatenate(shd),
        posedirs=np.concatenate(psd),
        extra=extra,
    )
    closed.validate()
    return closed


def load_mano_side(path: str | os.PathLike[str], side: Side) -> HandModelData:
    """Read one official MANO pickle into watertight :class:`HandModelData`."""
    return close_boundary_loops(mano_data_from_dict(read_mano_pickle(path), side, str(path)))


def fix_left_shapedirs(right: HandModelData, left: HandModelData) -> HandModelData:
    """Negate the x component of the left shape blend shapes when the file copied the right's.

    The official ``MANO_LEFT.pkl`` ships the right hand's ``shapedirs`` unchanged, so positive
    betas would push the left hand's vertices the wrong way along x. Mirrored blend shapes have
    the opposite x sign, which is what this restores; a left file that already differs is kept.
    """
    rx, lx = right.shapedirs[:, 0], left.shapedirs[:, 0]
    if rx.shape != lx.shape:
        return left
    scale = float(np.abs(rx).mean()) + 1e-12
    if float(np.abs(rx - lx).mean()) > 1e-3 * scale:
        return left
    shapedirs = left.shapedirs.copy()
    shapedirs[:, 0] *= -1.0
    extra = dict(left.extra)
    extra["shapedirs_x_fixed"] = "true"
    return dataclasses.replace(left, shapedirs=shapedirs, extra=extra)


def find_mano_files(mano_dir: str | os.PathLike[str] | None = None) -> dict[str, Path]:
    """Locate ``MANO_RIGHT.pkl`` and ``MANO_LEFT.pkl``.

    Looks in ``mano_dir`` (or ``$HOISYNTH_MANO_DIR``) and in its ``models/`` subfolder, which is
    where the official ``mano_v1_2`` download keeps them.
    """
    given = mano_dir if mano_dir is not None else os.environ.get(MANO_DIR_ENV)
    if not given:
        raise MissingAssetError(f"no MANO directory given; {_FIX_HINT}")
    root = Path(given).expanduser()
    found: dict[str, Path] = {}
    for side, fname in MANO_FILES.items():
        for folder in (root, root / "models"):
            if (folder / fname).is_file():
                found[side] = folder / fname
                break
        else:
            raise MissingAssetError(f"MANO file {fname} not found in {root}; {_FIX_HINT}")
    return found


class MANOModel(ParametricHand):
    """The MANO hand (both sides) with a watertight wrist; see :class:`ParametricHand`."""

    def __init__(
        self,
        right: HandModelData,
        left: HandModelData | None = None,
        *,
        use_pca: bool = False,
        num_pca_comps: int = 24,
        flat_hand_mean: bool = False,
        name: str = "mano",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__(
            right,
            left,
            use_pca=use_pca,
            num_pca_comps=num_pca_comps,
            flat_hand_mean=flat_hand_mean,
            name=name,
            dtype=dtype,
        )

    @classmethod
    def from_dir(cls, mano_dir: str | os.PathLike[str] | None = None, **opts: Any) -> MANOModel:
        """Load both sides from ``mano_dir`` (default ``$HOISYNTH_MANO_DIR``).

        Args:
            mano_dir: folder holding ``MANO_RIGHT.pkl`` and ``MANO_LEFT.pkl`` (or ``models/``
                with them).
            **opts: ``use_pca``, ``num_pca_comps``, ``flat_hand_mean``, ``dtype`` as for
                :class:`ParametricHand`.
        """
        files = find_mano_files(mano_dir)
        right = load_mano_side(files["right"], "right")
        left = fix_left_shapedirs(right, load_mano_side(files["left"], "left"))
        return cls(right, left, **opts)
