"""Watertight object meshes with fast distance and inside/outside queries.

:class:`ObjectMesh` is the one object-geometry type of hoisynth. It is always a closed,
outward-oriented triangle mesh in **metres**, which is what makes signed distances meaningful.

Sign convention (used by the whole project): signed distance is **negative inside** the object,
zero on its surface and positive outside.

Queries use libigl when it is importable: an AABB tree for closest points and the fast
(Barnes-Hut) generalized winding number for inside/outside. The winding number is robust to small
defects such as self-intersections or overlapping parts: a point is inside when its winding
number exceeds 0.5. Without libigl the same queries fall back to ``trimesh.proximity`` and ray
tests, which are much slower (and trimesh's closest point can be slightly farther than the true one,
since it only searches candidate triangles).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hoisynth._io import atomic_write_bytes
from hoisynth.errors import MeshError
from hoisynth.geometry.mesh_import import (
    TRAINED_MAX_M,
    TRAINED_MIN_M,
    MeshImportOptions,
    MeshReport,
    Units,
    UpAxis,
    format_length,
    resolve_size,
    to_z_up,
)

if TYPE_CHECKING:  # imported where needed: trimesh and scipy take ~0.5 s to import
    import trimesh


#: The libigl module once imported, None without libigl (tests set None to use the fallback).
#: Imported on the first query, not with this module: it costs ~0.15 s (it loads scipy.sparse),
#: which a built-in object with shipped encodings never needs.
_igl: Any = ...


def _igl_module() -> Any:
    global _igl
    if _igl is ...:
        try:  # libigl is a declared dependency, but keep the library usable without it.
            import igl
        except ImportError:  # pragma: no cover - exercised by monkeypatching in the tests
            igl = None
        _igl = igl
    return _igl


#: File suffixes :meth:`ObjectMesh.load` accepts.
SUPPORTED_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")

#: Metres per file unit.
UNIT_SCALE = {"m": 1.0, "auto": 1.0, "cm": 0.01, "mm": 0.001}

#: Plausible bounding-box diagonals (metres) for a hand-held object.
MIN_DIAGONAL_M = 0.005
MAX_DIAGONAL_M = 2.0

#: Query points are processed in chunks of this many to bound peak memory (~50 MB per chunk).
QUERY_CHUNK = 1 << 18


def backend_name() -> str:
    """Name of the backend used for distance queries: ``"libigl"`` or ``"trimesh"``."""
    return "libigl" if _igl_module() is not None else "trimesh"


class _IglBackend:
    """AABB tree + fast winding number BVH, both built once per mesh."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self._v = vertices
        self._f = faces
        igl = _igl_module()
        self._tree = igl.AABB()
        self._tree.init(vertices, faces)
        self._wn = igl.FastWindingNumberBVH()
        self._wn.init(vertices, faces, 2)

    def closest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sq, face_ids, points = self._tree.squared_distance(self._v, self._f, q)
        return points, np.sqrt(np.maximum(sq, 0.0)), face_ids.astype(np.int64)

    def winding(self, q: np.ndarray) -> np.ndarray:
        return self._wn.winding_number(q)


class _TrimeshBackend:
    """Slow fallback: trimesh's rtree-based proximity and ray-parity containment."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import trimesh

        self._tm = trimesh.Trimesh(vertices, faces, process=False)

    def closest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import trimesh

        points, dist, face_ids = trimesh.proximity.closest_point(self._tm, q)
        return points, dist, np.asarray(face_ids, dtype=np.int64)

    def winding(self, q: np.ndarray) -> np.ndarray:
        return self._tm.contains(q).astype(np.float64)


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _as_points(q: Any) -> tuple[np.ndarray, tuple[int, ...]]:
    """(..., 3) array-like (numpy, list, torch) -> contiguous (N, 3) float64 and batch shape."""
    if hasattr(q, "detach"):  # torch tensor: avoid a hard torch import here
        q = q.detach().cpu().numpy()
    arr = np.asarray(q, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(f"query points must have shape (..., 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError("query points contain NaN or infinite values")
    batch = arr.shape[:-1]
    return np.ascontiguousarray(arr.reshape(-1, 3)), batch


def _chunked(
    fn: Callable[[np.ndarray], tuple[np.ndarray, ...]], q: np.ndarray
) -> tuple[np.ndarray, ...]:
    if len(q) <= QUERY_CHUNK:
        return fn(q)
    parts = [fn(q[i : i + QUERY_CHUNK]) for i in range(0, len(q), QUERY_CHUNK)]
    return tuple(np.concatenate([p[k] for p in parts], axis=0) for k in range(len(parts[0])))


def _edge_counts(faces: np.ndarray) -> tuple[int, int]:
    """(open edges used by one face, non-manifold edges used by more than two faces)."""
    if len(faces) == 0:
        return 0, 0
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum()), int((counts > 2).sum())


def _repair(tm: trimesh.Trimesh) -> trimesh.Trimesh:
    """Drop degenerate/duplicate faces, fill small holes and fix the winding (in place)."""
    import trimesh

    tm.update_faces(tm.nondegenerate_faces())
    tm.update_faces(tm.unique_faces())
    tm.remove_unreferenced_vertices()
    if not tm.is_watertight:
        trimesh.repair.fill_holes(tm)
    trimesh.repair.fix_winding(tm)
    # multibody: orient every connected part outward (mugs with separate handles, etc.).
    trimesh.repair.fix_normals(tm, multibody=True)
    return tm


def _checked_arrays(
    vertices: Any, faces: Any, name: str, max_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 faces, or a :class:`MeshError` saying what is wrong."""
    try:
        v = np.array(vertices, dtype=np.float64)
        f = np.array(faces)
    except (TypeError, ValueError) as exc:
        raise MeshError(
            f"mesh '{name}' arrays are not numeric ({_one_line(exc)}); "
            "pass (V, 3) vertices and (F, 3) integer faces"
        ) from None
    if v.size == 0 or f.size == 0:
        raise MeshError(
            f"mesh '{name}' is empty ({len(v)} vertices, {len(f)} faces); "
            "check that the file contains a triangle mesh"
        )
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(
            f"mesh '{name}' has vertices {v.shape} and faces {f.shape}; "
            "pass (V, 3) vertices and (F, 3) triangles (triangulate polygons first)"
        )
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise MeshError(f"mesh '{name}' faces are not integers; pass integer indices")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(
            f"mesh '{name}' faces index vertices outside 0..{len(v) - 1}; "
            "fix the face indices (they are 0-based)"
        )
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(
            f"mesh '{name}' has NaN/inf coordinates in {int(bad.sum())} of {len(v)} vertices; "
            "remove or fix them in a mesh editor"
        )
    if len(f) > max_faces:
        raise MeshError(
            f"mesh '{name}' has {len(f)} faces, more than max_faces={max_faces}; simplify "
            f"it to at most {max_faces} faces, e.g. with trimesh's "
            "simplify_quadric_decimation, Blender's Decimate modifier or MeshLab's "
            "Quadric Edge Collapse (or raise max_faces)"
        )
    return v, f


def _cleaned_trimesh(v: np.ndarray, f: np.ndarray, name: str, repair: bool) -> trimesh.Trimesh:
    """Welded (and with ``repair`` lightly repaired) trimesh of checked arrays."""
    import trimesh

    tm = trimesh.Trimesh(v, f, process=False)
    # Always weld coincident vertices: STL/GLB store triangles separately and would
    # otherwise never be watertight. This only changes connectivity, not geometry.
    tm.merge_vertices()
    if repair:
        tm = _repair(tm)
    if len(tm.faces) == 0:
        raise MeshError(
            f"mesh '{name}' has only degenerate faces; export a mesh with real triangles"
        )
    return tm


class ObjectMesh:
    """A closed, outward-oriented triangle mesh in metres.

    Build one with :meth:`load`, :meth:`from_arrays` or :meth:`from_trimesh`; they validate and
    repair the input and raise :class:`~hoisynth.errors.MeshError` when it is unusable. The
    transforms (:meth:`centered`, :meth:`normalized_to`, :meth:`transformed`) return new meshes.
    Instances are immutable: the arrays returned by the properties are read-only.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, name: str = "object") -> None:
        """Wrap already-validated arrays; use the ``load``/``from_*`` constructors for user input.

        Args:
            vertices: (V, 3) float64 positions in metres.
            faces: (F, 3) int64 indices of an outward-oriented watertight mesh.
            name: label used in messages and caches.
        """
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(faces, dtype=np.int64)
        v.flags.writeable = False
        f.flags.writeable = False
        self._v = v
        self._f = f
        self.name = name
        self._tm_cache: trimesh.Trimesh | None = None
        self._backend: _IglBackend | _TrimeshBackend | None = None

    # ------------------------------------------------------------------ constructors
    @classmethod
    def load(
        cls,
        path: str | Path,
        options: MeshImportOptions | None = None,
        *,
        units: Units | None = None,
        scale: float | None = None,
        up: UpAxis | None = None,
        repair: bool | None = None,
        max_faces: int | None = None,
    ) -> ObjectMesh:
        """Read a .obj/.ply/.stl/.glb (also .gltf/.off) file; scene parts are merged into one mesh.

        The file's coordinates are converted to metres (``units``, ``scale``), turned z-up
        (``up``) and checked to be a graspable size (:data:`~hoisynth.geometry.mesh_import.
        GRASPABLE_MIN_M` to ``GRASPABLE_MAX_M`` largest extent); an open mesh is refused unless
        ``repair`` closes it. See :class:`~hoisynth.geometry.mesh_import.MeshImportOptions` for
        the options and :func:`import_mesh` for a report of what
        was done (chosen units, repairs).

        Args:
            path: mesh file.
            options: all import options at once (default ``MeshImportOptions()``).
            units, scale, up, repair, max_faces: override the field of ``options`` of that name.
        """
        opts = options if options is not None else MeshImportOptions()
        given = {"units": units, "scale": scale, "up": up, "repair": repair, "max_faces": max_faces}
        changes = {k: v for k, v in given.items() if v is not None}
        if changes:
            opts = opts.replace(**changes)
        return import_mesh(path, opts).mesh

    @classmethod
    def _read_file(cls, path: str | Path) -> trimesh.Trimesh:
        """The file's triangles as one (unprocessed) trimesh, or a :class:`MeshError`."""
        import trimesh

        p = Path(path)
        if not p.exists():
            raise MeshError(f"mesh file '{p}' does not exist; check the path")
        if not p.is_file():
            raise MeshError(f"mesh path '{p}' is not a file; pass a .obj/.ply/.stl/.glb file")
        suffix = p.suffix.lower()
        if suffix not in SUPPORTED_SUFFIXES:
            raise MeshError(
                f"unsupported mesh format '{p.suffix or '(none)'}' for '{p.name}'; "
                f"convert it to one of {', '.join(SUPPORTED_SUFFIXES)}"
            )
        if p.stat().st_size == 0:
            raise MeshError(f"mesh file '{p}' is empty; export the mesh again")
        try:
            loaded = trimesh.load(str(p), file_type=suffix[1:], process=False)
        except Exception as exc:
            raise MeshError(
                f"could not read '{p.name}' as {suffix} ({type(exc).__name__}: "
                f"{_one_line(exc)[:120]}); check the file or re-export it from a mesh tool"
            ) from None
        return cls._merge_loaded(loaded, p)

    @staticmethod
    def _merge_loaded(loaded: Any, p: Path) -> trimesh.Trimesh:
        """Turn whatever trimesh returned into one Trimesh (scene geometries concatenated)."""
        import trimesh

        if isinstance(loaded, trimesh.Scene):
            # dump() applies each node's transform, like force="mesh" does.
            parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
            if not parts:
                kinds = sorted({type(g).__name__ for g in loaded.geometry.values()})
                what = (
                    f"only {', '.join(kinds)}" if kinds else "nothing readable: empty or not a mesh"
                )
                raise MeshError(
                    f"'{p.name}' contains no triangle mesh ({what}); "
                    "export the object as a triangle mesh"
                )
            return trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
        if isinstance(loaded, trimesh.Trimesh):
            return loaded
        raise MeshError(
            f"'{p.name}' contains a {type(loaded).__name__}, not a triangle mesh; "
            "export the object as a triangle mesh (with faces)"
        )

    @classmethod
    def from_trimesh(
        cls,
        tm: trimesh.Trimesh,
        *,
        name: str = "object",
        units: Units = "m",
        repair: bool = True,
        max_faces: int = 200_000,
    ) -> ObjectMesh:
        """Validate a ``trimesh.Trimesh`` (not modified) and wrap it; see :meth:`load`."""
        import trimesh

        if not isinstance(tm, trimesh.Trimesh):
            raise MeshError(
                f"expected a trimesh.Trimesh for '{name}', got {type(tm).__name__}; "
                "pass a triangle mesh"
            )
        return cls.from_arrays(
            tm.vertices, tm.faces, name=name, units=units, repair=repair, max_faces=max_faces
        )

    @classmethod
    def from_arrays(
        cls,
        vertices: Any,
        faces: Any,
        *,
        name: str = "object",
        units: Units = "m",
        repair: bool = True,
        max_faces: int = 200_000,
    ) -> ObjectMesh:
        """Validate (V, 3) vertices and (F, 3) triangle indices and wrap them; see :meth:`load`.

        Unlike :meth:`load` this only checks that the size is plausible (bounding-box diagonal
        5 mm to 2 m after ``units``), not that it is graspable: it also wraps internal meshes.
        """
        if units not in UNIT_SCALE:
            raise MeshError(f"unknown units {units!r}; use one of 'auto', 'm', 'cm', 'mm'")
        v, f = _checked_arrays(vertices, faces, name, max_faces)
        if units == "auto":
            factor = resolve_size(float(np.ptp(v, axis=0).max()), name, MeshImportOptions()).factor
        else:
            factor = UNIT_SCALE[units]
        v = v * factor
        cls._check_scale(v, name, units)
        tm = _cleaned_trimesh(v, f, name, repair)
        return cls._closed(tm, name, "" if repair else ", or pass repair=True")

    @classmethod
    def _closed(
        cls, tm: trimesh.Trimesh, name: str, fix: str, *, repaired: bool = True
    ) -> ObjectMesh:
        """Wrap a cleaned trimesh after checking it is watertight, orientable and solid.

        ``fix`` is appended to the not-watertight message (how to get a closed mesh)."""
        if not tm.is_watertight:
            n_open, n_nonmanifold = _edge_counts(np.asarray(tm.faces))
            hint = (
                "close the holes (e.g. MeshLab 'Close Holes', Blender '3D Print Toolbox'), "
                if n_open
                else "split the parts that share edges, "
            )
            raise MeshError(
                f"mesh '{name}' is not watertight{' after repair' if repaired else ''}: "
                f"{n_open} open (boundary) edges and {n_nonmanifold} non-manifold edges; "
                f"{hint}or make it watertight with manifold3d / a remesher{fix}"
            )
        if not tm.is_winding_consistent:
            raise MeshError(
                f"mesh '{name}' cannot be oriented consistently (non-orientable surface); "
                "remesh it into a closed manifold surface"
            )
        if tm.volume < 0:  # repair=False path, or an inside-out input: make it outward
            tm.invert()
        if not tm.volume > 0:
            raise MeshError(
                f"mesh '{name}' encloses no volume (flat or degenerate); "
                "pass a solid, closed object"
            )
        return cls(np.asarray(tm.vertices), np.asarray(tm.faces), name=name)

    @staticmethod
    def _check_scale(v: np.ndarray, name: str, units: str) -> None:
        diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
        if diag > MAX_DIAGONAL_M:
            raise MeshError(
                f"mesh '{name}' is {diag:.3g} m across with units='{units}', more than the "
                f"{MAX_DIAGONAL_M:g} m a hand-held object can be; check the units or scale it "
                "(ObjectMesh.load with MeshImportOptions(units=..., scale=...) says which)"
            )
        if diag < MIN_DIAGONAL_M:
            raise MeshError(
                f"mesh '{name}' is only {diag * 1000:.3g} mm across with units='{units}', "
                f"smaller than {MIN_DIAGONAL_M * 1000:g} mm; check the units or scale the mesh up"
            )

    # ------------------------------------------------------------------ properties
    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) float64 vertex positions in metres (read-only)."""
        return self._v

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 triangle indices, counter-clockwise seen from outside (read-only)."""
        return self._f

    @property
    def trimesh(self) -> trimesh.Trimesh:
        """A fresh ``trimesh.Trimesh`` copy (edit it freely; this mesh is not affected)."""
        return self._tm().copy()

    def _tm(self) -> trimesh.Trimesh:
        import trimesh

        if self._tm_cache is None:
            self._tm_cache = trimesh.Trimesh(self._v, self._f, process=False)
        return self._tm_cache

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounding box: row 0 is the minimum corner, row 1 the maximum."""
        return np.stack([self._v.min(axis=0), self._v.max(axis=0)])

    @property
    def extents(self) -> np.ndarray:
        """(3,) bounding-box side lengths in metres."""
        b = self.bounds
        return b[1] - b[0]

    @property
    def bbox_center(self) -> np.ndarray:
        """(3,) centre of the axis-aligned bounding box."""
        b = self.bounds
        return 0.5 * (b[0] + b[1])

    @property
    def volume(self) -> float:
        """Enclosed volume in cubic metres (positive: the mesh is outward-oriented)."""
        return float(self._tm().volume)

    @property
    def centroid(self) -> np.ndarray:
        """(3,) centre of mass of the solid assuming uniform density (not the vertex mean)."""
        return np.asarray(self._tm().center_mass, dtype=np.float64)

    @property
    def area(self) -> float:
        """Surface area in square metres."""
        return float(self._tm().area)

    @property
    def fingerprint(self) -> str:
        """SHA-256 hex digest of the vertex and face arrays (cache key; identical meshes match)."""
        h = hashlib.sha256()
        h.update(np.asarray(self._v.shape, dtype=np.int64).tobytes())
        h.update(self._v.tobytes())
        h.update(np.asarray(self._f.shape, dtype=np.int64).tobytes())
        h.update(self._f.tobytes())
        return h.hexdigest()

    def __repr__(self) -> str:
        ext = ", ".join(f"{e * 100:.1f}" for e in self.extents)
        return (
            f"ObjectMesh(name={self.name!r}, vertices={len(self._v)}, faces={len(self._f)}, "
            f"extents_cm=({ext}))"
        )

    # ------------------------------------------------------------------ transforms
    def centered(self, mode: Literal["bbox", "mass"] = "bbox") -> ObjectMesh:
        """Translated copy whose bounding-box centre (``"bbox"``) or centre of mass
        (``"mass"``) is at the origin."""
        if mode == "bbox":
            c = self.bbox_center
        elif mode == "mass":
            c = self.centroid
        else:
            raise ValueError(f"mode must be 'bbox' or 'mass', got {mode!r}")
        return ObjectMesh(self._v - c, self._f, name=self.name)

    def normalized_to(self, size: float) -> ObjectMesh:
        """Copy scaled uniformly about its bounding-box centre so its largest extent is ``size``
        metres."""
        if not (np.isfinite(size) and size > 0):
            raise ValueError(f"size must be a positive number of metres, got {size!r}")
        c = self.bbox_center
        s = float(size) / float(self.extents.max())
        return ObjectMesh((self._v - c) * s + c, self._f, name=self.name)

    def transformed(self, matrix: Any) -> ObjectMesh:
        """Copy with the 4x4 affine ``matrix`` applied to column vectors (x' = M @ [x, 1]).

        A reflection (negative determinant) flips the face winding so the result stays
        outward-oriented.
        """
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise ValueError(f"matrix must be a finite 4x4 array, got shape {m.shape}")
        if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("matrix must be affine (last row [0, 0, 0, 1])")
        det = float(np.linalg.det(m[:3, :3]))
        if abs(det) < 1e-12:
            raise ValueError("matrix is singular; it would flatten the mesh")
        v = self._v @ m[:3, :3].T + m[:3, 3]
        f = self._f[:, ::-1] if det < 0 else self._f
        return ObjectMesh(v, f, name=self.name)

    def save(self, path: str | Path) -> None:
        """Write the mesh (metres) atomically in the format of the suffix (.obj, .ply, ...)."""
        p = Path(path)
        suffix = p.suffix.lower()
        if suffix not in SUPPORTED_SUFFIXES:
            raise MeshError(
                f"cannot write '{p.name}': unsupported format '{p.suffix or '(none)'}'; "
                f"use one of {', '.join(SUPPORTED_SUFFIXES)}"
            )
        data = self._tm().export(file_type=suffix[1:])
        atomic_write_bytes(p, data.encode() if isinstance(data, str) else data)

    # ------------------------------------------------------------------ sampling
    def sample_surface(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Area-weighted uniform samples on the surface, deterministic for ``seed``.

        Returns:
            points: (n, 3) float64 positions in metres.
            normals: (n, 3) float64 outward unit normals of the faces the points lie on.
        """
        if n < 0:
            raise ValueError(f"n must be non-negative, got {n}")
        rng = np.random.default_rng(seed)
        tri = self._v[self._f]  # (F, 3, 3)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(cross, axis=1)
        face = rng.choice(len(self._f), size=n, p=area2 / area2.sum())
        # Uniform barycentrics: the square root of r1 makes the density uniform over area.
        r1 = np.sqrt(rng.random(n))
        r2 = rng.random(n)
        w = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)
        points = np.einsum("nk,nkd->nd", w, tri[face])
        normals = cross[face] / np.maximum(area2[face], 1e-300)[:, None]
        return points, normals

    # ------------------------------------------------------------------ queries
    def _get_backend(self) -> _IglBackend | _TrimeshBackend:
        if self._backend is None:
            use_igl = _igl_module() is not None
            self._backend = (_IglBackend if use_igl else _TrimeshBackend)(self._v, self._f)
        return self._backend

    def closest_points(self, q: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest surface points to query points.

        Args:
            q: (..., 3) query positions in metres (numpy, list or CPU torch tensor).

        Returns:
            points: (..., 3) closest points on the surface.
            distances: (...,) unsigned Euclidean distances in metres.
            face_ids: (...,) int64 index of the face each closest point lies on.
        """
        pts, batch = _as_points(q)
        c, d, fid = _chunked(self._get_backend().closest, pts)
        return c.reshape(*batch, 3), d.reshape(batch), fid.reshape(batch)

    def unsigned_distance(self, q: Any) -> np.ndarray:
        """(...,) distance in metres from (..., 3) query points to the surface."""
        return self.closest_points(q)[1]

    def winding_number(self, q: Any) -> np.ndarray:
        """(...,) generalized winding number: ~1 inside, ~0 outside (libigl's fast
        approximation; exactly 0/1 with the trimesh fallback)."""
        pts, batch = _as_points(q)
        backend = self._get_backend()
        (w,) = _chunked(lambda x: (backend.winding(x),), pts)
        return w.reshape(batch)

    def contains(self, q: Any) -> np.ndarray:
        """(...,) bool: True for query points strictly inside the object (winding number > 0.5).

        Points outside the mesh's bounding box are outside without asking the winding number
        (most of a padded SDF grid, so its build is several times faster)."""
        pts, batch = _as_points(q)
        lo, hi = self.bounds
        box = np.all((pts >= lo) & (pts <= hi), axis=1)
        inside = np.zeros(len(pts), bool)
        if box.any():
            inside[box] = self.winding_number(pts[box]) > 0.5
        return inside.reshape(batch)

    def signed_distance(self, q: Any) -> np.ndarray:
        """(...,) signed distance in metres: NEGATIVE INSIDE, positive outside."""
        d = self.unsigned_distance(q)
        return np.where(self.contains(q), -d, d)


def rest_on_table(mesh: ObjectMesh) -> ObjectMesh:
    """The mesh moved so its bounding box is centred in x, y and its lowest point is at z = 0
    (how the pipeline, the synthetic data and the shipped encodings place an object)."""
    lo, hi = mesh.bounds
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    matrix = np.eye(4)
    matrix[:3, 3] = shift
    return mesh.transformed(matrix)


# ---------------------------------------------------------------------- import
#: Remeshing grid: cells along the largest extent, and at most this many grid points.
REMESH_CELLS = 48
REMESH_MAX_POINTS = 200_000


@dataclass(frozen=True)
class ImportedMesh:
    """An imported mesh and its report."""

    mesh: ObjectMesh
    report: MeshReport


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
