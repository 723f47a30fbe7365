"""The shipped arrays of the built-in objects (meshes, SDF grids, BPS codes): the meshes are the
built-in objects everywhere (data, training, generation) and have the geometry the builders give
with the installed libraries, the encodings are what computing gives, are only used for the exact
mesh they were made from and are used for the meshes the pipeline works on, and generation from a
built-in object stays free of the slow mesh libraries; plus the scipy-free helpers that path uses."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from hoisynth.data import builtin_meshes as bm
from hoisynth.data.objects import OBJECT_FAMILIES, builtin_object, list_builtin_objects
from hoisynth.geometry.mesh import ObjectMesh

ALL_NAMES = list_builtin_objects()


def test_the_builtin_objects_are_the_shipped_meshes() -> None:
    assert sorted({k.split("/")[0] for k in bm._archive(bm.MESH_ASSET).keys}) == sorted(ALL_NAMES)
    for name in ALL_NAMES:
        obj = builtin_object(name)  # seed 0: what data synth, training and generation use
        shipped = bm.load_builtin_mesh(name)
        assert obj.shipped and shipped is not None and shipped.name == name, name
        np.testing.assert_array_equal(obj.mesh.vertices, shipped.vertices, err_msg=name)
        np.testing.assert_array_equal(obj.mesh.faces, shipped.faces, err_msg=name)
        assert obj.to_object_mesh().fingerprint == shipped.fingerprint, name
        # The grasp regions are the builder's, in the same frame as the shipped mesh.
        built = builtin_object(name, procedural=True)
        assert not built.shipped and [g.kind for g in obj.grasp_regions] == [
            g.kind for g in built.grasp_regions
        ]
        for a, b in zip(obj.grasp_regions, built.grasp_regions, strict=True):
            np.testing.assert_allclose(a.center, b.center, rtol=0, atol=1e-6, err_msg=name)
            np.testing.assert_array_equal(a.axis, b.axis)
    assert bm.load_builtin_mesh("no_such_object") is None
    assert not builtin_object("mug_small", seed=1).shipped  # other seeds are built


def _geometry_mismatch(reference: ObjectMesh, other: ObjectMesh, points: int = 1500) -> list[str]:
    """How ``other`` departs from ``reference`` beyond a re-triangulation (empty: it does not):
    volume within 1%, bounding box within 0.5 mm, both surfaces within 1 mm of each other on
    sampled points (the symmetric Hausdorff distance of the samples), a closed solid."""
    problems = []
    tm = other.trimesh
    if not (tm.is_watertight and tm.is_winding_consistent and other.volume > 0):
        problems.append("not a closed, outward solid")
    if abs(other.volume / reference.volume - 1.0) > 0.01:
        problems.append(f"volume {other.volume:.4e} vs {reference.volume:.4e}")
    box = float(np.abs(other.bounds - reference.bounds).max())
    if box > 0.5e-3:
        problems.append(f"bounding box moved {box * 1e3:.2f} mm")
    a, _ = reference.sample_surface(points, seed=0)
    b, _ = other.sample_surface(points, seed=1)
    far = max(float(other.unsigned_distance(a).max()), float(reference.unsigned_distance(b).max()))
    if far > 1e-3:
        problems.append(f"surfaces {far * 1e3:.2f} mm apart")
    return problems


@pytest.mark.parametrize("family", list(OBJECT_FAMILIES))
def test_builders_give_the_shipped_geometry_with_the_installed_libraries(family: str) -> None:
    # Rebuilt with this trimesh/manifold3d the triangulation may differ; the shape may not.
    for size in OBJECT_FAMILIES[family].sizes:
        name = f"{family}_{size}"
        built = builtin_object(name, procedural=True).to_object_mesh()
        assert _geometry_mismatch(bm.load_builtin_mesh(name), built) == [], name


def test_the_geometry_check_tells_a_moved_shape_from_a_retriangulation() -> None:
    shipped = bm.load_builtin_mesh("mug_medium")
    # Another triangulation of the same surface (every edge split: 4x the faces) passes ...
    fine = shipped.trimesh.subdivide()
    assert len(fine.faces) == 4 * len(shipped.faces)
    assert _geometry_mismatch(shipped, ObjectMesh(fine.vertices, fine.faces, "mug")) == []
    # ... a shape change of the size a builder edit makes fails (radius, handle: seed 1's draw),
    other = builtin_object("mug_medium", seed=1).to_object_mesh()
    assert _geometry_mismatch(shipped, other)
    # ... and so does a 1 mm offset of part of the surface (the top 2 cm of the mug raised).
    v = shipped.vertices.copy()
    v[v[:, 2] > v[:, 2].max() - 0.02, 2] += 1e-3
    assert any(
        "bounding box" in p for p in _geometry_mismatch(shipped, ObjectMesh(v, shipped.faces))
    )


@pytest.mark.parametrize("name", ["mug_medium", "bowl_large", "stapler_small", "headphones_medium"])
def test_the_pipeline_uses_the_shipped_encodings_of_builtin_objects(name: str) -> None:
    """The fast path on this install: the mesh the pipeline and the data generator place on the
    table is the one the shipped SDF grid and BPS code were computed from."""
    from hoisynth.geometry.bps import BPSBasis
    from hoisynth.pipeline import DEFAULT_MODEL_DIR, load_object, rest_on_table
    from hoisynth.refine import RefineConfig, grid_padding

    cfg = RefineConfig()
    basis = BPSBasis.load(DEFAULT_MODEL_DIR / "bps.npz")
    for mesh in (load_object(name), builtin_object(name).to_object_mesh()):
        placed = rest_on_table(mesh)
        assert bm.shipped_sdf(placed, cfg.grid_resolution, grid_padding(cfg)) is not None, name
        assert bm.shipped_bps_code(placed, basis) is not None, name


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
    # The shipped SDF/BPS make the network path and the refinement mesh-library free; the
    # contact-consistent track (on by default) measures exact distances near the surface
    # with libigl, so this checks the pipeline without it.
    code = (
        "import sys\n"
        "from hoisynth.pipeline import HOIPipeline, GenerationConfig\n"
        "pipe = HOIPipeline.from_pretrained('default')\n"
        "pipe.generate('The person lifts the mug with the right hand.', 'mug_medium', 1, 0,\n"
        "              GenerationConfig(steps=2, contact_track=False))\n"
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
