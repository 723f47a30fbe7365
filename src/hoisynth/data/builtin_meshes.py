"""The built-in objects as shipped arrays: meshes, SDF grids and BPS codes.

Generating from a built-in object's name needs its mesh, its BPS code (the network's object
condition) and its signed-distance grid (the contact refinement). Built from scratch these cost
~0.5 s of imports (trimesh and scipy for the procedural meshes of :mod:`hoisynth.data.objects`,
libigl for the distance queries) and ~0.1 s of queries, a third of the 2-second budget of
``hoisynth generate`` on a laptop. So the package ships, for the 81 built-in objects (seed 0):

- ``assets/objects/builtin_meshes.npz``: the validated vertex and face arrays (exact float64);
- ``assets/objects/builtin_encodings.npz``: each object's SDF grid (the refinement's default
  resolution and padding) and BPS code (the shipped model's basis), of the object as the
  pipeline places it (:func:`hoisynth.geometry.mesh.rest_on_table`), written by
  :func:`hoisynth.pipeline.builtin_assets.write_builtin_assets` (a maintainer step).

The shipped meshes *are* the built-in objects: :func:`hoisynth.data.objects.builtin_object`
returns them for seed 0, so the synthetic data, training and generation use the same arrays on
every install, whatever trimesh/manifold3d re-triangulate (only other seeds are built there).

Every encoding is stored with the key of what it was computed from (mesh fingerprint,
resolution and padding, or basis points), and is only used when the key matches: a changed mesh,
basis or setting silently falls back to computing. Tests check that the encodings equal computed
ones, and that rebuilding every object with the installed libraries gives the shipped meshes'
*geometry* (volume, bounding box, surface distance; not the triangulation), so a change of a
builder cannot leave them stale.

Regenerating the assets is a deliberate maintainer step,
:func:`hoisynth.pipeline.builtin_assets.write_builtin_assets`: after the refinement's grid
settings or the shipped model's basis changed it recomputes the encodings of the shipped
meshes; only after a builder changed does it rebuild the meshes (``rebuild_meshes=True``),
with the installed libraries, which changes their arrays (and fingerprints) even where the shapes
did not change; the shipped model was trained on the old ones.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoisynth.geometry.mesh import ObjectMesh

if TYPE_CHECKING:
    import torch

    from hoisynth.geometry.sdf_grid import SDFGrid

_ASSETS = Path(__file__).resolve().parent.parent / "assets" / "objects"
#: ``<name>/vertices`` (V, 3) float64 metres, ``<name>/faces`` (F, 3) int32.
MESH_ASSET = _ASSETS / "builtin_meshes.npz"
#: ``<name>/sdf_values`` (nx, ny, nz) float32, ``sdf_origin`` (3,), ``sdf_spacing`` (),
#: ``sdf_key``; ``<name>/bps_code`` (K,) float32, ``bps_key``.
ENCODING_ASSET = _ASSETS / "builtin_encodings.npz"


class _Archive:
    """Read-on-demand view of an ``.npz``: only the arrays asked for are decompressed (the
    encodings of all 81 objects would take ~0.1 s)."""

    def __init__(self, path: Path) -> None:
        self._data = np.load(path, allow_pickle=False)  # kept open: read on demand, cached
        self.keys = frozenset(self._data.files)
        self._cache: dict[str, np.ndarray] = {}

    def __contains__(self, key: str) -> bool:
        return key in self.keys

    def get(self, key: str) -> np.ndarray | None:
        return self[key] if key in self.keys else None

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._cache:
            self._cache[key] = self._data[key]
        return self._cache[key]


@functools.lru_cache(maxsize=4)
def _archive(path: Path) -> _Archive | None:
    return _Archive(path) if path.is_file() else None


def load_builtin_mesh(name: str, path: Path = MESH_ASSET) -> ObjectMesh | None:
    """The shipped mesh of the built-in object ``name`` (seed 0), or None when the asset does not
    hold it (an unknown name: :func:`hoisynth.data.objects.builtin_object` then builds it or
    raises the error that names the known objects)."""
    arrays = _archive(Path(path))
    if arrays is None or f"{name}/vertices" not in arrays:
        return None
    return ObjectMesh(arrays[f"{name}/vertices"], arrays[f"{name}/faces"], name=name)


# ---------------------------------------------------------------------------- encodings
def sdf_key(mesh: ObjectMesh, resolution: int, padding: float) -> str:
    """What an SDF grid depends on: the mesh arrays, the resolution and the padding."""
    from hoisynth.geometry.sdf_grid import _cache_key

    return _cache_key(mesh, resolution, padding)


def bps_key(mesh: ObjectMesh, basis: Any) -> str:
    """What a BPS code depends on: the mesh arrays and the basis points."""
    points = np.ascontiguousarray(basis.points, dtype=np.float64)
    text = f"bps-v1|{mesh.fingerprint}|{hashlib.sha256(points.tobytes()).hexdigest()}"
    return hashlib.sha256(text.encode()).hexdigest()


def shipped_sdf(
    mesh: ObjectMesh, resolution: int, padding: float, path: Path = ENCODING_ASSET
) -> SDFGrid | None:
    """The shipped SDF grid of ``mesh`` if it is a built-in object with these settings."""
    arrays = _archive(Path(path))
    stored = None if arrays is None else arrays.get(f"{mesh.name}/sdf_key")
    if stored is None or str(stored) != sdf_key(mesh, resolution, padding):
        return None
    from hoisynth.geometry.sdf_grid import SDFGrid

    return SDFGrid(
        # stored as from_mesh's float64 -> float32 cast: identical to a computed grid
        _float32_tensor(arrays[f"{mesh.name}/sdf_values"]),
        arrays[f"{mesh.name}/sdf_origin"],
        float(arrays[f"{mesh.name}/sdf_spacing"]),
        name=mesh.name,
    )


def shipped_bps_code(
    mesh: ObjectMesh, basis: Any, path: Path = ENCODING_ASSET
) -> np.ndarray | None:
    """The shipped (K,) BPS distance code of ``mesh`` for ``basis``, if there is one."""
    arrays = _archive(Path(path))
    stored = None if arrays is None else arrays.get(f"{mesh.name}/bps_key")
    if stored is None or str(stored) != bps_key(mesh, basis):
        return None
    return np.asarray(arrays[f"{mesh.name}/bps_code"])


def _float32_tensor(values: np.ndarray) -> torch.Tensor:
    import torch  # here: this module is imported before torch is needed

    return torch.from_numpy(np.array(values, dtype=np.float32))


# ---------------------------------------------------------------------------- writing
