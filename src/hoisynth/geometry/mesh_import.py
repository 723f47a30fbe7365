"""The rules for importing meshes made by others: units, scale, up axis, a graspable size, and
repair (this module holds the options and the size decisions; the reading and repairing is
:func:`hoisynth.geometry.mesh.import_mesh`, which this module does not import).

A mesh file from another project says nothing about its units, often has y up, and is often open
(a missing cap, holes around a handle) or made of overlapping parts.
:func:`~hoisynth.geometry.mesh.import_mesh` turns such a file into an
:class:`~hoisynth.geometry.mesh.ObjectMesh` (closed, metres, z-up) with the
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
from typing import Any, Literal

import numpy as np

from hoisynth.errors import MeshError

#: The unit of a file's coordinates (``"auto"``: the one unit that gives a graspable size).
Units = Literal["auto", "m", "mm", "cm"]

#: Which file axis points up: ``"z"`` (hoisynth's world) or ``"y"`` (glTF, many .obj exports).
UpAxis = Literal["z", "y"]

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
