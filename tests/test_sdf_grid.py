"""SDFGrid: trilinear interpolation, agreement with analytic SDFs, gradients and the disk cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.interpolate import RegularGridInterpolator

import hoisynth.geometry.sdf_grid as sdf_mod
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.sdf_grid import SDFGrid, grid_layout, grid_points

R_SPHERE = 0.05


@pytest.fixture(scope="module")
def sphere() -> ObjectMesh:
    return ObjectMesh.from_trimesh(trimesh.creation.icosphere(subdivisions=4, radius=R_SPHERE))


@pytest.fixture(scope="module")
def sphere_grid(sphere: ObjectMesh) -> SDFGrid:
    return SDFGrid.from_mesh(sphere, resolution=40, padding=0.02)


def linear_grid(dtype: torch.dtype = torch.float64) -> tuple[SDFGrid, np.ndarray, float]:
    origin = np.array([-0.1, 0.05, -0.02])
    spacing = 0.01
    shape = (7, 5, 9)
    a, b = np.array([0.3, -1.2, 0.7]), 0.05
    values = grid_points(origin, spacing, shape) @ a + b
    return SDFGrid(torch.as_tensor(values, dtype=dtype), origin, spacing), a, b


def test_grid_layout_covers_padded_bounds_with_cubic_voxels() -> None:
    bounds = np.array([[-0.04, -0.01, 0.0], [0.06, 0.01, 0.03]])
    origin, spacing, shape = grid_layout(bounds, resolution=33, padding=0.02)
    assert shape[0] == 33
    np.testing.assert_allclose(spacing, (0.1 + 0.04) / 32)
    upper = origin + spacing * (np.asarray(shape) - 1)
    assert np.all(origin <= bounds[0] - 0.02 + 1e-12)
    assert np.all(upper >= bounds[1] + 0.02 - 1e-12)
    assert np.all(upper - origin < bounds[1] - bounds[0] + 0.04 + spacing + 1e-12)
    with pytest.raises(ValueError):
        grid_layout(bounds, resolution=1, padding=0.02)


def test_trilinear_is_exact_for_linear_field() -> None:
    grid, a, b = linear_grid()
    lo, hi = grid.bounds
    rng = np.random.default_rng(0)
    p = rng.uniform(lo, hi, size=(2000, 3))
    p[:5] = grid_points(grid.origin.numpy(), float(grid.spacing), grid.shape)[-1, -1, -1]  # corner
    out = grid.query(torch.from_numpy(p))
    np.testing.assert_allclose(out.numpy(), p @ a + b, atol=1e-12)
    grads = grid.gradient(torch.from_numpy(p[5:]))
    np.testing.assert_allclose(grads.numpy(), np.broadcast_to(a, (len(p) - 5, 3)), atol=1e-10)


def test_trilinear_matches_scipy_on_random_field() -> None:
    rng = np.random.default_rng(1)
    origin, spacing, shape = np.array([0.1, -0.2, 0.3]), 0.02, (6, 8, 5)
    values = rng.normal(size=shape)
    grid = SDFGrid(torch.from_numpy(values), origin, spacing)
    axes = [origin[k] + spacing * np.arange(shape[k]) for k in range(3)]
    ref = RegularGridInterpolator(axes, values, method="linear")
    lo, hi = grid.bounds
    p = rng.uniform(lo, hi, size=(3000, 3))
    np.testing.assert_allclose(grid.query(torch.from_numpy(p)).numpy(), ref(p), atol=1e-12)


def test_outside_grid_adds_distance_to_box() -> None:
    grid, a, b = linear_grid()
    lo, hi = grid.bounds
    rng = np.random.default_rng(2)
    p = rng.uniform(lo - 0.1, hi + 0.1, size=(1000, 3))
    clamped = np.clip(p, lo, hi)
    expected = clamped @ a + b + np.linalg.norm(p - clamped, axis=1)
    pt = torch.from_numpy(p).reshape(10, 100, 3)
    out = grid.query(pt)
    assert out.shape == (10, 100)
    np.testing.assert_allclose(out.reshape(-1).numpy(), expected, atol=1e-12)
    # Straight out of the +x face the value grows at unit rate and the gradient points out.
    far = torch.tensor([[hi[0] + 0.05, 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2])]])
    g = grid.gradient(far)[0]
    np.testing.assert_allclose(g.numpy(), [1.0, a[1], a[2]], atol=1e-10)
    assert torch.isfinite(grid.gradient(torch.from_numpy(p))).all()


def test_query_in_box_gives_the_same_values_inside_and_the_fill_outside() -> None:
    rng = np.random.default_rng(3)
    values = torch.as_tensor(rng.normal(size=(7, 9, 6)), dtype=torch.float32)
    grid = SDFGrid(values, np.array([0.1, -0.2, 0.3]), 0.02)
    lo, hi = grid.bounds
    p = torch.as_tensor(rng.uniform(lo - 0.05, hi + 0.05, size=(40, 50, 3)), dtype=torch.float32)
    inside = ((p.double() >= torch.as_tensor(lo)) & (p.double() <= torch.as_tensor(hi))).all(-1)
    assert 0 < int(inside.sum()) < inside.numel()  # both kinds of points
    out = grid.query_in_box(p)
    assert out.shape == (40, 50)
    assert torch.equal(out[inside], grid.query(p)[inside])  # bit for bit
    assert torch.isinf(out[~inside]).all()
    assert torch.equal(grid.query_in_box(p, fill=-1.0)[~inside], torch.full_like(out[~inside], -1))
    assert torch.isinf(grid.query_in_box(p[:1, :1] + 10.0)).all()  # nothing inside at all


def test_sphere_grid_matches_analytic(sphere_grid: SDFGrid) -> None:
    voxel = float(sphere_grid.spacing)
    assert sphere_grid.values.dtype == torch.float32
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.07, 0.07, size=(5000, 3))
    analytic = np.linalg.norm(p, axis=1) - R_SPHERE
    out = sphere_grid.query(torch.from_numpy(p)).numpy()
    err = np.abs(out - analytic)
    assert err.max() < voxel
    assert err.mean() < 0.1 * voxel
    np.testing.assert_array_equal(
        out[np.abs(analytic) > voxel] < 0, analytic[np.abs(analytic) > voxel] < 0
    )


def test_sphere_grid_gradient_is_radial(sphere_grid: SDFGrid) -> None:
    rng = np.random.default_rng(4)
    p = rng.uniform(-0.07, 0.07, size=(2000, 3))
    r = np.linalg.norm(p, axis=1)
    p = p[r > 4 * float(sphere_grid.spacing)]  # the field has a kink at the centre
    pt = torch.from_numpy(p).float().requires_grad_(True)
    g = sphere_grid.gradient(pt).numpy()
    radial = p / np.linalg.norm(p, axis=1, keepdims=True)
    cos = np.sum(g * radial, axis=1) / np.linalg.norm(g, axis=1)
    assert np.quantile(cos, 0.05) > 0.98
    assert cos.min() > 0.9
    np.testing.assert_allclose(np.median(np.linalg.norm(g, axis=1)), 1.0, atol=0.05)


def test_gradient_create_graph_and_dtypes(sphere_grid: SDFGrid) -> None:
    p = torch.tensor([[0.03, 0.01, -0.02], [0.0, 0.06, 0.01]], dtype=torch.float64)
    g64 = SDFGrid(
        sphere_grid.values.double(), sphere_grid.origin.double(), float(sphere_grid.spacing)
    )
    moved = SDFGrid(sphere_grid.values, sphere_grid.origin, float(sphere_grid.spacing)).double()
    assert moved.values.dtype == torch.float64 and moved.origin.dtype == torch.float64
    np.testing.assert_allclose(moved.query(p).numpy(), g64.query(p).numpy(), atol=1e-12)
    np.testing.assert_allclose(
        sphere_grid.query(p).double().numpy(), g64.query(p).numpy(), atol=1e-6
    )
    q = p.clone().requires_grad_(True)
    grad = g64.gradient(q, create_graph=True)
    grad.pow(2).sum().backward()  # differentiable gradient (used for eikonal-style losses)
    assert q.grad is not None and torch.isfinite(q.grad).all()
    # The loss path: gradients reach the query points through query().
    q2 = p.clone().requires_grad_(True)
    g64(q2).sum().backward()
    np.testing.assert_allclose(q2.grad.numpy(), g64.gradient(p).numpy())


def test_cache_hit_on_second_call(tmp_path, sphere: ObjectMesh, monkeypatch) -> None:
    calls = {"n": 0}
    real = sdf_mod.compute_sdf_values

    def counting(*args, **kwargs):
        calls["n"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(sdf_mod, "compute_sdf_values", counting)
    first = SDFGrid.from_mesh(sphere, resolution=16, cache_dir=tmp_path)
    files = list(tmp_path.glob("sdf_*.npz"))
    assert calls["n"] == 1 and len(files) == 1

    def fail(*args, **kwargs):
        raise AssertionError("cache miss: distances recomputed")

    monkeypatch.setattr(sdf_mod, "compute_sdf_values", fail)
    second = SDFGrid.from_mesh(sphere, resolution=16, cache_dir=tmp_path, dtype=torch.float64)
    with np.load(files[0], allow_pickle=False) as data:
        np.testing.assert_array_equal(second.values.numpy(), data["values"])
    torch.testing.assert_close(second.values.float(), first.values)
    torch.testing.assert_close(second.origin.float(), first.origin)

    # Another resolution, padding or mesh is a different key.
    with pytest.raises(AssertionError, match="cache miss"):
        SDFGrid.from_mesh(sphere, resolution=17, cache_dir=tmp_path)
    with pytest.raises(AssertionError, match="cache miss"):
        SDFGrid.from_mesh(sphere, resolution=16, padding=0.03, cache_dir=tmp_path)
    with pytest.raises(AssertionError, match="cache miss"):
        SDFGrid.from_mesh(sphere.normalized_to(0.09), resolution=16, cache_dir=tmp_path)

    # A damaged cache file is recomputed and replaced.
    files[0].write_bytes(b"garbage")
    monkeypatch.setattr(sdf_mod, "compute_sdf_values", counting)
    third = SDFGrid.from_mesh(sphere, resolution=16, cache_dir=tmp_path)
    assert calls["n"] == 2
    torch.testing.assert_close(third.values, first.values)
    with np.load(files[0], allow_pickle=False) as data:
        assert data["values"].shape == first.shape
