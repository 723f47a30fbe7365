"""Writing the shipped encodings of the built-in objects (a maintainer's step).

The arrays are read by :mod:`hoisynth.data.builtin_meshes`; they are computed here, above the
pipeline, because they are the encodings *of the object as the pipeline places it*
(:func:`hoisynth.geometry.mesh.rest_on_table`) with the contact refinement's grid settings
(:func:`hoisynth.refine.grid_padding`) and the shipped model's BPS basis.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hoisynth._io import atomic_save_npz
from hoisynth.data.builtin_meshes import (
    ENCODING_ASSET,
    MESH_ASSET,
    _archive,
    bps_key,
    sdf_key,
)
from hoisynth.data.objects import _shipped_cached, builtin_object, list_builtin_objects
from hoisynth.geometry.mesh import ObjectMesh, rest_on_table
from hoisynth.pipeline.core import DEFAULT_MODEL_DIR
from hoisynth.refine import RefineConfig, grid_padding


def builtin_mesh_arrays() -> dict[str, np.ndarray]:
    """Build every built-in object (seed 0) with the installed libraries (not the shipped
    meshes) and return the arrays :data:`~hoisynth.data.builtin_meshes.MESH_ASSET` stores."""
    arrays: dict[str, np.ndarray] = {}
    for name in list_builtin_objects():
        mesh = builtin_object(name, procedural=True).to_object_mesh()
        arrays[f"{name}/vertices"] = np.asarray(mesh.vertices, dtype=np.float64)
        arrays[f"{name}/faces"] = np.asarray(mesh.faces, dtype=np.int32)
    return arrays


def builtin_encoding_arrays(
    meshes: dict[str, np.ndarray], basis: Any, resolution: int, padding: float
) -> dict[str, np.ndarray]:
    """SDF grids and BPS codes of the placed built-in objects (the :data:`~hoisynth.data.builtin_meshes.ENCODING_ASSET`
    arrays) from the mesh arrays of :func:`builtin_mesh_arrays`."""
    from hoisynth.geometry.sdf_grid import SDFGrid

    arrays: dict[str, np.ndarray] = {}
    names = sorted({key.split("/")[0] for key in meshes})
    for name in names:
        mesh = rest_on_table(
            ObjectMesh(meshes[f"{name}/vertices"], meshes[f"{name}/faces"], name=name)
        )
        grid = SDFGrid.from_mesh(mesh, resolution=resolution, padding=padding)
        arrays[f"{name}/sdf_values"] = grid.values.numpy().astype(np.float32)
        arrays[f"{name}/sdf_origin"] = grid.origin.double().numpy()
        arrays[f"{name}/sdf_spacing"] = np.float64(float(grid.spacing))
        arrays[f"{name}/sdf_key"] = np.array(sdf_key(mesh, resolution, padding))
        arrays[f"{name}/bps_code"] = np.asarray(basis.encode(mesh), dtype=np.float32)
        arrays[f"{name}/bps_key"] = np.array(bps_key(mesh, basis))
    return arrays


def write_builtin_assets(
    model: str | Path = "default", *, rebuild_meshes: bool = False
) -> tuple[Path, Path]:
    """Rewrite :data:`ENCODING_ASSET` (and, with ``rebuild_meshes``, :data:`MESH_ASSET`): a
    maintainer's step, see the module doc.

    - the refinement's grid settings or the shipped model's basis changed: the shipped meshes are
      kept and only the encodings are recomputed,
      ``python -c "from hoisynth.pipeline.builtin_assets import write_builtin_assets as w; w()"``;
    - a builder changed: ``w(rebuild_meshes=True)`` also rebuilds every mesh with the installed
      libraries. The new arrays become the built-in objects (seed 0) of every install; data
      generated and models trained before used the old ones.
    """
    from hoisynth.geometry.bps import BPSBasis

    root = DEFAULT_MODEL_DIR if str(model) == "default" else Path(model)
    basis = BPSBasis.load(root / "bps.npz")
    cfg = RefineConfig()
    shipped = _archive(MESH_ASSET)
    if rebuild_meshes or shipped is None:
        meshes = builtin_mesh_arrays()
    else:
        meshes = {key: np.array(shipped[key]) for key in sorted(shipped.keys)}
    encodings = builtin_encoding_arrays(meshes, basis, cfg.grid_resolution, grid_padding(cfg))
    MESH_ASSET.parent.mkdir(parents=True, exist_ok=True)
    if rebuild_meshes or shipped is None:
        atomic_save_npz(MESH_ASSET, **meshes)
    atomic_save_npz(ENCODING_ASSET, **encodings)
    _archive.cache_clear()
    _shipped_cached.cache_clear()
    return MESH_ASSET, ENCODING_ASSET
