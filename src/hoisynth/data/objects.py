"""Procedural object library for the synthetic hand-object interaction dataset.

Every family is a function ``builder(size_m, rng) -> trimesh.Trimesh`` that returns a watertight,
consistently wound, positive-volume triangle mesh with at most :data:`MAX_FACES` faces.

Conventions (all builders, all sizes):

- Units are **metres**. ``size_m`` is the object's largest bounding-box dimension, reproduced
  exactly (the raw shape is rescaled uniformly at the end).
- The object **rests on a table top at z = 0**: the lowest vertex has z = 0, +z points up, and the
  bounding box is centred on the z axis (x and y bounding-box centre at 0).
- Shape proportions vary a little (a few percent) with ``rng``; the same seed gives the same mesh.
- Each mesh carries coarse grasp hints in ``mesh.metadata["grasp_regions"]`` (a list of
  :class:`GraspRegion`), computed from the parts the builder placed, in the final frame.

Booleans (the hollow mug, unions of parts) use the ``manifold3d`` engine through trimesh.

**Seed 0 is the shipped mesh.** The triangulation a boolean returns depends on the trimesh and
manifold3d versions (same surface, other vertices: e.g. ``mug_small`` has 484 vertices with the
versions that wrote the assets and 466 with trimesh 5.2.5 / manifold3d 4.0.0). So for the
canonical seed 0, :func:`make_object` and :func:`builtin_object` return the arrays shipped in
``assets/objects/builtin_meshes.npz`` (:mod:`hoisynth.data.builtin_meshes`), with the builder's
grasp regions: every install generates data, trains and generates from the same geometry, and the
shipped SDF grids and BPS codes (keyed by the mesh arrays) apply. Other seeds are built here; their
triangulation (not their shape) can vary with the library versions. ``procedural=True`` builds
seed 0 too (what :func:`hoisynth.pipeline.builtin_assets.write_builtin_assets` and the test that
compares the shipped meshes with the builders use).

The registry :data:`OBJECT_FAMILIES` maps family names to :class:`FamilySpec`; objects are named
``"<family>_<size>"`` (for example ``"mug_medium"``, ``"wine_glass_small"``), see
:func:`list_builtin_objects`, :func:`builtin_object` and :func:`make_object`.
:func:`object_split` gives an unseen-object train/test split in the spirit of DiffH2O.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh

from hoisynth.errors import HoisynthError, MeshError

if TYPE_CHECKING:  # the geometry module is optional for this file
    from hoisynth.geometry.mesh import ObjectMesh

MAX_FACES = 5000
"""Upper bound on the number of triangles of every procedural mesh."""

TWO_HANDED_SIZE_M = 0.20
"""Objects whose largest dimension is at least this (metres) are flagged as two-handed."""

SIZE_NAMES = ("small", "medium", "large")

Builder = Callable[[float, np.random.Generator], trimesh.Trimesh]


@dataclass(frozen=True)
class GraspRegion:
    """A coarse hint of where and how an object can be grasped (final object frame, metres).

    Attributes:
        kind: ``"handle"``, ``"side"``, ``"body"``, ``"neck"``, ``"stem"`` are *wrap* regions: the
            hand closes around a part whose long axis is ``axis``. ``"top"``, ``"rim"``, ``"edge"``
            and ``"end"`` are *approach* regions: ``axis`` is the outward surface normal along
            which the hand approaches.
        center: (3,) region centre in metres.
        axis: (3,) unit vector, see ``kind``.
        radius: wrap radius (half thickness of the part across ``axis``) or, for approach regions,
            the radius of the graspable patch, in metres.
        half_length: half the extent of the region along ``axis`` for wrap regions (metres);
            0 for approach regions.
    """

    kind: str
    center: np.ndarray
    axis: np.ndarray
    radius: float
    half_length: float = 0.0

    def transformed(self, scale: float, offset: np.ndarray) -> GraspRegion:
        """Return the region after ``p -> scale * p + offset`` (uniform scale keeps axes)."""
        return GraspRegion(
            kind=self.kind,
            center=np.asarray(self.center, dtype=np.float64) * scale + offset,
            axis=np.asarray(self.axis, dtype=np.float64),
            radius=float(self.radius * scale),
            half_length=float(self.half_length * scale),
        )


@dataclass(frozen=True)
class FamilySpec:
    """One procedural object family.

    Attributes:
        name: family name, e.g. ``"mug"``.
        builder: ``(size_m, rng) -> trimesh.Trimesh`` (see the module docstring for conventions).
        sizes: size name -> largest bounding-box dimension in metres.
        grasp_kinds: the kinds of :class:`GraspRegion` the builder emits (a quick hint).
        two_handed: the family is normally handled with two hands at any size.
        description: one line for listings.
    """

    name: str
    builder: Builder
    sizes: dict[str, float]
    grasp_kinds: tuple[str, ...]
    two_handed: bool = False
    description: str = ""


@dataclass
class ProceduralObject:
    """A built object: the mesh (metres, base on z = 0) plus grasp hints.

    Attributes:
        name: ``"<family>_<size>"``.
        family: family name.
        size_name: ``"small"``, ``"medium"`` or ``"large"``.
        size_m: largest bounding-box dimension in metres.
        mesh: the triangle mesh (watertight, outward normals).
        grasp_regions: coarse grasp hints in the mesh frame.
        two_handed: the family is two-handed or ``size_m >= TWO_HANDED_SIZE_M``.
        seed: the seed of the shape variation.
        shipped: the mesh is the shipped one (seed 0), not built with the installed libraries.
    """

    name: str
    family: str
    size_name: str
    size_m: float
    mesh: trimesh.Trimesh
    grasp_regions: list[GraspRegion] = field(default_factory=list)
    two_handed: bool = False
    seed: int = 0
    shipped: bool = False

    @property
    def caption_name(self) -> str:
        """The name captions use: the family in words, with the size unless medium
        (``"small toy train"``, ``"mug"``)."""
        family = self.family.replace("_", " ")
        return f"{self.size_name} {family}" if self.size_name != "medium" else family

    def to_object_mesh(self) -> ObjectMesh:
        """Wrap the mesh in :class:`hoisynth.geometry.mesh.ObjectMesh` (imported lazily).

        An unmodified shipped mesh gives exactly :func:`~hoisynth.data.builtin_meshes.
        load_builtin_mesh`'s arrays (same fingerprint, so the shipped SDF grid and BPS code apply).
        """
        from hoisynth.geometry.mesh import ObjectMesh

        if self.shipped:
            from hoisynth.data.builtin_meshes import load_builtin_mesh

            ref = load_builtin_mesh(self.name)
            if (
                ref is not None
                and np.array_equal(ref.vertices, self.mesh.vertices)
                and np.array_equal(ref.faces, self.mesh.faces)
            ):
                return ref
        return ObjectMesh.from_trimesh(self.mesh, name=self.name)


# ----------------------------------------------------------------------------------------------
# Geometry helpers
# ----------------------------------------------------------------------------------------------


def _jit(rng: np.random.Generator, value: float, rel: float = 0.06) -> float:
    """``value`` scaled by a random factor in ``[1 - rel, 1 + rel]`` (small shape variation)."""
    return float(value * (1.0 + rng.uniform(-rel, rel)))


def _segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> bool:
    """True if the open 2-D segments p1p2 and q1q2 properly intersect."""

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    d1, d2 = cross(q1, q2, p1), cross(q1, q2, p2)
    d3, d4 = cross(p1, p2, q1), cross(p1, p2, q2)
    return d1 * d2 < 0 and d3 * d4 < 0


def _check_profile(profile: np.ndarray) -> None:
    """Guard against revolve profiles that would give a self-intersecting solid.

    A profile (N, 2) of (radius, z) must start and end on the axis (r = 0), keep r >= 0 and,
    closed along the axis, form a simple polygon.
    """
    if profile[0, 0] != 0.0 or profile[-1, 0] != 0.0 or np.any(profile[:, 0] < 0.0):
        raise MeshError("internal: revolve profile must start/end on the axis; report this bug")
    closed = np.vstack([profile, profile[:1]])
    n = len(closed) - 1
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closing edge
            if _segments_cross(closed[i], closed[i + 1], closed[j], closed[j + 1]):
                raise MeshError(
                    "internal: self-intersecting revolve profile; report this bug with the seed"
                )


def _revolve(profile: Sequence[Sequence[float]], sections: int = 40) -> trimesh.Trimesh:
    """Solid of revolution about +z of a (radius, z) profile that starts and ends on the axis."""
    prof = np.asarray(profile, dtype=np.float64)
    _check_profile(prof)
    mesh = trimesh.creation.revolve(prof, sections=sections)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _arc(
    center: Sequence[float],
    radius: float,
    start_deg: float,
    end_deg: float,
    n: int,
    plane: str = "xz",
) -> np.ndarray:
    """(n, 3) points on a circular arc in the ``plane`` ("xz" or "xy") around ``center``."""
    ang = np.deg2rad(np.linspace(start_deg, end_deg, n))
    c = np.asarray(center, dtype=np.float64)
    pts = np.repeat(c[None], n, axis=0)
    pts[:, 0] += radius * np.cos(ang)
    if plane == "xz":
        pts[:, 2] += radius * np.sin(ang)
    else:
        pts[:, 1] += radius * np.sin(ang)
    return pts


def _tube(path: np.ndarray, radii: np.ndarray | float, sections: int = 16) -> trimesh.Trimesh:
    """A closed tube swept along an open polyline, capped with a fan at each end.

    Args:
        path: (N, 3) centre-line points, N >= 2.
        radii: (N,) tube radius at each point, or one radius.
        sections: vertices around each ring.
    """
    path = np.asarray(path, dtype=np.float64)
    n = len(path)
    r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (n,))
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    # Parallel-transport frames: no twisting along the curve, so rings never cross.
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents[0], ref)
    normal /= np.linalg.norm(normal)
    normals = np.empty_like(path)
    for i in range(n):
        normal = normal - tangents[i] * np.dot(normal, tangents[i])
        normal /= np.linalg.norm(normal)
        normals[i] = normal
    binormals = np.cross(tangents, normals)
    theta = np.linspace(0.0, 2.0 * np.pi, sections, endpoint=False)
    ring = (
        np.cos(theta)[None, :, None] * normals[:, None, :]
        + np.sin(theta)[None, :, None] * binormals[:, None, :]
    )
    verts = (path[:, None, :] + r[:, None, None] * ring).reshape(-1, 3)
    faces = []
    for i in range(n - 1):
        for j in range(sections):
            a = i * sections + j
            b = i * sections + (j + 1) % sections
            c = (i + 1) * sections + j
            d = (i + 1) * sections + (j + 1) % sections
            faces += [[a, b, d], [a, d, c]]
    start_idx, end_idx = len(verts), len(verts) + 1
    verts = np.vstack([verts, path[0], path[-1]])
    last = (n - 1) * sections
    for j in range(sections):
        faces.append([start_idx, (j + 1) % sections, j])
        faces.append([end_idx, last + j, last + (j + 1) % sections])
    mesh = trimesh.Trimesh(verts, np.asarray(faces, dtype=np.int64), process=True)
    mesh.fix_normals()
    return mesh


def _cylinder(
    radius: float, p0: Sequence[float], p1: Sequence[float], sections: int = 32
) -> trimesh.Trimesh:
    """A capped cylinder between the centres of its end caps ``p0`` and ``p1``."""
    return trimesh.creation.cylinder(
        radius=radius, segment=np.array([p0, p1], dtype=np.float64), sections=sections
    )


def _box(lo: Sequence[float], hi: Sequence[float]) -> trimesh.Trimesh:
    """An axis-aligned box spanning ``lo`` .. ``hi``."""
    lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return trimesh.creation.box(
        extents=hi_a - lo_a, transform=trimesh.transformations.translation_matrix((lo_a + hi_a) / 2)
    )


def _ellipsoid(
    center: Sequence[float], radii: Sequence[float], subdivisions: int = 2
) -> trimesh.Trimesh:
    """An ellipsoid (scaled icosphere) centred at ``center``."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    mesh.apply_scale(np.asarray(radii, dtype=np.float64))
    mesh.apply_translation(np.asarray(center, dtype=np.float64))
    return mesh


def _union(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _difference(a: trimesh.Trimesh, *b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *b], engine="manifold")


def _rot(axis: Sequence[float], deg: float, point: Sequence[float] | None = None) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(np.deg2rad(deg), axis, point)


def _finish(mesh: trimesh.Trimesh, size_m: float, regions: list[GraspRegion]) -> trimesh.Trimesh:
    """Validate, scale to ``size_m``, put the base on z = 0 and attach the grasp regions."""
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    if not mesh.is_winding_consistent:
        mesh.fix_normals()
    if mesh.volume < 0:
        mesh.invert()
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise MeshError("internal: procedural mesh is not a closed solid; report this bug")
    if len(mesh.faces) > MAX_FACES:
        raise MeshError(f"internal: procedural mesh has {len(mesh.faces)} > {MAX_FACES} faces")
    lo, hi = mesh.bounds
    scale = float(size_m / np.max(hi - lo))
    offset = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]) * scale
    mesh.apply_scale(scale)
    mesh.apply_translation(offset)
    mesh.metadata["grasp_regions"] = [g.transformed(scale, offset) for g in regions]
    return mesh


def _reg(
    kind: str,
    center: Sequence[float],
    axis: Sequence[float],
    radius: float,
    half_length: float = 0.0,
) -> GraspRegion:
    ax = np.asarray(axis, dtype=np.float64)
    return GraspRegion(
        kind,
        np.asarray(center, dtype=np.float64),
        ax / np.linalg.norm(ax),
        float(radius),
        float(half_length),
    )


X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)

# ----------------------------------------------------------------------------------------------
# Families. Each builds in arbitrary units (largest dimension about 1) and calls _finish.
# ----------------------------------------------------------------------------------------------


def build_mug(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Hollow mug: (outer cylinder + torus handle) minus an inner cylinder; genus 1."""
    h, r = 1.0, _jit(rng, 0.4)
    wall, bottom = 0.06, 0.08
    big_r, tube_r = _jit(rng, 0.3), _jit(rng, 0.055)
    # The handle ring crosses the wall (xc - big_r < r) but its hole stays outside the body.
    xc = r + 0.1
    outer = _cylinder(r, (0, 0, 0), (0, 0, h), sections=48)
    handle = trimesh.creation.torus(big_r, tube_r, major_sections=32, minor_sections=12)
    handle.apply_transform(_rot(X, 90.0))  # ring in the xz plane
    handle.apply_translation((xc, 0.0, h / 2))
    cavity = _cylinder(r - wall, (0, 0, bottom), (0, 0, h + 0.2), sections=48)
    mesh = _difference(_union(outer, handle), cavity)
    regions = [
        _reg("handle", (xc + big_r, 0, h / 2), Z, tube_r, 0.6 * big_r),
        _reg("side", (0, 0, h / 2), Z, r, h / 2),
        _reg("rim", (0, 0, h), Z, r),
    ]
    return _finish(mesh, size_m, regions)


def build_bowl(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Hollow bowl on a short foot, revolved from a closed (r, z) profile."""
    rim_r, height = 0.5, _jit(rng, 0.42)
    foot_r, foot_h, t = _jit(rng, 0.2), 0.025, 0.025
    phi = np.linspace(0.0, np.pi / 2, 12)
    outer = np.stack(
        [foot_r + (rim_r - foot_r) * np.sin(phi), foot_h + (height - foot_h) * (1 - np.cos(phi))], 1
    )
    z_in = foot_h + t
    inner_r = rim_r - t
    inner = np.stack([inner_r * np.sin(phi), z_in + (height - z_in) * (1 - np.cos(phi))], 1)[::-1]
    profile = np.vstack([[[0.0, 0.0], [foot_r, 0.0]], outer, inner[:-1], [[0.0, z_in]]])
    mesh = _revolve(profile, sections=48)
    regions = [
        _reg("rim", (0, 0, height), Z, rim_r),
        _reg("side", (0, 0, height / 2), Z, rim_r, height / 2),
    ]
    return _finish(mesh, size_m, regions)


def build_bottle(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Bottle: body, shoulder, neck and a slightly wider cap, one revolved profile."""
    rb, hb = _jit(rng, 0.17), _jit(rng, 0.6)
    rn, hs, hn = _jit(rng, 0.06), 0.8, 0.92
    rc, hc = rn * 1.2, 1.0
    phi = np.linspace(0.0, np.pi / 2, 8)
    shoulder = np.stack([rn + (rb - rn) * np.cos(phi), hb + (hs - hb) * np.sin(phi)], 1)
    profile = np.vstack(
        [
            [[0.0, 0.0], [rb * 0.92, 0.0], [rb, 0.02]],
            shoulder,
            [[rn, hn], [rc, hn], [rc, hc], [0.0, hc]],
        ]
    )
    mesh = _revolve(profile, sections=40)
    regions = [
        _reg("side", (0, 0, hb / 2), Z, rb, hb / 2),
        _reg("neck", (0, 0, (hs + hn) / 2), Z, rn, (hn - hs) / 2),
        _reg("top", (0, 0, hc), Z, rc),
    ]
    return _finish(mesh, size_m, regions)


def build_wine_glass(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Wine glass: foot, stem and a hollow bowl, one revolved profile."""
    rf, tf = _jit(rng, 0.22), 0.02
    rs, hs = _jit(rng, 0.025), _jit(rng, 0.45)
    rb, top = _jit(rng, 0.26), 1.0
    t, tb = 0.015, 0.04
    phi = np.linspace(0.0, np.pi / 2, 12)
    outer = np.stack([rs + (rb - rs) * np.sin(phi), hs + (top - hs) * (1 - np.cos(phi))], 1)
    z_in = hs + tb
    inner = np.stack([(rb - t) * np.sin(phi), z_in + (top - z_in) * (1 - np.cos(phi))], 1)[::-1]
    profile = np.vstack(
        [[[0.0, 0.0], [rf, 0.0], [rf, tf], [rs, tf + 0.05]], outer, inner[:-1], [[0.0, z_in]]]
    )
    mesh = _revolve(profile, sections=40)
    regions = [
        _reg("stem", (0, 0, (tf + hs) / 2), Z, rs, (hs - tf) / 2),
        _reg("side", (0, 0, (hs + top) / 2), Z, rb, (top - hs) / 2),
        _reg("rim", (0, 0, top), Z, rb),
    ]
    return _finish(mesh, size_m, regions)


def build_glass(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Tumbler glass: hollow, slightly tapered cylinder."""
    r0, r1, h = _jit(rng, 0.3), _jit(rng, 0.36), 1.0
    t, tb = 0.03, 0.06
    profile = [[0.0, 0.0], [r0, 0.0], [r1, h], [r1 - t, h], [r0 - t, tb], [0.0, tb]]
    mesh = _revolve(profile, sections=48)
    regions = [_reg("side", (0, 0, h / 2), Z, (r0 + r1) / 2, h / 2), _reg("rim", (0, 0, h), Z, r1)]
    return _finish(mesh, size_m, regions)


def build_can(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Drink can: cylinder with bevelled ends and a shallow recess in the lid."""
    r, h = _jit(rng, 0.33), 1.0
    profile = [
        [0.0, 0.0],
        [r * 0.85, 0.0],
        [r, 0.06],
        [r, h - 0.06],
        [r * 0.88, h],
        [r * 0.82, h - 0.02],
        [0.0, h - 0.02],
    ]
    mesh = _revolve(profile, sections=48)
    regions = [_reg("side", (0, 0, h / 2), Z, r, h / 2), _reg("top", (0, 0, h), Z, r * 0.85)]
    return _finish(mesh, size_m, regions)


def build_box(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Rectangular box with random aspect ratios."""
    ex = np.array([1.0, _jit(rng, 0.6, 0.15), _jit(rng, 0.4, 0.2)])
    mesh = _box(-ex / 2 * np.array([1, 1, 0]), ex / 2 * np.array([1, 1, 2]))
    regions = [
        _reg("side", (0, 0, ex[2] / 2), Z, ex[1] / 2, ex[2] / 2),
        _reg("top", (0, 0, ex[2]), Z, ex[1] / 2),
        _reg("end", (ex[0] / 2, 0, ex[2] / 2), X, min(ex[1], ex[2]) / 2),
    ]
    return _finish(mesh, size_m, regions)


def build_cube(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Cube with slightly chamfered corners (random chamfer), as a convex hull."""
    c = _jit(rng, 0.06, 0.3)
    pts = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            for sz in (-1, 1):
                corner = np.array([sx, sy, sz]) * 0.5
                for k in range(3):
                    p = corner.copy()
                    p[k] -= np.sign(corner[k]) * c
                    pts.append(p)
    mesh = trimesh.convex.convex_hull(np.asarray(pts))
    regions = [_reg("side", (0, 0, 0), Z, 0.5, 0.5), _reg("top", (0, 0, 0.5), Z, 0.5)]
    return _finish(mesh, size_m, regions)


def build_cylinder(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Solid upright cylinder."""
    r, h = _jit(rng, 0.3, 0.15), 1.0
    mesh = _cylinder(r, (0, 0, 0), (0, 0, h), sections=48)
    regions = [_reg("side", (0, 0, h / 2), Z, r, h / 2), _reg("top", (0, 0, h), Z, r)]
    return _finish(mesh, size_m, regions)


def build_sphere(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Sphere, very slightly ellipsoidal (random per-axis radii within 3 %)."""
    radii = [_jit(rng, 0.5, 0.03) for _ in range(3)]
    mesh = _ellipsoid((0, 0, 0), radii, subdivisions=3)
    regions = [
        _reg("body", (0, 0, 0), Z, max(radii), radii[2]),
        _reg("top", (0, 0, radii[2]), Z, radii[0] * 0.5),
    ]
    return _finish(mesh, size_m, regions)


def build_torus(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Torus lying flat on the table (axis +z)."""
    big_r, tube_r = 0.36, _jit(rng, 0.12, 0.15)
    mesh = trimesh.creation.torus(big_r, tube_r, major_sections=40, minor_sections=16)
    regions = [
        _reg("handle", (big_r, 0, 0), Y, tube_r, 0.3 * big_r),
        _reg("top", (0, 0, tube_r), Z, big_r + tube_r),
    ]
    return _finish(mesh, size_m, regions)


def build_pyramid(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Square pyramid on its base."""
    half, h = 0.5, _jit(rng, 0.75, 0.1)
    pts = np.array(
        [[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0], [0, 0, h]]
    )
    mesh = trimesh.convex.convex_hull(pts)
    regions = [
        _reg("side", (0, 0, h / 3), Z, half * 2 / 3, h / 3),
        _reg("top", (0, 0, h), Z, 0.1 * half),
    ]
    return _finish(mesh, size_m, regions)


def build_cone(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Upright cone."""
    r, h = _jit(rng, 0.35, 0.12), 1.0
    mesh = trimesh.creation.cone(radius=r, height=h, sections=48)
    regions = [_reg("side", (0, 0, h / 3), Z, r * 2 / 3, h / 3), _reg("top", (0, 0, h), Z, 0.1 * r)]
    return _finish(mesh, size_m, regions)


def build_banana(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Banana-like bar: a tapered circle swept along an upward arc, with pointed caps."""
    bend_r, span = 1.0, _jit(rng, 75.0, 0.1)
    path = _arc((0, 0, bend_r), bend_r, -90 - span / 2, -90 + span / 2, 36)
    s = np.linspace(0.0, 1.0, len(path))
    r_max = _jit(rng, 0.12)
    radii = r_max * (0.3 + 0.7 * np.sin(np.pi * s) ** 0.6)
    mesh = _tube(path, radii, sections=20)
    mid = path[len(path) // 2]
    regions = [_reg("body", mid, X, r_max, 0.25 * np.ptp(path[:, 0]))]
    return _finish(mesh, size_m, regions)


def build_plate(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Flat plate: a disc base with a low sloping rim."""
    rim_r, rb = 0.5, _jit(rng, 0.3)
    h, t = _jit(rng, 0.075, 0.2), 0.02
    profile = [
        [0.0, 0.0],
        [rb, 0.0],
        [rim_r, h - t],
        [rim_r, h],
        [rim_r - t, h],
        [rb - t, t],
        [0.0, t],
    ]
    mesh = _revolve(profile, sections=64)
    regions = [_reg("edge", (rim_r, 0, h - t / 2), X, 0.1), _reg("rim", (0, 0, h), Z, rim_r)]
    return _finish(mesh, size_m, regions)


def build_stick(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Wand / stick: a long capsule lying along x."""
    r = _jit(rng, 0.045, 0.15)
    mesh = trimesh.creation.capsule(height=1.0 - 2 * r, radius=r, count=[24, 12])
    mesh.apply_transform(_rot(Y, 90.0))
    regions = [
        _reg("handle", (-0.25, 0, 0), X, r, 0.2),
        _reg("body", (0.2, 0, 0), X, r, 0.25),
        _reg("end", (0.5, 0, 0), X, r),
    ]
    return _finish(mesh, size_m, regions)


def build_hammer(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Hammer: a handle along x and a cylindrical head along y, both resting on the table."""
    rh, head_r = _jit(rng, 0.05), _jit(rng, 0.075)
    head_len = _jit(rng, 0.35)
    handle = _cylinder(rh, (0.0, 0, rh), (0.9, 0, rh), sections=24)
    head = _cylinder(head_r, (0.9, -head_len / 2, head_r), (0.9, head_len / 2, head_r), 32)
    mesh = _union(handle, head)
    regions = [
        _reg("handle", (0.3, 0, rh), X, rh, 0.25),
        _reg("body", (0.9, 0, head_r), Y, head_r, head_len / 2),
    ]
    return _finish(mesh, size_m, regions)


def build_spatula(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Spatula: round handle along x joined to a thin flat blade lying on the table."""
    rh, blade_w, blade_t = _jit(rng, 0.04), _jit(rng, 0.22), 0.015
    handle = _cylinder(rh, (0.0, 0, rh), (0.6, 0, rh), sections=24)
    blade = _box((0.55, -blade_w / 2, 0.0), (1.0, blade_w / 2, blade_t))
    mesh = _union(handle, blade)
    regions = [
        _reg("handle", (0.25, 0, rh), X, rh, 0.2),
        _reg("top", (0.78, 0, blade_t), Z, blade_w / 2),
    ]
    return _finish(mesh, size_m, regions)


def build_flashlight(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Flashlight lying along x: a tube body with a flared head (revolved profile)."""
    rb, rhead = _jit(rng, 0.09), _jit(rng, 0.14)
    profile = [
        [0.0, 0.0],
        [rb * 0.9, 0.0],
        [rb, 0.03],
        [rb, 0.65],
        [rhead, 0.8],
        [rhead, 1.0],
        [rhead * 0.85, 1.0],
        [rhead * 0.85, 0.985],
        [0.0, 0.985],
    ]
    mesh = _revolve(profile, sections=40)
    mesh.apply_transform(_rot(Y, 90.0))  # axis +z -> +x
    regions = [_reg("handle", (0.33, 0, 0), X, rb, 0.3), _reg("end", (0, 0, 0), -np.array(X), rb)]
    return _finish(mesh, size_m, regions)


def build_apple(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Apple-like: a revolved, top-heavy round profile with dimples at both poles, plus a stem."""
    theta = np.linspace(0.0, np.pi, 28)
    widen = _jit(rng, 0.1, 0.3)
    dimple_top, dimple_bot = _jit(rng, 0.09), _jit(rng, 0.05)
    r = 0.5 * np.sin(theta) * (1.0 - widen * np.cos(theta))
    z = -0.46 * np.cos(theta)
    z += dimple_bot * np.exp(-((theta / 0.35) ** 2))
    z -= dimple_top * np.exp(-(((np.pi - theta) / 0.35) ** 2))
    r[0], r[-1] = 0.0, 0.0
    mesh = _revolve(np.stack([r, z], 1), sections=40)
    top = z[-1]
    stem = _cylinder(0.018, (0, 0, top - 0.05), (0.02, 0, top + 0.12), sections=12)
    mesh = _union(mesh, stem)
    regions = [_reg("body", (0, 0, 0), Z, float(r.max()), 0.4), _reg("top", (0, 0, top), Z, 0.2)]
    return _finish(mesh, size_m, regions)


def build_teapot(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Teapot-like: revolved body, lid knob, tapered spout and a loop handle (genus 1)."""
    rbody, hbody = _jit(rng, 0.4), 0.6
    zc, half = 0.3, 0.32
    zs = np.linspace(0.0, 0.58, 16)
    rs = rbody * np.sqrt(np.clip(1.0 - ((zs - zc) / half) ** 2, 0.0, None))
    profile = np.vstack([[[0.0, 0.0]], np.stack([rs, zs], 1), [[0.0, 0.58]]])
    body = _revolve(profile, sections=40)
    knob = _ellipsoid((0, 0, 0.6), (0.06, 0.06, 0.06), subdivisions=2)
    spout_path = np.array([[0.2, 0, 0.18], [0.42, 0, 0.28], [0.56, 0, 0.42], [0.64, 0, 0.54]])
    spout = _tube(spout_path, np.linspace(0.075, 0.035, 4), sections=16)
    hx = -(rbody - 0.02)
    hr, tube_r = _jit(rng, 0.17), 0.045
    arc = _arc((hx, 0, zc), hr, 90, 270, 18)
    path = np.vstack([[[hx + 0.14, 0, zc + hr]], arc, [[hx + 0.14, 0, zc - hr]]])
    handle = _tube(path, tube_r, sections=14)
    mesh = _union(body, knob, spout, handle)
    regions = [
        _reg("handle", (hx - hr, 0, zc), Z, tube_r, 0.5 * hr),
        _reg("side", (0, 0, zc), Z, rbody, hbody / 2),
        _reg("top", (0, 0, 0.66), Z, 0.06),
    ]
    return _finish(mesh, size_m, regions)


def build_toy_train(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Toy locomotive: chassis and cab boxes, boiler and chimney cylinders, six wheels."""
    w = _jit(rng, 0.36)
    wheel_r = _jit(rng, 0.1)
    chassis = _box((-0.5, -w / 2, wheel_r), (0.5, w / 2, wheel_r + 0.12))
    cab_h = _jit(rng, 0.32)
    cab = _box((-0.5, -w / 2, wheel_r + 0.1), (-0.18, w / 2, wheel_r + 0.1 + cab_h))
    boiler_r = 0.14
    bz = wheel_r + 0.1 + boiler_r
    boiler = _cylinder(boiler_r, (-0.2, 0, bz), (0.46, 0, bz), sections=32)
    chimney = _cylinder(0.05, (0.3, 0, bz), (0.3, 0, bz + boiler_r + 0.12), sections=20)
    wheels = [
        _cylinder(wheel_r, (x, sy * w / 2 - 0.03, wheel_r), (x, sy * w / 2 + 0.03, wheel_r), 24)
        for x in (-0.34, 0.0, 0.32)
        for sy in (-1, 1)
    ]
    mesh = _union(chassis, cab, boiler, chimney, *wheels)
    regions = [
        _reg("body", (0.13, 0, bz), X, boiler_r, 0.3),
        _reg("top", (-0.34, 0, wheel_r + 0.1 + cab_h), Z, 0.15),
        _reg("side", (0, 0, wheel_r + 0.06), X, w / 2, 0.45),
    ]
    return _finish(mesh, size_m, regions)


def build_binoculars(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Binoculars lying flat: two barrels along x, two eyepieces and a bridge."""
    rb, sep = _jit(rng, 0.16), _jit(rng, 0.21)
    length = 0.7
    barrels = [_cylinder(rb, (0.0, sy * sep, rb), (length, sy * sep, rb), 32) for sy in (-1, 1)]
    eyes = [_cylinder(0.09, (-0.25, sy * sep, rb), (0.05, sy * sep, rb), 24) for sy in (-1, 1)]
    bridge = _box((0.15, -sep, rb - 0.06), (0.55, sep, rb + 0.06))
    mesh = _union(*barrels, *eyes, bridge)
    regions = [_reg("side", (length / 2, sy * sep, rb), X, rb, length / 2) for sy in (-1, 1)]
    return _finish(mesh, size_m, regions)


def build_stapler(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Stapler: base plate, slightly raised top arm and a hinge cylinder at the back."""
    w = _jit(rng, 0.24)
    base = _box((-0.5, -w / 2, 0.0), (0.5, w / 2, 0.07))
    arm = _box((-0.5, -w * 0.45, 0.1), (0.45, w * 0.45, 0.22))
    arm.apply_transform(_rot(Y, -_jit(rng, 4.0, 0.3), point=(-0.45, 0, 0.12)))
    hinge = _cylinder(0.08, (-0.45, -w * 0.45, 0.12), (-0.45, w * 0.45, 0.12), 24)
    mesh = _union(base, arm, hinge)
    regions = [
        _reg("top", (0.1, 0, 0.24), Z, w * 0.45),
        _reg("body", (0.0, 0, 0.12), X, w / 2, 0.45),
    ]
    return _finish(mesh, size_m, regions)


def build_alarm_clock(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Twin-bell alarm clock: disc body facing -y, two bells, two feet and a top loop handle."""
    r, depth = _jit(rng, 0.4), _jit(rng, 0.25)
    zc = 0.45
    body = _cylinder(r, (0, -depth / 2, zc), (0, depth / 2, zc), sections=40)
    bx = 0.62 * r
    bell_z = zc + np.sqrt(r**2 - bx**2) + 0.03
    bells = [_ellipsoid((sx * bx, 0, bell_z), (0.14, 0.14, 0.14), 2) for sx in (-1, 1)]
    feet = [_cylinder(0.05, (sx * bx, 0, 0.0), (sx * bx, 0, zc - 0.2), 16) for sx in (-1, 1)]
    loop_path = _arc((0, 0, zc + r - 0.06), 0.13, 180, 0, 14)
    loop = _tube(loop_path, 0.03, sections=12)
    mesh = _union(body, *bells, *feet, loop)
    regions = [
        _reg("handle", (0, 0, zc + r + 0.07), X, 0.03, 0.06),
        _reg("side", (0, 0, zc), Y, r, depth / 2),
    ]
    return _finish(mesh, size_m, regions)


def build_elephant(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Elephant figurine: ellipsoid body, four legs, head, ears, a curled trunk and a tail."""
    bl, bh = _jit(rng, 0.5), _jit(rng, 0.3)
    body_z = 0.45 + bh * 0.4
    body = _ellipsoid((0, 0, body_z), (bl, 0.28, bh), subdivisions=3)
    legs = [
        _cylinder(0.085, (sx * bl * 0.55, sy * 0.14, 0.0), (sx * bl * 0.55, sy * 0.14, body_z), 16)
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    hx, hz = bl + 0.05, body_z + 0.15
    head = _ellipsoid((hx, 0, hz), (0.2, 0.19, 0.2), subdivisions=2)
    ears = [_ellipsoid((hx - 0.06, sy * 0.19, hz + 0.02), (0.04, 0.16, 0.18), 2) for sy in (-1, 1)]
    trunk_path = _arc((hx + 0.12, 0, hz - 0.05), 0.2, 90, -40, 14)
    trunk = _tube(trunk_path[2:], np.linspace(0.08, 0.035, len(trunk_path) - 2), sections=14)
    tail = _tube(np.array([[-bl + 0.05, 0, body_z], [-bl - 0.1, 0, body_z - 0.15]]), 0.02, 10)
    mesh = _union(body, *legs, head, *ears, trunk, tail)
    regions = [
        _reg("body", (0, 0, body_z), X, 0.28, bl * 0.6),
        _reg("top", (0, 0, body_z + bh), Z, 0.2),
    ]
    return _finish(mesh, size_m, regions)


def build_headphones(size_m: float, rng: np.random.Generator) -> trimesh.Trimesh:
    """Over-ear headphones standing on their cups: a head band arc joining two ear cups."""
    band_r, cup_r = _jit(rng, 0.42), _jit(rng, 0.17)
    cup_t, zc = 0.12, cup_r
    cups = [
        _cylinder(cup_r, (sx * (band_r - cup_t / 2), 0, zc), (sx * (band_r + cup_t / 2), 0, zc), 32)
        for sx in (-1, 1)
    ]
    band = _tube(_arc((0, 0, zc + 0.1), band_r, 0, 180, 30), 0.035, sections=12)
    # Extend the band ends down into the cups so the union is one solid.
    stubs = [
        _cylinder(0.035, (sx * band_r, 0, zc), (sx * band_r, 0, zc + 0.12), 12) for sx in (-1, 1)
    ]
    mesh = _union(*cups, band, *stubs)
    regions = [
        _reg("handle", (0, 0, zc + 0.1 + band_r), X, 0.035, 0.15),
        *[_reg("side", (sx * band_r, 0, zc), X, cup_r, cup_t / 2) for sx in (-1, 1)],
    ]
    return _finish(mesh, size_m, regions)


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------


def _sizes(small: float, medium: float, large: float) -> dict[str, float]:
    return {"small": small, "medium": medium, "large": large}


def _spec(name: str, builder: Builder, sizes: dict[str, float], two: bool = False) -> FamilySpec:
    doc = (builder.__doc__ or "").strip().splitlines()[0]
    return FamilySpec(name, builder, sizes, _GRASP_KINDS[name], two, doc)


_GRASP_KINDS: dict[str, tuple[str, ...]] = {
    "mug": ("handle", "side", "rim"),
    "bowl": ("rim", "side"),
    "bottle": ("side", "neck", "top"),
    "wine_glass": ("stem", "side", "rim"),
    "glass": ("side", "rim"),
    "can": ("side", "top"),
    "box": ("side", "top", "end"),
    "cube": ("side", "top"),
    "cylinder": ("side", "top"),
    "sphere": ("body", "top"),
    "torus": ("handle", "top"),
    "pyramid": ("side", "top"),
    "cone": ("side", "top"),
    "banana": ("body",),
    "plate": ("edge", "rim"),
    "stick": ("handle", "body", "end"),
    "hammer": ("handle", "body"),
    "spatula": ("handle", "top"),
    "flashlight": ("handle", "end"),
    "apple": ("body", "top"),
    "teapot": ("handle", "side", "top"),
    "toy_train": ("body", "top", "side"),
    "binoculars": ("side",),
    "stapler": ("top", "body"),
    "alarm_clock": ("handle", "side"),
    "elephant": ("body", "top"),
    "headphones": ("handle", "side"),
}

OBJECT_FAMILIES: dict[str, FamilySpec] = {
    s.name: s
    for s in [
        _spec("mug", build_mug, _sizes(0.08, 0.10, 0.13)),
        _spec("bowl", build_bowl, _sizes(0.12, 0.16, 0.22), two=True),
        _spec("bottle", build_bottle, _sizes(0.15, 0.21, 0.25)),
        _spec("wine_glass", build_wine_glass, _sizes(0.14, 0.18, 0.22)),
        _spec("glass", build_glass, _sizes(0.08, 0.11, 0.15)),
        _spec("can", build_can, _sizes(0.08, 0.12, 0.16)),
        _spec("box", build_box, _sizes(0.08, 0.14, 0.22)),
        _spec("cube", build_cube, _sizes(0.04, 0.06, 0.09)),
        _spec("cylinder", build_cylinder, _sizes(0.06, 0.10, 0.16)),
        _spec("sphere", build_sphere, _sizes(0.04, 0.07, 0.11)),
        _spec("torus", build_torus, _sizes(0.07, 0.11, 0.16)),
        _spec("pyramid", build_pyramid, _sizes(0.05, 0.08, 0.12)),
        _spec("cone", build_cone, _sizes(0.06, 0.10, 0.15)),
        _spec("banana", build_banana, _sizes(0.14, 0.18, 0.22)),
        _spec("plate", build_plate, _sizes(0.14, 0.20, 0.25), two=True),
        _spec("stick", build_stick, _sizes(0.12, 0.18, 0.25)),
        _spec("hammer", build_hammer, _sizes(0.15, 0.20, 0.25)),
        _spec("spatula", build_spatula, _sizes(0.16, 0.21, 0.25)),
        _spec("flashlight", build_flashlight, _sizes(0.10, 0.16, 0.22)),
        _spec("apple", build_apple, _sizes(0.06, 0.08, 0.10)),
        _spec("teapot", build_teapot, _sizes(0.14, 0.18, 0.22)),
        _spec("toy_train", build_toy_train, _sizes(0.10, 0.15, 0.20)),
        _spec("binoculars", build_binoculars, _sizes(0.10, 0.13, 0.16), two=True),
        _spec("stapler", build_stapler, _sizes(0.10, 0.15, 0.20)),
        _spec("alarm_clock", build_alarm_clock, _sizes(0.08, 0.11, 0.14)),
        _spec("elephant", build_elephant, _sizes(0.08, 0.12, 0.16)),
        _spec("headphones", build_headphones, _sizes(0.15, 0.18, 0.21), two=True),
    ]
}
"""Family name -> :class:`FamilySpec`. Sizes are the largest bounding-box dimension in metres."""


def list_builtin_objects() -> list[str]:
    """All ``"<family>_<size>"`` names, family by family in registry order, small to large."""
    return [f"{f}_{s}" for f, spec in OBJECT_FAMILIES.items() for s in spec.sizes]


def _seed_for(family: str, size_name: str, seed: int) -> np.random.Generator:
    # crc32 instead of hash(): stable across processes, so a seed means the same mesh everywhere.
    key = zlib.crc32(f"{family}/{size_name}".encode())
    return np.random.default_rng([int(seed), key])


CANONICAL_SEED = 0
"""The seed whose meshes ship in the package (the built-in objects proper)."""


@functools.lru_cache(maxsize=512)
def _build_cached(family: str, size_name: str, seed: int) -> trimesh.Trimesh:
    """Run the builder with the installed trimesh/manifold3d (every seed, seed 0 included)."""
    spec = OBJECT_FAMILIES[family]
    return spec.builder(spec.sizes[size_name], _seed_for(family, size_name, seed))


@functools.lru_cache(maxsize=128)
def _shipped_cached(family: str, size_name: str) -> trimesh.Trimesh | None:
    """The shipped seed-0 mesh with the builder's grasp regions (None if not shipped).

    The regions come from the builder's rng draws and part placement, moved into the final frame
    by :func:`_finish`'s scale and offset. That frame is defined by the mesh's bounding box (size,
    centred on the z axis, base at 0), which a boolean's re-triangulation does not move (the extreme
    vertices are the primitives' own: 0 difference over the 81 objects between the versions that
    wrote the assets and trimesh 5.2.5 / manifold3d 4.0.0), so they fit the shipped mesh.
    """
    from hoisynth.data.builtin_meshes import load_builtin_mesh

    shipped = load_builtin_mesh(f"{family}_{size_name}")
    if shipped is None:
        return None
    built = _build_cached(family, size_name, CANONICAL_SEED)
    mesh = trimesh.Trimesh(np.array(shipped.vertices), np.array(shipped.faces), process=False)
    mesh.metadata["grasp_regions"] = built.metadata["grasp_regions"]
    return mesh


def make_object(
    family: str, size: str = "medium", seed: int = 0, *, procedural: bool = False
) -> ProceduralObject:
    """One built-in object: the shipped mesh for seed 0, otherwise built (see the module doc).

    Args:
        family: a key of :data:`OBJECT_FAMILIES`.
        size: ``"small"``, ``"medium"`` or ``"large"``.
        seed: seed of the small random shape variation (same seed, same mesh). Seed 0
            (:data:`CANONICAL_SEED`) is the mesh shipped in the package.
        procedural: build the mesh with the installed libraries even for seed 0 (to regenerate
            or check the shipped assets).

    Returns:
        A :class:`ProceduralObject`; its mesh is a fresh copy the caller may modify.
    """
    if family not in OBJECT_FAMILIES:
        raise HoisynthError(
            f"unknown object family {family!r}; use one of {', '.join(sorted(OBJECT_FAMILIES))}"
        )
    spec = OBJECT_FAMILIES[family]
    if size not in spec.sizes:
        raise HoisynthError(
            f"unknown size {size!r} for family {family!r}; use one of {', '.join(spec.sizes)}"
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise HoisynthError(f"object seed must be a non-negative integer, got {seed!r}")
    cached = None if procedural or seed != CANONICAL_SEED else _shipped_cached(family, size)
    shipped = cached is not None
    if cached is None:
        cached = _build_cached(family, size, int(seed))
    mesh = cached.copy()
    # Copy the region arrays too: callers must not be able to edit the cached object.
    regions = [
        dataclasses.replace(g, center=g.center.copy(), axis=g.axis.copy())
        for g in cached.metadata["grasp_regions"]
    ]
    mesh.metadata["grasp_regions"] = regions
    size_m = spec.sizes[size]
    return ProceduralObject(
        name=f"{family}_{size}",
        family=family,
        size_name=size,
        size_m=size_m,
        mesh=mesh,
        grasp_regions=regions,
        two_handed=spec.two_handed or size_m >= TWO_HANDED_SIZE_M,
        seed=int(seed),
        shipped=shipped,
    )


def parse_object_name(name: str) -> tuple[str, str]:
    """Split ``"<family>_<size>"`` into (family, size); raises HoisynthError if unknown."""
    family, _, size = str(name).rpartition("_")
    if family in OBJECT_FAMILIES and size in OBJECT_FAMILIES[family].sizes:
        return family, size
    names = list_builtin_objects()
    examples = ", ".join(names[i] for i in range(0, len(names), max(1, len(names) // 6)))
    raise HoisynthError(
        f"unknown built-in object {name!r}; use '<family>_<small|medium|large>', e.g. {examples} "
        "(all names: hoisynth.data.objects.list_builtin_objects())"
    )


def builtin_object(name: str, seed: int = 0, *, procedural: bool = False) -> ProceduralObject:
    """A built-in object by name, e.g. ``builtin_object("mug_medium")``: the shipped mesh for
    seed 0 (unless ``procedural``), see :func:`make_object`."""
    family, size = parse_object_name(name)
    return make_object(family, size, seed, procedural=procedural)


# ----------------------------------------------------------------------------------------------
# Unseen-object split
# ----------------------------------------------------------------------------------------------

TEST_FAMILIES: tuple[str, ...] = ("mug", "apple", "toy_train", "elephant", "alarm_clock")
"""Families held out entirely by ``object_split(seed=0)``: DiffH2O's unseen GRAB objects apple,
mug, train, elephant and alarm clock."""

TEST_SIZES: tuple[str, ...] = ("pyramid_small", "cylinder_medium", "torus_large")
"""Single sizes held out by ``object_split(seed=0)`` from families otherwise in training,
mirroring DiffH2O's "small pyramid, medium cylinder, large torus"."""


def object_split(seed: int = 0) -> dict[str, list[str]]:
    """Unseen-object train/test split of :func:`list_builtin_objects`.

    ``seed=0`` is the canonical split mirroring DiffH2O's unseen-object GRAB split: test holds out
    every size of :data:`TEST_FAMILIES` plus the sizes in :data:`TEST_SIZES` (their families stay
    in training with their other sizes). Any other seed draws, with ``numpy.random.default_rng(
    seed)``, 5 whole families and one size from each of 3 further families, so the split is
    deterministic per seed. The two lists are disjoint, sorted and together cover all names.

    Returns:
        ``{"train": [...], "test": [...]}`` of ``"<family>_<size>"`` names.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise HoisynthError(f"split seed must be a non-negative integer, got {seed!r}")
    families = list(OBJECT_FAMILIES)
    if seed == 0:
        held_families, held_sizes = set(TEST_FAMILIES), set(TEST_SIZES)
    else:
        rng = np.random.default_rng(int(seed))
        order = [families[i] for i in rng.permutation(len(families))]
        held_families = set(order[:5])
        held_sizes = set()
        for fam in order[5:8]:
            sizes = list(OBJECT_FAMILIES[fam].sizes)
            held_sizes.add(f"{fam}_{sizes[int(rng.integers(len(sizes)))]}")
    test, train = [], []
    for name in list_builtin_objects():
        family, _ = parse_object_name(name)
        (test if family in held_families or name in held_sizes else train).append(name)
    return {"train": sorted(train), "test": sorted(test)}


def family_summary() -> list[dict[str, Any]]:
    """One dict per family (name, sizes in metres, grasp kinds, two_handed, description)."""
    return [
        {
            "family": s.name,
            "sizes_m": dict(s.sizes),
            "grasp_kinds": list(s.grasp_kinds),
            "two_handed": s.two_handed,
            "description": s.description,
        }
        for s in OBJECT_FAMILIES.values()
    ]
