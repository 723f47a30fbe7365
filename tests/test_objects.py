"""Tests for the procedural object library (hoisynth.data.objects)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

from hoisynth.data import objects as O
from hoisynth.errors import HoisynthError, MeshError

ALL_NAMES = O.list_builtin_objects()
WRAP_KINDS = {"handle", "side", "body", "neck", "stem"}
APPROACH_KINDS = {"top", "rim", "edge", "end"}


@functools.cache
def _obj(name: str) -> O.ProceduralObject:
    return O.builtin_object(name)


def test_registry_has_enough_families_and_three_sizes() -> None:
    assert len(O.OBJECT_FAMILIES) >= 22
    for name, spec in O.OBJECT_FAMILIES.items():
        assert spec.name == name
        assert list(spec.sizes) == list(O.SIZE_NAMES)
        sizes = list(spec.sizes.values())
        assert sizes == sorted(sizes) and len(set(sizes)) == 3, name
        assert spec.description
    assert len(ALL_NAMES) == 3 * len(O.OBJECT_FAMILIES) == len(set(ALL_NAMES))


@pytest.mark.parametrize("name", ALL_NAMES)
def test_every_object_is_a_valid_solid_on_the_table(name: str) -> None:
    obj = _obj(name)
    mesh = obj.mesh
    assert obj.name == name and f"{obj.family}_{obj.size_name}" == name
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0
    assert mesh.body_count == 1
    assert len(mesh.faces) <= O.MAX_FACES
    lo, hi = mesh.bounds
    extent = float(np.max(hi - lo))
    assert 0.03 <= extent <= 0.26
    assert extent == pytest.approx(obj.size_m, abs=1e-9)
    assert lo[2] == pytest.approx(0.0, abs=1e-9)  # base on the table top
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-9)  # centred on the z axis
    # Outward normals: the signed volume from the divergence theorem is positive, computed
    # independently of trimesh's own volume property.
    tri = mesh.vertices[mesh.faces]
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    assert signed == pytest.approx(mesh.volume, rel=1e-9)
    assert obj.two_handed == (
        O.OBJECT_FAMILIES[obj.family].two_handed or obj.size_m >= O.TWO_HANDED_SIZE_M
    )


@pytest.mark.parametrize("name", ALL_NAMES)
def test_grasp_regions_are_consistent_with_the_geometry(name: str) -> None:
    obj = _obj(name)
    spec = O.OBJECT_FAMILIES[obj.family]
    assert obj.grasp_regions
    assert {g.kind for g in obj.grasp_regions} == set(spec.grasp_kinds)
    lo, hi = obj.mesh.bounds
    handles = []
    for g in obj.grasp_regions:
        assert g.kind in WRAP_KINDS | APPROACH_KINDS
        assert g.center.shape == (3,) and g.axis.shape == (3,)
        assert np.linalg.norm(g.axis) == pytest.approx(1.0)
        assert 0 < g.radius <= obj.size_m
        assert np.all(g.center >= lo - 1e-3) and np.all(g.center <= hi + 1e-3)
        if g.kind in WRAP_KINDS:
            assert g.half_length > 0
        if g.kind == "handle":
            handles.append(g.center)
    if handles:  # handle centres lie inside the handle material, in the final frame
        assert np.all(obj.mesh.contains(np.asarray(handles)))


def test_mug_is_hollow_with_a_handle_hole() -> None:
    for size in O.SIZE_NAMES:
        mug = _obj(f"mug_{size}")
        mesh = mug.mesh
        # Open cup (a disc topologically) plus one handle: genus 1, Euler characteristic 0.
        assert mesh.euler_number <= 0
        assert mesh.volume < 0.5 * mesh.convex_hull.volume
        regions = {g.kind: g for g in mug.grasp_regions}
        handle, side, rim = regions["handle"], regions["side"], regions["rim"]
        # A point between the outer wall and the handle tube is empty (the finger hole) ...
        hole = handle.center.copy()
        hole[0] = (side.radius + (handle.center[0] - handle.radius)) / 2
        # ... and so is the cavity just under the rim, while the handle tube is solid.
        cavity = np.array([0.0, 0.0, rim.center[2] * 0.7])
        inside = mesh.contains(np.stack([hole, cavity, handle.center]))
        assert inside.tolist() == [False, False, True]


@pytest.mark.parametrize(
    ("name", "euler"),
    [("torus_medium", 0), ("teapot_medium", 0), ("alarm_clock_medium", 0), ("cube_medium", 2)],
)
def test_topology_of_looped_objects(name: str, euler: int) -> None:
    assert _obj(name).mesh.euler_number == euler


def test_objects_are_deterministic_per_seed_and_vary_across_seeds() -> None:
    for family, spec in O.OBJECT_FAMILIES.items():
        size_m = spec.sizes["medium"]
        a = spec.builder(size_m, O._seed_for(family, "medium", 0))
        b = spec.builder(size_m, O._seed_for(family, "medium", 0))
        c = spec.builder(size_m, O._seed_for(family, "medium", 1))
        assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
        same_shape = a.vertices.shape == c.vertices.shape and np.allclose(a.vertices, c.vertices)
        assert not same_shape, f"{family}: seed does not change the shape"
    m0 = O.make_object("bottle", "large", seed=3).mesh
    assert np.array_equal(m0.vertices, O.make_object("bottle", "large", seed=3).mesh.vertices)


def test_make_object_returns_independent_copies() -> None:
    a = O.make_object("cube", "small")
    a.mesh.apply_translation([1.0, 0.0, 0.0])
    a.grasp_regions[0].center[:] = 5.0
    b = O.make_object("cube", "small")
    assert np.all(b.grasp_regions[0].center < 1.0)
    assert b.mesh.bounds[0, 2] == pytest.approx(0.0)
    assert b.mesh.bounds[1, 0] == pytest.approx(0.02)


def test_unknown_names_raise_one_line_errors_listing_valid_names() -> None:
    with pytest.raises(HoisynthError, match="mug_small") as info:
        O.builtin_object("teacup_medium")
    assert "\n" not in str(info.value)
    with pytest.raises(HoisynthError, match="unknown built-in object"):
        O.builtin_object("mug_huge")
    with pytest.raises(HoisynthError, match="unknown object family"):
        O.make_object("teacup")
    with pytest.raises(HoisynthError, match="unknown size"):
        O.make_object("mug", "huge")
    with pytest.raises(HoisynthError, match="seed"):
        O.make_object("mug", seed=-1)
    assert O.parse_object_name("wine_glass_small") == ("wine_glass", "small")


def test_canonical_split_mirrors_diffh2o() -> None:
    split = O.object_split()
    train, test = set(split["train"]), set(split["test"])
    assert not train & test
    assert train | test == set(ALL_NAMES)
    assert split == O.object_split(0)
    for family in ("mug", "apple", "toy_train", "elephant", "alarm_clock"):
        assert {f"{family}_{s}" for s in O.SIZE_NAMES} <= test
    for name in ("pyramid_small", "cylinder_medium", "torus_large"):
        family = name.rsplit("_", 1)[0]
        assert name in test
        assert any(n.startswith(family + "_") for n in train)  # family seen in training
    test_families = {O.parse_object_name(n)[0] for n in test}
    assert len(test_families) == 8
    assert len(test) == 5 * 3 + 3


def test_random_split_is_deterministic_disjoint_and_covering() -> None:
    a, b, c = O.object_split(7), O.object_split(7), O.object_split(8)
    assert a == b and a != c
    for split in (a, c):
        train, test = set(split["train"]), set(split["test"])
        assert not train & test and train | test == set(ALL_NAMES)
        assert len(test) == 5 * 3 + 3
    with pytest.raises(HoisynthError):
        O.object_split(-2)


def test_tube_volume_matches_the_prism_formula() -> None:
    r, length, n = 0.02, 0.3, 16
    path = np.stack([np.linspace(0, length, 5), np.zeros(5), np.zeros(5)], 1)
    tube = O._tube(path, r, sections=n)
    assert tube.is_watertight and tube.is_winding_consistent
    polygon_area = 0.5 * n * r**2 * np.sin(2 * np.pi / n)
    assert tube.volume == pytest.approx(polygon_area * length, rel=1e-9)


def test_revolve_guard_rejects_a_self_intersecting_profile() -> None:
    bowtie = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]
    with pytest.raises(MeshError):
        O._revolve(bowtie)
    solid = O._revolve([[0.0, 0.0], [0.5, 0.0], [0.5, 1.0], [0.0, 1.0]], sections=64)
    expected = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=64).volume
    assert solid.volume == pytest.approx(expected, rel=1e-9)


def test_to_object_mesh_wraps_lazily() -> None:
    from hoisynth.geometry.mesh import ObjectMesh

    wrapped = _obj("can_small").to_object_mesh()
    assert isinstance(wrapped, ObjectMesh)
    assert wrapped.name == "can_small"


def test_seed_zero_is_the_shipped_mesh_and_other_seeds_are_built() -> None:
    from hoisynth.data.builtin_meshes import load_builtin_mesh

    shipped = load_builtin_mesh("mug_small")
    obj = O.make_object("mug", "small")
    assert obj.shipped and obj.seed == O.CANONICAL_SEED == 0
    assert np.array_equal(obj.mesh.vertices, shipped.vertices)
    assert obj.to_object_mesh().fingerprint == shipped.fingerprint
    built = O.make_object("mug", "small", procedural=True)
    assert not built.shipped and built.mesh.is_watertight
    seeded = O.make_object("mug", "small", seed=2)
    assert not seeded.shipped and seeded.seed == 2
    assert not np.allclose(seeded.mesh.bounds, obj.mesh.bounds)
    # An edited copy of a shipped mesh is wrapped as what it now is, not as the shipped arrays.
    obj.mesh.apply_translation([0.0, 0.0, 0.01])
    moved = obj.to_object_mesh()
    assert moved.fingerprint != shipped.fingerprint
    assert moved.bounds[0, 2] == pytest.approx(0.01)
    assert O.make_object("mug", "small").to_object_mesh().fingerprint == shipped.fingerprint
