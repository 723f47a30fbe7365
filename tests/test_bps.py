"""BPS: basis sampling statistics, analytic sphere features, offsets on the surface, files."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.distance import cdist
from scipy.stats import kstest

from hoisynth.errors import BasisFileError
from hoisynth.geometry.bps import DEFAULT_RADIUS, BPSBasis
from hoisynth.geometry.mesh import ObjectMesh

R_SPHERE = 0.05


@pytest.fixture(scope="module")
def sphere() -> ObjectMesh:
    return ObjectMesh.from_trimesh(trimesh.creation.icosphere(subdivisions=4, radius=R_SPHERE))


@pytest.fixture(scope="module")
def basis() -> BPSBasis:
    return BPSBasis.create(num_points=1024, seed=0)


def test_basis_is_deterministic_and_uniform_in_ball() -> None:
    a = BPSBasis.create(num_points=4096, radius=0.2, seed=7)
    b = BPSBasis.create(num_points=4096, radius=0.2, seed=7)
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, BPSBasis.create(4096, 0.2, seed=8).points)
    assert a.points.shape == (4096, 3) and a.num_points == 4096
    r = np.linalg.norm(a.points, axis=1)
    assert r.max() <= 0.2
    # Uniform volume density <=> (r / R)^3 ~ U(0, 1).
    assert kstest((r / 0.2) ** 3, "uniform").pvalue > 0.01
    # Uniform directions: every coordinate of the unit vector is U(-1, 1).
    u = a.points / r[:, None]
    for k in range(3):
        assert kstest(u[:, k], "uniform", args=(-1, 2)).pvalue > 0.01
    # And the test would notice a wrong radial law (uniform radius instead of cube root).
    wrong = np.random.default_rng(0).random(4096)
    assert kstest(wrong**3, "uniform").pvalue < 1e-6


def test_default_radius(basis: BPSBasis) -> None:
    assert basis.radius == DEFAULT_RADIUS == 0.15
    assert np.linalg.norm(basis.points, axis=1).max() <= DEFAULT_RADIUS


def test_sphere_distance_features_match_analytic(basis: BPSBasis, sphere: ObjectMesh) -> None:
    features = basis.encode(sphere)
    assert features.shape == (1024,) and features.dtype == np.float32
    analytic = np.abs(np.linalg.norm(basis.points, axis=1) - R_SPHERE)
    centres = sphere.vertices[sphere.faces].mean(axis=1)
    tol = 1.5 * (R_SPHERE - np.linalg.norm(centres, axis=1).min()) + 1e-7  # + float32 rounding
    np.testing.assert_allclose(features, analytic, atol=tol)


def test_delta_mode_lands_on_surface(basis: BPSBasis, sphere: ObjectMesh) -> None:
    box = ObjectMesh.from_trimesh(trimesh.creation.box(extents=[0.1, 0.04, 0.02]))
    for mesh in (sphere, box):
        dist, delta = basis.encode(mesh, mode="both")
        assert delta.shape == (1024, 3) and delta.dtype == np.float32
        on_surface = basis.points + delta.astype(np.float64)
        assert mesh.unsigned_distance(on_surface).max() < 1e-7  # float32 offsets
        np.testing.assert_allclose(np.linalg.norm(delta, axis=1), dist, rtol=1e-5, atol=1e-8)
        np.testing.assert_array_equal(basis.encode(mesh, mode="delta"), delta)
    # For a mesh the nearest point is on the faces, closer than any vertex.
    vertex_dist = cdist(basis.points, box.vertices).min(axis=1)
    assert np.all(basis.encode(box) <= vertex_dist + 1e-7)
    assert np.mean(basis.encode(box) < vertex_dist - 1e-4) > 0.5


def test_point_cloud_and_batches(basis: BPSBasis, sphere: ObjectMesh) -> None:
    rng = np.random.default_rng(1)
    clouds = rng.uniform(-0.08, 0.08, size=(3, 200, 3))
    brute = cdist(basis.points, clouds[0])
    dist, delta = basis.encode(clouds[0], mode="both")
    np.testing.assert_allclose(dist, brute.min(axis=1), rtol=1e-6)
    np.testing.assert_allclose(delta, clouds[0][brute.argmin(axis=1)] - basis.points, atol=1e-7)
    batch = basis.encode(clouds)
    assert batch.shape == (3, 1024)
    for i in range(3):
        np.testing.assert_array_equal(batch[i], basis.encode(clouds[i]))
    np.testing.assert_array_equal(basis.encode(torch.from_numpy(clouds)), batch)
    mixed_d, mixed_delta = basis.encode([sphere, clouds[1]], mode="both")
    assert mixed_d.shape == (2, 1024) and mixed_delta.shape == (2, 1024, 3)
    np.testing.assert_array_equal(mixed_d[0], basis.encode(sphere))
    with pytest.raises(ValueError):
        basis.encode(sphere, mode="offsets")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        basis.encode(np.zeros((5, 2)))


@pytest.mark.parametrize("suffix", [".npz", ".safetensors"])
def test_save_load_roundtrip(tmp_path, suffix: str) -> None:
    basis = BPSBasis.create(num_points=256, radius=0.18, seed=3)
    path = tmp_path / f"bps{suffix}"
    basis.save(path)
    loaded = BPSBasis.load(path)
    np.testing.assert_array_equal(loaded.points, basis.points)
    assert loaded.radius == 0.18 and loaded.seed == 3
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary files left


def test_load_errors(tmp_path) -> None:
    with pytest.raises(BasisFileError, match="does not exist"):
        BPSBasis.load(tmp_path / "missing.npz")
    (tmp_path / "bad.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(BasisFileError, match="damaged"):
        BPSBasis.load(tmp_path / "bad.safetensors")
    np.savez(tmp_path / "wrong.npz", points=np.zeros((4, 2)), radius=np.array([0.1]))
    with pytest.raises(BasisFileError, match="'points'"):
        BPSBasis.load(tmp_path / "wrong.npz")
    (tmp_path / "b.txt").write_text("x")
    with pytest.raises(BasisFileError, match="suffix"):
        BPSBasis.load(tmp_path / "b.txt")
    with pytest.raises(BasisFileError, match=".npz or .safetensors"):
        BPSBasis.create(8).save(tmp_path / "b.pt")
