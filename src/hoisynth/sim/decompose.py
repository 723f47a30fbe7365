"""Convex decompositions of the built-in objects for collision (shipped, like the SDF grids).

MuJoCo collides a mesh geom through its convex hull, which fills a mug's handle hole, a torus's
hole or the gap under a toy train. For the built-in objects whose hull is noticeably larger than
the object (hull volume over mesh volume above :data:`NONCONVEX_RATIO`), hoisynth ships a convex
decomposition made with CoACD (Wei et al. 2022, MIT, ``pip install coacd``; only the maintainer
step :func:`write_decompositions` needs it): ``assets/convex/builtin_parts.npz`` holds, per object
``<name>/points`` (N, 3) float32 part vertices, ``<name>/parts`` (P,) int32 vertex counts per part,
and ``<name>/key`` the fingerprint of the mesh the parts were computed from.

:func:`collision_parts` returns the parts of a sequence's object when its name is a built-in one
and its vertices match the shipped mesh (to float32 rounding), else ``None``: the simulator then
falls back to the convex hull (user meshes, other seeds).
"""

from __future__ import annotations

import hashlib
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["NONCONVEX_RATIO", "PARTS_ASSET", "collision_parts", "write_decompositions"]

#: Objects whose convex hull volume exceeds the mesh volume by this factor get a decomposition.
NONCONVEX_RATIO = 1.15
PARTS_ASSET = Path(str(resources.files("hoisynth") / "assets" / "convex" / "builtin_parts.npz"))


def mesh_key(vertices: np.ndarray, faces: np.ndarray) -> str:
    """Fingerprint of a mesh rounded to float32 (what the parts were computed from)."""
    h = hashlib.sha256(np.ascontiguousarray(vertices, np.float32).tobytes())
    h.update(np.ascontiguousarray(faces, np.int64).tobytes())
    return h.hexdigest()[:16]


_CACHE: dict[str, object] = {}


def _archive(path: Path) -> dict[str, np.ndarray] | None:
    if str(path) not in _CACHE:
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as z:
            _CACHE[str(path)] = {k: z[k] for k in z.files}
    return _CACHE[str(path)]  # type: ignore[return-value]


def collision_parts(
    name: str | None, vertices: np.ndarray, faces: np.ndarray, path: Path = PARTS_ASSET
) -> list[np.ndarray] | None:
    """Convex parts (list of (n_i, 3) float64 vertex arrays, object frame) or None (use the hull)."""
    if not name:
        return None
    arrays = _archive(Path(path))
    if arrays is None or f"{name}/key" not in arrays:
        return None
    if str(arrays[f"{name}/key"]) != mesh_key(vertices, faces):
        return None
    points = arrays[f"{name}/points"].astype(np.float64)
    counts = arrays[f"{name}/parts"]
    return np.split(points, np.cumsum(counts)[:-1])


def decompose(vertices: np.ndarray, faces: np.ndarray, threshold: float = 0.05,
              max_parts: int = 24, seed: int = 0) -> list[np.ndarray]:  # fmt: skip
    """CoACD convex parts of a watertight mesh (needs ``pip install coacd``)."""
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    parts = coacd.run_coacd(
        mesh, threshold=threshold, max_convex_hull=max_parts, preprocess_resolution=40,
        resolution=1000, mcts_iterations=60, mcts_nodes=15, mcts_max_depth=2, seed=seed,
    )  # fmt: skip
    return [np.asarray(v, np.float64) for v, _f in parts]


def write_decompositions(names: list[str] | None = None, path: Path = PARTS_ASSET) -> list[str]:
    """Maintainer step: decompose the non-convex built-in objects and write :data:`PARTS_ASSET`.

    Returns the names decomposed. Objects already in the file with a matching key are kept.
    """
    import trimesh
    from tqdm import tqdm

    from hoisynth._io import atomic_save_npz
    from hoisynth.data.builtin_meshes import MESH_ASSET, load_builtin_mesh

    with np.load(MESH_ASSET, allow_pickle=False) as z:
        all_names = sorted({k.split("/")[0] for k in z.files})
    old = dict(_archive(Path(path)) or {})
    out: dict[str, np.ndarray] = {}
    done = []
    for name in tqdm(names or all_names, desc="convex decomposition"):
        mesh = load_builtin_mesh(name)
        tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        if tm.convex_hull.volume < NONCONVEX_RATIO * abs(tm.volume):
            continue
        key = mesh_key(mesh.vertices, mesh.faces)
        if str(old.get(f"{name}/key", "")) == key:
            for k in ("points", "parts", "key"):
                out[f"{name}/{k}"] = old[f"{name}/{k}"]
            continue
        parts = decompose(mesh.vertices, mesh.faces)
        out[f"{name}/points"] = np.concatenate(parts).astype(np.float32)
        out[f"{name}/parts"] = np.array([len(p) for p in parts], np.int32)
        out[f"{name}/key"] = np.array(key)
        done.append(name)
        atomic_save_npz(path, **{**{k: v for k, v in old.items()}, **out})
    for k, v in old.items():
        out.setdefault(k, v)
    atomic_save_npz(path, **out)
    _CACHE.pop(str(path), None)
    return done
