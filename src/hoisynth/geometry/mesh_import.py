"""Importing meshes made by others: units, scale, up axis, a graspable size, and repair.

A mesh file from another project says nothing about its units, often has y up, and is often open
(a missing cap, holes around a handle) or made of overlapping parts. :func:`import_mesh` turns
such a file into an :class:`~hoisynth.geometry.mesh.ObjectMesh` (closed, metres, z-up) with the
:class:`MeshImportOptions` (the CLI's ``--units``, ``--scale``, ``--up``, ``--repair``) and
reports what it did (:class:`MeshReport`). Bad input is refused with one line that names the
problem and the fix:

- **Size.** An object must be graspable: its largest bounding-box extent, after units and scale,
  between :data:`GRASPABLE_MIN_M` and :data:`GRASPABLE_MAX_M` (3 to 60 cm; the built-in objects
  the shipped model was trained on span 4 to 25 cm). ``units="auto"`` picks metres, centimetres
  or millimetres only when exactly one of them gives a graspable size; otherwise, and whenever the
  size is outside the range, the error gives the size and the ``--scale`` factor that makes it a
  :data:`SUGGESTED_SIZE_M` object (it only names a unit when that unit gives a graspable size).
- **Up axis.** hoisynth's world is z-up; ``up="y"`` turns a y-up file (glTF by specification, many
  .obj exports) so that its +y points up and its +z towards the person (-y). Which way is up is
  not detected: the geometry cannot tell a lying banana from a fallen bottle, so a glTF file
  imported with ``up="z"`` gets a note instead.
- **Repair.** With ``repair=True`` an open mesh is closed. Holes bounded by simple boundary loops
  are filled (one fan of triangles per hole, around the loop's centroid); anything else (edges
  shared by more than two faces, pinched boundaries, inconsistent orientation) is remeshed: the
  zero level set of a signed distance grid, whose sign is the generalized winding number (robust
  to holes and overlapping parts, libigl) and whose magnitude is the distance to the original
  surface, extracted by marching cubes (scikit-image). :attr:`MeshReport.repair` says what changed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoisynth.errors import MeshError
from hoisynth.geometry.mesh import (
    ObjectMesh,
    Units,
    UpAxis,
    _checked_arrays,
    _cleaned_trimesh,
    _edge_counts,
)

if TYPE_CHECKING:
    import trimesh

#: Graspable range of an object's largest bounding-box extent, metres (after units and scale).
GRASPABLE_MIN_M = 0.03
GRASPABLE_MAX_M = 0.60

#: The size (largest extent) a suggested ``--scale`` aims at: between the median built-in
#: training object (15 cm) and the median unseen test object (10 cm).
SUGGESTED_SIZE_M = 0.12

#: Largest extents of the built-in objects the shipped model was trained on (metres).
TRAINED_MIN_M = 0.04
TRAINED_MAX_M = 0.25

#: Metres per file unit.
UNIT_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: Remeshing grid: cells along the largest extent, and at most this many grid points.
REMESH_CELLS = 48
REMESH_MAX_POINTS = 200_000

_RANGE = f"{GRASPABLE_MIN_M * 100:g}-{GRASPABLE_MAX_M * 100:g} cm largest extent"


@dataclass(frozen=True)
class MeshImportOptions:
    """How to read a mesh file (the CLI's ``--units``, ``--scale``, ``--up``, ``--repair``).

    Attributes:
        units: unit of the file's coordinates: ``"m"``, ``"cm"``, ``"mm"``, or ``"auto"`` (the one
            unit that gives a graspable size; refused when none or several do). With ``scale``
            given, ``"auto"`` means metres.
        scale: factor applied after the unit conversion (e.g. 0.05 turns a 1.65 m duck into an
            8.3 cm one); None for none.
        up: the file's up axis, ``"z"`` (hoisynth's) or ``"y"`` (turned so +y points up).
        repair: close an open or non-manifold mesh (hole filling, else remeshing) instead of
            refusing it; coincident vertices are always welded, degenerate and duplicate faces
            dropped and the winding fixed.
        max_faces: refuse meshes with more faces (queries and SDF grids get slow).
    """

    units: Units = "auto"
    scale: float | None = None
    up: UpAxis = "z"
    repair: bool = False
    max_faces: int = 200_000

    def __post_init__(self) -> None:
        if self.units not in ("auto", *UNIT_METRES):
            raise MeshError(f"unknown units {self.units!r}; use auto, m, cm or mm")
        if self.scale is not None:
            ok = isinstance(self.scale, int | float) and not isinstance(self.scale, bool)
            if not ok or not (np.isfinite(self.scale) and self.scale > 0):
                raise MeshError(f"scale must be a positive number, got {self.scale!r}")
        if self.up not in ("z", "y"):
            raise MeshError(f"unknown up axis {self.up!r}; use z or y")
        if not isinstance(self.repair, bool):
            raise MeshError(f"repair must be True or False, got {self.repair!r}")
        if not (isinstance(self.max_faces, int) and self.max_faces > 0):
            raise MeshError(f"max_faces must be a positive integer, got {self.max_faces!r}")

    def replace(self, **changes: Any) -> MeshImportOptions:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def is_default(self) -> bool:
        """True when every field has its default value."""
        return self == MeshImportOptions()


@dataclass(frozen=True)
class SizeDecision:
    """The units and scale a file is read with (see :func:`resolve_size`)."""

    units: str
    scale: float
    auto: bool

    @property
    def factor(self) -> float:
        """Metres per file unit."""
        return UNIT_METRES[self.units] * self.scale


@dataclass(frozen=True)
class MeshReport:
    """What :func:`import_mesh` did to a file."""

    name: str
    units: str
    units_auto: bool
    scale: float
    up: str
    file_extent: float
    repair: str | None
    notes: tuple[str, ...]

    def describe(self) -> str:
        """One line: units (and how they were chosen), scale, up axis."""
        how = " (auto: the only unit giving a graspable size)" if self.units_auto else ""
        return (
            f"read with units {self.units}{how}, scale {self.scale:g}, up {self.up} "
            f"(largest extent {self.file_extent:.4g} in the file)"
        )


@dataclass(frozen=True)
class ImportedMesh:
    """An imported mesh and its report."""

    mesh: ObjectMesh
    report: MeshReport


def format_length(metres: float) -> str:
    """A length for messages: ``1.65 m``, ``8.25 cm``, ``4.2 mm``."""
    if metres >= 1.0:
        return f"{metres:.3g} m"
    if metres >= 0.01:
        return f"{metres * 100:.3g} cm"
    return f"{metres * 1000:.3g} mm"


def is_graspable(largest_extent_m: float) -> bool:
    """Whether an object of this largest extent (metres) is in the graspable range."""
    return GRASPABLE_MIN_M <= largest_extent_m <= GRASPABLE_MAX_M


def suggest_scale(size_m: float, scale: float = 1.0) -> float:
    """The factor (two significant digits) that turns a ``size_m`` object read with ``scale``
    into a :data:`SUGGESTED_SIZE_M` one."""
    return float(f"{scale * SUGGESTED_SIZE_M / size_m:.2g}")


def resolve_size(file_extent: float, name: str, options: MeshImportOptions) -> SizeDecision:
    """Units and scale for a mesh whose largest extent is ``file_extent`` file units.

    Raises:
        MeshError: the size is not graspable with the given units/scale, or ``units="auto"``
            finds no unit or several units giving a graspable size. The message gives the size
            and the ``--scale`` (or the one ``--units``) that fixes it.
    """
    if not (np.isfinite(file_extent) and file_extent > 0):
        raise MeshError(f"mesh '{name}' is flat (zero extent); pass a solid, closed object")
    target = format_length(SUGGESTED_SIZE_M)
    if options.units == "auto" and options.scale is None:
        fits = [u for u, m in UNIT_METRES.items() if is_graspable(file_extent * m)]
        if len(fits) == 1:
            return SizeDecision(fits[0], 1.0, auto=True)
        sizes = [format_length(file_extent * m) for m in UNIT_METRES.values()]
        if fits:
            each = " or ".join(
                f"{format_length(file_extent * UNIT_METRES[u])} in {u}" for u in fits
            )
            raise MeshError(
                f"mesh '{name}' is {file_extent:.3g} file units across (largest extent): {each}, "
                f"{'both' if len(fits) == 2 else 'all'} graspable ({_RANGE}); "
                f"say which with --units {' or --units '.join(fits)}"
            )
        raise MeshError(
            f"mesh '{name}' is {file_extent:.3g} file units across (largest extent): "
            f"{sizes[0]}, {sizes[1]} or {sizes[2]}, none graspable ({_RANGE}); "
            f"pass --scale {suggest_scale(file_extent):g} (a {target} object)"
        )
    units = "m" if options.units == "auto" else options.units
    scale = 1.0 if options.scale is None else float(options.scale)
    size = file_extent * UNIT_METRES[units] * scale
    if is_graspable(size):
        return SizeDecision(units, scale, auto=False)
    given = [f"--units {units}"] if options.units != "auto" else []
    given += [] if options.scale is None else [f"--scale {scale:g}"]
    how = " ".join(given)
    side = "more" if size > GRASPABLE_MAX_M else "less"
    fix = f"--scale {suggest_scale(size, scale):g} (a {target} object)"
    if options.scale is None:
        other = [u for u, m in UNIT_METRES.items() if u != units and is_graspable(file_extent * m)]
        if len(other) == 1:
            fix = f"--units {other[0]} ({format_length(file_extent * UNIT_METRES[other[0]])}) or {fix}"
    raise MeshError(
        f"mesh '{name}' is {format_length(size)} across (largest extent) with {how}, {side} than "
        f"a graspable object ({_RANGE}); pass {fix}"
    )


def to_z_up(vertices: np.ndarray, up: str) -> np.ndarray:
    """Vertices of a file whose up axis is ``up`` in hoisynth's z-up frame.

    For ``"y"``: a rotation of +90 degrees about x, (x, y, z) -> (x, -z, y): +y goes up and
    +z (glTF's front) towards the person at -y."""
    if up == "z":
        return vertices
    return np.stack([vertices[:, 0], -vertices[:, 2], vertices[:, 1]], axis=1)


# ---------------------------------------------------------------------- repair
def _fill_holes(tm: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int, int] | None:
    """Close every simple boundary loop of an oriented manifold mesh with a fan of triangles.

    Returns (closed mesh, holes, faces added), or None when the boundary is not a set of simple
    loops of consistently oriented faces (then remesh)."""
    import trimesh

    v = np.asarray(tm.vertices)
    f = np.asarray(tm.faces)
    he = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = len(v)
    key = he[:, 0] * n + he[:, 1]
    if len(np.unique(key)) != len(key):  # a half-edge used twice: inconsistent orientation
        return None
    boundary = he[~np.isin(he[:, 1] * n + he[:, 0], key)]
    nxt: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in nxt:  # two boundary edges leave one vertex: pinched, not a simple loop
            return None
        nxt[a] = b
    loops = []
    while nxt:
        start, cur = nxt.popitem()
        loop = [start]
        while cur != start:
            if cur not in nxt:
                return None
            loop.append(cur)
            cur = nxt.pop(cur)
        loops.append(loop)
    new_v = [v]
    new_f = [f]
    count = n
    for loop in loops:
        ring = np.asarray(loop)
        if len(ring) == 3:  # one triangle with the reversed edges
            new_f.append(ring[[0, 2, 1]][None])
            continue
        new_v.append(v[ring].mean(axis=0)[None])
        nxt_ring = np.roll(ring, -1)
        # Boundary edge a -> b is closed by the triangle (b, a, centre).
        new_f.append(np.stack([nxt_ring, ring, np.full(len(ring), count)], axis=1))
        count += 1
    closed = trimesh.Trimesh(np.concatenate(new_v), np.concatenate(new_f), process=False)
    if not (closed.is_watertight and closed.is_winding_consistent):
        return None
    trimesh.repair.fix_normals(closed, multibody=True)
    if not closed.volume > 0:
        return None
    return closed, len(loops), len(closed.faces) - len(f)


def _remesh(tm: trimesh.Trimesh, name: str) -> tuple[trimesh.Trimesh, float]:
    """A closed surface from a signed distance grid (winding-number sign); (mesh, grid pitch)."""
    import trimesh
    from skimage.measure import marching_cubes

    from hoisynth.geometry.mesh import _igl_module, _IglBackend

    if _igl_module() is None:
        raise MeshError(f"repairing '{name}' needs libigl; install it with pip install libigl")
    v = np.ascontiguousarray(tm.vertices, dtype=np.float64)
    f = np.ascontiguousarray(tm.faces, dtype=np.int64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    ext = hi - lo
    pitch = float(ext.max()) / REMESH_CELLS
    pitch = min(pitch, max(float(ext.min()) / 6.0, 1e-9))  # thin parts get a finer grid
    for _ in range(20):  # coarsen until the grid fits the point budget
        shape = np.ceil((ext + 6 * pitch) / pitch).astype(int) + 1
        if int(np.prod(shape)) <= REMESH_MAX_POINTS:
            break
        pitch *= 1.25
    origin = lo - 3 * pitch
    axes = [origin[k] + pitch * np.arange(shape[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    backend = _IglBackend(v, f)
    inside = np.abs(backend.winding(grid)) > 0.5
    _, dist, _ = backend.closest(grid)
    sdf = np.where(inside, -dist, dist).reshape(shape)
    if not inside.any():
        raise MeshError(
            f"mesh '{name}' encloses no volume even with its holes closed (a sheet or loose "
            "triangles); model it as a solid, closed object in a mesh editor"
        )
    with np.errstate(invalid="ignore", divide="ignore"):  # zero-volume crumbs
        verts, faces, _, _ = marching_cubes(sdf, level=0.0, spacing=(pitch, pitch, pitch))
        out = trimesh.Trimesh(verts + origin, faces, process=False)
        out.merge_vertices()
        # Drop only faces that lost a corner to the weld (zero-area faces with three corners keep
        # the surface closed, removing them would open it).
        fa = np.asarray(out.faces)
        out.update_faces((fa[:, 0] != fa[:, 1]) & (fa[:, 1] != fa[:, 2]) & (fa[:, 2] != fa[:, 0]))
        out.remove_unreferenced_vertices()
        trimesh.repair.fix_normals(out, multibody=True)
        parts = out.split(only_watertight=False)
        if len(parts) > 1:  # drop crumbs the grid left near holes
            vols = np.array([abs(p.volume) for p in parts])
            keep = [p for p, vol in zip(parts, vols, strict=True) if vol >= 1e-3 * vols.max()]
            out = trimesh.util.concatenate(keep) if len(keep) > 1 else keep[0]
    return out, pitch


def close_mesh(tm: trimesh.Trimesh, name: str) -> tuple[trimesh.Trimesh, str]:
    """A watertight, outward-oriented version of a cleaned mesh and one line saying what changed.

    Holes bounded by simple loops are filled; other defects are remeshed (module docstring)."""
    n_open, n_nm = _edge_counts(np.asarray(tm.faces))
    before = len(tm.faces)
    if n_nm == 0 and n_open > 0:
        filled = _fill_holes(tm)
        if filled is not None:
            closed, holes, added = filled
            what = f"{holes} hole{'s' if holes != 1 else ''}"
            return closed, f"filled {what} ({n_open} boundary edges), +{added} faces"
    out, pitch = _remesh(tm, name)
    defects = f"{n_open} open and {n_nm} non-manifold edges"
    if n_open == 0 and n_nm == 0:
        defects = "inconsistent orientation"
    return out, (
        f"remeshed ({defects}) from a signed distance grid of {format_length(pitch)} cells, "
        f"{before} -> {len(out.faces)} faces"
    )


# ---------------------------------------------------------------------- import
def import_trimesh(
    tm: trimesh.Trimesh,
    name: str,
    options: MeshImportOptions | None = None,
    *,
    suffix: str = "",
) -> ImportedMesh:
    """Import a ``trimesh.Trimesh`` (not modified) read from a file; see :func:`import_mesh`."""
    opts = options or MeshImportOptions()
    v, f = _checked_arrays(tm.vertices, tm.faces, name, opts.max_faces)
    file_extent = float(np.ptp(v, axis=0).max())
    try:
        size = resolve_size(file_extent, name, opts)
    except MeshError as exc:
        message = str(exc)
        if not opts.repair:  # say now that it is open too, so the next try can fix both
            try:
                probe = _cleaned_trimesh(v, f, name, repair=True)
            except MeshError:
                probe = None
            if probe is not None and not probe.is_watertight:
                n_open, n_nm = _edge_counts(np.asarray(probe.faces))
                message += (
                    f"; it is also not watertight ({n_open} open, {n_nm} non-manifold edges): "
                    "add --repair"
                )
        raise MeshError(message) from None
    v = to_z_up(v * size.factor, opts.up)
    clean = _cleaned_trimesh(v, f, name, repair=True)
    repair = None
    if not (clean.is_watertight and clean.is_winding_consistent):
        if not opts.repair:
            n_open, n_nm = _edge_counts(np.asarray(clean.faces))
            what = (
                f"{n_open} open (boundary) edges and {n_nm} non-manifold edges"
                if n_open or n_nm
                else "its faces cannot be oriented consistently"
            )
            raise MeshError(
                f"mesh '{name}' is not watertight: {what}; pass --repair (repair=True) to close "
                "it, or close it in a mesh editor (MeshLab 'Close Holes', Blender '3D Print "
                "Toolbox')"
            )
        clean, repair = close_mesh(clean, name)
    elif opts.repair:
        repair = "nothing to repair (already watertight)"
    mesh = ObjectMesh._closed(clean, name, "", repaired=opts.repair)
    if repair is not None:
        repair += f"; volume {mesh.volume * 1000:.3g} L"
    notes = []
    if suffix.lower() in (".glb", ".gltf") and opts.up == "z":
        notes.append("glTF files are y-up by specification: pass --up y if it lies on its side")
    largest = float(mesh.extents.max())
    if not TRAINED_MIN_M <= largest <= TRAINED_MAX_M:
        notes.append(
            f"{format_length(largest)} is outside the {TRAINED_MIN_M * 100:g}-"
            f"{TRAINED_MAX_M * 100:g} cm of the shipped model's training objects; "
            "expect rougher grasps"
        )
    report = MeshReport(
        name=name,
        units=size.units,
        units_auto=size.auto,
        scale=size.scale,
        up=opts.up,
        file_extent=file_extent,
        repair=repair,
        notes=tuple(notes),
    )
    return ImportedMesh(mesh, report)


def import_mesh(path: str | Path, options: MeshImportOptions | None = None) -> ImportedMesh:
    """Read a mesh file into a closed z-up :class:`ObjectMesh` in metres, and say what was done.

    Args:
        path: .obj/.ply/.stl/.glb (also .gltf/.off) file; scene parts are merged.
        options: units, scale, up axis, repair (default ``MeshImportOptions()``).

    Raises:
        MeshError: unreadable file, a size that is not graspable (the message gives the fix),
            an open mesh without ``repair`` (the message says ``--repair``), or a mesh that
            cannot be repaired.
    """
    p = Path(path)
    tm = ObjectMesh._read_file(p)
    return import_trimesh(tm, p.stem, options, suffix=p.suffix)
