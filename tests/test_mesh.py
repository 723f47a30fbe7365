"""ObjectMesh: loading/validation errors and distance queries against closed forms and trimesh."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

import hoisynth.geometry.mesh as mesh_mod
from hoisynth.errors import HoisynthError, MeshError
from hoisynth.geometry.mesh import ObjectMesh

R_SPHERE = 0.05
BOX_EXTENTS = np.array([0.08, 0.05, 0.03])
TORUS_R, TORUS_r = 0.06, 0.02


@pytest.fixture(scope="module")
def sphere() -> ObjectMesh:
    return ObjectMesh.from_trimesh(trimesh.creation.icosphere(subdivisions=4, radius=R_SPHERE))


@pytest.fixture(scope="module")
def box() -> ObjectMesh:
    return ObjectMesh.from_trimesh(trimesh.creation.box(extents=BOX_EXTENTS))


@pytest.fixture(scope="module")
def torus() -> ObjectMesh:
    tm = trimesh.creation.torus(TORUS_R, TORUS_r, major_sections=64, minor_sections=32)
    return ObjectMesh.from_trimesh(tm, name="torus")


def sphere_tolerance(mesh: ObjectMesh, radius: float) -> float:
    """Largest gap between the flat faces and the true sphere (the face-centre sagitta)."""
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    return 1.5 * float(radius - np.linalg.norm(centres, axis=1).min())


def box_sdf(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Closed-form signed distance of an axis-aligned box centred at 0 (negative inside)."""
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def torus_sdf(p: np.ndarray) -> np.ndarray:
    rho = np.linalg.norm(p[:, :2], axis=1)
    return np.sqrt((rho - TORUS_R) ** 2 + p[:, 2] ** 2) - TORUS_r


# --------------------------------------------------------------------------- queries
def test_sphere_distances_match_analytic(sphere: ObjectMesh) -> None:
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.12, 0.12, size=(4000, 3))
    tol = sphere_tolerance(sphere, R_SPHERE)
    assert 0 < tol < 1e-4
    analytic = np.linalg.norm(q, axis=1) - R_SPHERE
    np.testing.assert_allclose(sphere.signed_distance(q), analytic, atol=tol)
    np.testing.assert_allclose(sphere.unsigned_distance(q), np.abs(analytic), atol=tol)
    points, dist, face_ids = sphere.closest_points(q)
    # Closest points are on the mesh, in the radial direction of the query, at the distance.
    np.testing.assert_allclose(np.linalg.norm(points - q, axis=1), dist, atol=1e-12)
    assert np.all(np.abs(np.linalg.norm(points, axis=1) - R_SPHERE) <= tol)
    far = np.linalg.norm(q, axis=1) > 0.01
    cos = np.sum(points[far] * q[far], axis=1) / (
        np.linalg.norm(points[far], axis=1) * np.linalg.norm(q[far], axis=1)
    )
    assert cos.min() > 0.99
    # The reported face contains the closest point.
    tri = sphere.vertices[sphere.faces[face_ids]]
    bary = trimesh.triangles.points_to_barycentric(tri, points)
    assert bary.min() > -1e-6


def test_box_signed_distance_is_exact(box: ObjectMesh) -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.1, 0.1, size=(5000, 3))
    half = BOX_EXTENTS / 2
    np.testing.assert_allclose(box.signed_distance(q), box_sdf(q, half), atol=1e-12)
    out = np.any(np.abs(q) > half, axis=1)
    points, _, _ = box.closest_points(q[out])
    np.testing.assert_allclose(points, np.clip(q[out], -half, half), atol=1e-12)
    np.testing.assert_array_equal(box.contains(q), ~out)


def brute_force_closest(mesh: ObjectMesh, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point over every (query, triangle) pair with trimesh's point-triangle routine."""
    tri = mesh.vertices[mesh.faces]
    n_q, n_f = len(q), len(tri)
    cp = trimesh.triangles.closest_point(np.tile(tri, (n_q, 1, 1)), np.repeat(q, n_f, axis=0))
    d = np.linalg.norm(cp - np.repeat(q, n_f, axis=0), axis=1).reshape(n_q, n_f)
    best = d.argmin(axis=1)
    return cp.reshape(n_q, n_f, 3)[np.arange(n_q), best], d[np.arange(n_q), best]


def test_matches_brute_force_and_trimesh_proximity(torus: ObjectMesh) -> None:
    rng = np.random.default_rng(2)
    q = rng.uniform(-0.1, 0.1, size=(150, 3)) * [1, 1, 0.5]
    ref_points, ref_dist = brute_force_closest(torus, q)
    points, dist, _ = torus.closest_points(q)
    np.testing.assert_allclose(dist, ref_dist, atol=1e-12)
    np.testing.assert_allclose(points, ref_points, atol=1e-9)
    # trimesh.proximity only searches candidate triangles, so it can only be farther.
    tm = torus.trimesh
    _, tm_dist, _ = trimesh.proximity.closest_point(tm, q)
    assert np.all(dist <= tm_dist + 1e-12)
    # Inside/outside agrees with trimesh's ray test (trimesh is positive-inside, we are not).
    np.testing.assert_array_equal(torus.signed_distance(q) < 0, tm.contains(q))


def test_torus_inside_outside_and_sdf(torus: ObjectMesh) -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform([-0.09, -0.09, -0.03], [0.09, 0.09, 0.03], size=(20000, 3))
    exact = torus_sdf(q)
    clear = np.abs(exact) > 1e-3  # stay off the tessellation band
    inside = torus.contains(q)
    np.testing.assert_array_equal(inside[clear], exact[clear] < 0)
    assert 0.1 < inside.mean() < 0.5
    # The hole and the centre are outside even though they are inside the convex hull.
    assert not torus.contains(np.zeros((1, 3)))[0]
    np.testing.assert_allclose(torus.signed_distance(q), exact, atol=3e-4)
    wn = torus.winding_number(q[clear])
    assert np.all((np.abs(wn) < 0.05) | (np.abs(wn - 1) < 0.05))


def test_trimesh_fallback_backend_agrees(torus: ObjectMesh, monkeypatch) -> None:
    rng = np.random.default_rng(4)
    q = rng.uniform(-0.09, 0.09, size=(300, 3)) * [1, 1, 0.4]
    expected = torus.signed_distance(q)
    monkeypatch.setattr(mesh_mod, "_igl", None)
    fresh = ObjectMesh(torus.vertices, torus.faces)
    assert mesh_mod.backend_name() == "trimesh"
    # trimesh.proximity searches only candidate triangles, so it may be slightly farther.
    fallback = fresh.signed_distance(q)
    np.testing.assert_array_equal(fallback < 0, expected < 0)
    np.testing.assert_allclose(fallback, expected, atol=5e-5)
    assert np.all(np.abs(fallback) >= np.abs(expected) - 1e-12)


def test_chunking_and_batch_shapes(sphere: ObjectMesh, monkeypatch) -> None:
    rng = np.random.default_rng(5)
    q = rng.uniform(-0.1, 0.1, size=(2, 50, 3))
    full_sd = sphere.signed_distance(q)
    full_cp = sphere.closest_points(q)
    assert full_sd.shape == (2, 50)
    assert full_cp[0].shape == (2, 50, 3) and full_cp[2].dtype == np.int64
    monkeypatch.setattr(mesh_mod, "QUERY_CHUNK", 7)
    np.testing.assert_array_equal(sphere.signed_distance(q), full_sd)
    np.testing.assert_array_equal(sphere.closest_points(q)[0], full_cp[0])
    np.testing.assert_array_equal(sphere.contains(torch.from_numpy(q)), full_sd < 0)
    with pytest.raises(ValueError):
        sphere.signed_distance(np.zeros((4, 2)))
    with pytest.raises(ValueError):
        sphere.signed_distance(np.full((1, 3), np.nan))


# --------------------------------------------------------------------------- properties
def test_properties_and_transforms(box: ObjectMesh) -> None:
    assert box.vertices.dtype == np.float64 and box.faces.dtype == np.int64
    assert not box.vertices.flags.writeable
    np.testing.assert_allclose(box.extents, BOX_EXTENTS)
    np.testing.assert_allclose(box.volume, np.prod(BOX_EXTENTS))
    np.testing.assert_allclose(box.bounds, [-BOX_EXTENTS / 2, BOX_EXTENTS / 2], atol=1e-15)

    # A rigid motion moves the distance field with it.
    angle = 0.7
    m = np.eye(4)
    m[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    m[:3, 3] = [0.1, -0.02, 0.3]
    moved = box.transformed(m)
    q = np.random.default_rng(6).uniform(-0.1, 0.1, size=(200, 3))
    q_world = q @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_allclose(moved.signed_distance(q_world), box.signed_distance(q), atol=1e-12)

    # A reflection keeps the mesh outward-oriented (positive volume, negative inside).
    mirrored = box.transformed(np.diag([-1.0, 1.0, 1.0, 1.0]))
    assert mirrored.volume > 0
    assert mirrored.signed_distance(np.zeros((1, 3)))[0] < 0

    shifted = box.transformed(
        np.array([[1, 0, 0, 0.2], [0, 1, 0, 0.1], [0, 0, 1, 0], [0, 0, 0, 1]])
    )
    np.testing.assert_allclose(shifted.centered("bbox").bbox_center, 0, atol=1e-15)
    np.testing.assert_allclose(shifted.centroid, [0.2, 0.1, 0.0], atol=1e-12)
    scaled = shifted.normalized_to(0.16)
    np.testing.assert_allclose(scaled.extents, BOX_EXTENTS * 2, rtol=1e-12)
    np.testing.assert_allclose(scaled.bbox_center, shifted.bbox_center, atol=1e-15)


def test_centered_mass_uses_centre_of_mass() -> None:
    # A cone's centre of mass is a quarter of the height above the base, not the bbox centre.
    cone = ObjectMesh.from_trimesh(trimesh.creation.cone(radius=0.03, height=0.08, sections=64))
    com = cone.centroid
    np.testing.assert_allclose(com[2] - cone.bounds[0, 2], 0.02, atol=2e-4)
    np.testing.assert_allclose(cone.centered("mass").centroid, 0, atol=1e-12)
    assert cone.centered("bbox").centroid[2] < -0.01


def test_sample_surface(box: ObjectMesh, sphere: ObjectMesh) -> None:
    p1, n1 = box.sample_surface(6000, seed=3)
    p2, n2 = box.sample_surface(6000, seed=3)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(n1, n2)
    assert not np.array_equal(p1, box.sample_surface(6000, seed=4)[0])
    assert box.unsigned_distance(p1).max() < 1e-12
    np.testing.assert_allclose(np.linalg.norm(n1, axis=1), 1.0)
    # Area weighting: the share of samples on the +-x faces matches their area share.
    half = BOX_EXTENTS / 2
    on_x = np.isclose(np.abs(p1[:, 0]), half[0])
    ex, ey, ez = BOX_EXTENTS
    share = (ey * ez) / (ey * ez + ex * ez + ex * ey)
    sd = np.sqrt(share * (1 - share) / len(p1))
    assert abs(on_x.mean() - share) < 4 * sd
    # Outward normals.
    ps, ns = sphere.sample_surface(500, seed=0)
    assert np.min(np.sum(ns * ps, axis=1) / np.linalg.norm(ps, axis=1)) > 0.99


# --------------------------------------------------------------------------- loading
@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb"])
def test_load_formats(tmp_path, sphere: ObjectMesh, ext: str) -> None:
    path = tmp_path / f"ball.{ext}"
    sphere.trimesh.export(path)
    loaded = ObjectMesh.load(path)
    assert loaded.name == "ball"
    assert len(loaded.faces) == len(sphere.faces)
    assert len(loaded.vertices) == len(sphere.vertices)  # STL/GLB duplicates were welded
    np.testing.assert_allclose(loaded.volume, sphere.volume, rtol=1e-5)


def test_scene_parts_are_merged(tmp_path) -> None:
    a = trimesh.creation.box(extents=[0.05, 0.05, 0.05])
    b = trimesh.creation.icosphere(2, 0.02)
    scene = trimesh.Scene()
    scene.add_geometry(a)
    scene.add_geometry(b, transform=trimesh.transformations.translation_matrix([0.1, 0, 0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    mesh = ObjectMesh.load(path)
    assert len(mesh.faces) == len(a.faces) + len(b.faces)
    np.testing.assert_allclose(mesh.volume, a.volume + b.volume, rtol=1e-5)
    assert mesh.contains(np.array([[0.1, 0, 0]]))[0]  # node transform applied


def test_save_roundtrip(tmp_path, box: ObjectMesh) -> None:
    box.save(tmp_path / "b.ply")
    np.testing.assert_allclose(ObjectMesh.load(tmp_path / "b.ply").volume, box.volume)
    with pytest.raises(MeshError, match="unsupported format"):
        box.save(tmp_path / "b.xyz")


def test_repair_fills_small_hole_and_fixes_orientation() -> None:
    tm = trimesh.creation.box(extents=BOX_EXTENTS)
    one_missing = ObjectMesh.from_arrays(tm.vertices, tm.faces[1:])
    assert len(one_missing.faces) == 12
    np.testing.assert_allclose(one_missing.volume, np.prod(BOX_EXTENTS))
    inverted = ObjectMesh.from_arrays(tm.vertices, tm.faces[:, ::-1], repair=False)
    assert inverted.volume > 0
    assert inverted.signed_distance(np.zeros((1, 3)))[0] < 0
    # Duplicate and degenerate faces are dropped.
    extra = np.vstack([tm.faces, tm.faces[:2], [[0, 0, 1]]])
    assert len(ObjectMesh.from_arrays(tm.vertices, extra).faces) == 12


def _one_line_error(excinfo: pytest.ExceptionInfo) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg and len(msg) < 400
    assert isinstance(excinfo.value, HoisynthError)
    return msg


def test_error_missing_unknown_empty(tmp_path) -> None:
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(tmp_path / "nope.obj")
    assert "does not exist" in _one_line_error(e)
    (tmp_path / "a.xyz").write_text("0 0 0\n")
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(tmp_path / "a.xyz")
    assert "unsupported mesh format '.xyz'" in _one_line_error(e)
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(tmp_path / "empty.obj")
    assert "empty" in _one_line_error(e)
    (tmp_path / "junk.obj").write_text("this is not\na mesh\n")
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(tmp_path / "junk.obj")
    assert "contains no triangle mesh" in _one_line_error(e)
    (tmp_path / "bad.ply").write_bytes(b"\x00\x01 not a ply")
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(tmp_path / "bad.ply")
    assert "could not read" in _one_line_error(e)


def test_error_point_cloud_is_not_a_mesh(tmp_path) -> None:
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3)) * 0.1).export(path)
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(path)
    assert "not a triangle mesh" in _one_line_error(e)


def test_error_nan_vertex(tmp_path) -> None:
    tm = trimesh.creation.box(extents=BOX_EXTENTS)
    v = tm.vertices.copy()
    v[3, 1] = np.nan
    with pytest.raises(MeshError) as e:
        ObjectMesh.from_arrays(v, tm.faces)
    assert "NaN/inf coordinates in 1 of 8 vertices" in _one_line_error(e)
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in tm.faces
    ]
    (tmp_path / "nan.obj").write_text("\n".join(lines) + "\n")
    with pytest.raises(MeshError):
        ObjectMesh.load(tmp_path / "nan.obj")


def test_error_too_many_faces(sphere: ObjectMesh) -> None:
    with pytest.raises(MeshError) as e:
        ObjectMesh.from_trimesh(sphere.trimesh, max_faces=1000)
    msg = _one_line_error(e)
    assert "5120 faces" in msg and "simplify it to at most 1000 faces" in msg


def test_error_large_hole_reports_open_edges() -> None:
    tm = trimesh.creation.icosphere(subdivisions=3, radius=R_SPHERE)
    keep = tm.triangles_center[:, 2] < 0.6 * R_SPHERE  # cut off a cap of many triangles
    faces = tm.faces[keep]
    # Independent count of boundary edges: edges used by exactly one remaining face.
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    expected_open = len(trimesh.grouping.group_rows(edges, require_count=1))
    assert expected_open > 10
    with pytest.raises(MeshError) as e:
        ObjectMesh.from_arrays(tm.vertices, faces)
    msg = _one_line_error(e)
    assert f"not watertight after repair: {expected_open} open" in msg
    with pytest.raises(MeshError, match="repair=True"):
        ObjectMesh.from_arrays(tm.vertices, faces, repair=False)


def test_error_non_manifold_edge() -> None:
    # Two cubes touching along one edge: that edge has four faces.
    a = trimesh.creation.box(extents=[0.05] * 3)
    b = a.copy().apply_translation([0.05, 0.05, 0.0])
    both = trimesh.util.concatenate([a, b])
    with pytest.raises(MeshError) as e:
        ObjectMesh.from_trimesh(both)
    msg = _one_line_error(e)
    assert "not watertight" in msg and "0 open (boundary) edges and 1 non-manifold edges" in msg


def test_error_millimetres_and_too_small(tmp_path) -> None:
    from hoisynth.geometry.mesh import import_mesh

    path = tmp_path / "mug_mm.stl"
    trimesh.creation.box(extents=BOX_EXTENTS * 1000).export(path)
    # 80 file units: 80 m, 80 cm (too large) or 8 cm: only millimetres give a graspable size.
    imported = import_mesh(path)
    assert imported.report.units == "mm" and imported.report.units_auto
    np.testing.assert_allclose(imported.mesh.extents, BOX_EXTENTS, rtol=1e-6)
    mesh = ObjectMesh.load(path, units="mm")
    np.testing.assert_allclose(mesh.extents, BOX_EXTENTS, rtol=1e-6)
    cm = tmp_path / "mug_cm.obj"
    trimesh.creation.box(extents=BOX_EXTENTS * 100).export(cm)
    np.testing.assert_allclose(ObjectMesh.load(cm, units="cm").extents, BOX_EXTENTS, rtol=1e-9)
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(path, units="m")
    msg = _one_line_error(e)
    assert "is 80 m across (largest extent) with --units m, more than a graspable" in msg
    assert "pass --units mm (8 cm) or --scale 0.0015 (a 12 cm object)" in msg
    # 40 file units are 40 cm or 4 cm: auto refuses to guess and names both units.
    both = tmp_path / "cube40.stl"
    trimesh.creation.box(extents=[40.0, 40.0, 40.0]).export(both)
    with pytest.raises(MeshError) as e:
        ObjectMesh.load(both)
    assert "40 cm in cm or 4 cm in mm, both graspable" in _one_line_error(e)
    assert "--units cm or --units mm" in str(e.value)
    tiny = trimesh.creation.icosphere(2, radius=0.001)
    with pytest.raises(MeshError) as e:
        ObjectMesh.from_trimesh(tiny)
    assert "smaller than 5 mm" in _one_line_error(e)
    with pytest.raises(MeshError, match="unknown units"):
        ObjectMesh.from_trimesh(tiny, units="inch")  # type: ignore[arg-type]


def test_error_bad_arrays() -> None:
    with pytest.raises(MeshError, match="empty"):
        ObjectMesh.from_arrays(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    with pytest.raises(MeshError, match="triangulate"):
        ObjectMesh.from_arrays(np.zeros((4, 3)), np.array([[0, 1, 2, 3]]))
    with pytest.raises(MeshError, match="outside"):
        ObjectMesh.from_arrays(np.eye(3) * 0.1, np.array([[0, 1, 5]]))
    flat = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], dtype=float)
    with pytest.raises(MeshError):
        ObjectMesh.from_arrays(flat, np.array([[0, 1, 2], [0, 2, 1]]))
