"""The shipped arrays of the built-in objects (meshes, SDF grids, BPS codes) are what building
them gives, are only used for the exact mesh they were made from, and keep generation from a
built-in object free of the slow mesh libraries; plus the scipy-free helpers that path uses."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from hoisynth.data import builtin_meshes as bm
from hoisynth.data.objects import list_builtin_objects


def test_shipped_meshes_are_the_procedural_meshes() -> None:
    built = bm.builtin_mesh_arrays()  # all 81 objects, ~1 s
    assert sorted({k.split("/")[0] for k in built}) == sorted(list_builtin_objects())
    for key, value in built.items():
        np.testing.assert_array_equal(bm._archive(bm.MESH_ASSET)[key], value, err_msg=key)
    mesh = bm.load_builtin_mesh("mug_medium")
    assert mesh is not None and mesh.name == "mug_medium" and mesh.volume > 0
    assert bm.load_builtin_mesh("no_such_object") is None


@pytest.mark.parametrize("name", ["mug_medium", "torus_large", "elephant_small"])
def test_shipped_encodings_equal_computed_ones(name: str) -> None:
    from hoisynth.geometry.bps import BPSBasis
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.pipeline import DEFAULT_MODEL_DIR, rest_on_table
    from hoisynth.refine import RefineConfig, grid_padding, object_sdf

    mesh = rest_on_table(bm.load_builtin_mesh(name))
    cfg = RefineConfig()
    shipped = bm.shipped_sdf(mesh, cfg.grid_resolution, grid_padding(cfg))
    computed = SDFGrid.from_mesh(mesh, resolution=cfg.grid_resolution, padding=grid_padding(cfg))
    assert shipped is not None
    torch.testing.assert_close(shipped.values, computed.values, rtol=0, atol=0)
    torch.testing.assert_close(shipped.origin, computed.origin, rtol=0, atol=0)
    assert float(shipped.spacing) == float(computed.spacing)
    assert object_sdf(mesh).values.data_ptr() != computed.values.data_ptr()
    basis = BPSBasis.load(DEFAULT_MODEL_DIR / "bps.npz")
    code = bm.shipped_bps_code(mesh, basis)
    np.testing.assert_allclose(code, basis.encode(mesh), rtol=0, atol=1e-7)


def test_shipped_encodings_are_only_used_for_their_own_mesh() -> None:
    from hoisynth.geometry.bps import BPSBasis
    from hoisynth.pipeline import rest_on_table

    mesh = rest_on_table(bm.load_builtin_mesh("mug_medium"))
    assert bm.shipped_sdf(mesh, 40, 0.05 + 0.01) is not None
    # Same name, other geometry / settings / basis: nothing shipped applies.
    other = mesh.normalized_to(0.2)
    assert other.name == "mug_medium"
    assert bm.shipped_sdf(other, 40, 0.05 + 0.01) is None
    assert bm.shipped_sdf(mesh, 32, 0.05 + 0.01) is None
    assert bm.shipped_sdf(mesh, 40, 0.02) is None
    assert bm.shipped_bps_code(mesh, BPSBasis.create(64, seed=3)) is None
    assert bm.shipped_bps_code(other, BPSBasis.create(64, seed=3)) is None


def test_generating_from_a_builtin_object_needs_no_mesh_library() -> None:
    code = (
        "import sys\n"
        "from hoisynth.pipeline import HOIPipeline, GenerationConfig\n"
        "pipe = HOIPipeline.from_pretrained('default')\n"
        "pipe.generate('The person lifts the mug with the right hand.', 'mug_medium', 1, 0,\n"
        "              GenerationConfig(steps=2))\n"
        "print(sorted(m for m in ('trimesh', 'igl', 'scipy.spatial', 'scipy.ndimage')\n"
        "             if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr


@pytest.mark.parametrize("sigma", [0.6, 1.0, 1.5, 3.0])
@pytest.mark.parametrize("axis", [0, 1])
def test_gaussian_smooth_matches_scipy(sigma: float, axis: int) -> None:
    from scipy.ndimage import gaussian_filter1d

    from hoisynth.geometry.smoothing import gaussian_smooth

    x = np.random.default_rng(0).normal(size=(23, 7, 3)).cumsum(axis=0)
    want = gaussian_filter1d(x, sigma, axis=axis, mode="nearest")
    np.testing.assert_allclose(gaussian_smooth(x, sigma, axis=axis), want, rtol=0, atol=1e-12)
    short = x[:2]  # shorter than the kernel: the edge values repeat
    np.testing.assert_allclose(
        gaussian_smooth(short, sigma, axis=0),
        gaussian_filter1d(short, sigma, axis=0, mode="nearest"),
        rtol=0,
        atol=1e-12,
    )
    with pytest.raises(ValueError, match="sigma"):
        gaussian_smooth(x, 0.0)
