"""Physical hand-object metrics of a motion: interpenetration, contact and plausibility.

Every metric is computed **per hand on every evaluated frame** (all frames by default, or a frame
stride) and then aggregated over frames; sequence values average the present hands, as FlowHOI
does ("computed independently for each hand and then averaged across hands", supp. Sec. H.A).
DiffH2O's released evaluation uses only 15 frames; we use all of them unless told otherwise.

Notation: ``d(v)`` is the signed distance of hand vertex ``v`` to the object surface at that
frame (metres, **negative inside**), ``delta`` the contact threshold (5 mm), ``V`` the number of
hand vertices, ``F`` the evaluated frames.

Metrics (unit; definition; paper; our reading in brackets):

- ``iv_cm3`` (cm^3): volume inside both the hand and the object mesh by voxelisation: voxel
  centres (pitch 5 mm as DiffH2O's code, finer on request) inside both, times pitch^3; mean over
  frames (FlowHOI S2-S3). [The lattice is fixed in the object frame, anchored at multiples of the
  pitch, so a rigidly moving pair gives the same count.]
- ``iv_vertex_count`` (vertices): number of hand vertices inside the object, ``#{v : d(v) < 0}``,
  mean over frames (DiffH2O Sec. 5.3.1's wording of IV: "the number of MANO vertices penetrating
  the object mesh").
- ``id_max_mm`` (mm): per-frame maximum penetration depth ``max_v max(0, -d(v))``, mean over
  frames (DiffH2O "maximum interpenetration depth"). [Per-frame maximum averaged over frames; the
  single deepest frame is ``id_max_seq_mm``.]
- ``id_mean_mm`` (mm): per frame the mean of ``-d(v)`` over the penetrating vertices (0 when none
  penetrates), mean over all frames (FlowHOI S4; FlowHOI prints cm).
- ``cr`` (ratio): per frame ``#{v : d(v) <= delta} / V``, mean over all frames (DiffH2O "average
  ratio of hand vertices within 5mm of the object mesh").
- ``cr_contact`` (ratio): the same per-frame ratio averaged over the contact frames
  (``CR_t > 0``) only (FlowHOI S5: "averaging over interaction frames (frames where hand-object
  contact occurs)"; FlowHOI prints %).
- ``ivu_cm`` (cm, i.e. cm^3 per cm^2 of contact area): per contact frame
  ``IV_t / (CR_t * Area(M_h))``, mean over the contact frames (FlowHOI S6-S7). [Area(M_h) is the
  posed hand's surface area, averaged over up to 8 evaluated frames.]
- ``phy`` (0/1): LatentHOI's heuristic as FlowHOI supp. H.C states it: 1 if (i) on every
  evaluated frame of the interaction phase some hand joint has signed distance <= 5 mm to the
  object and (ii) the object's lowest vertex stays above the ground plane z = 0 on every frame.
  [Joints: the 21 keypoints of each hand; "above" allows ``ground_tolerance_m`` (1 mm) for
  rounding; interaction phase: see below.]
- ``in_contact`` (flag per frame and hand): at least ``in_contact_min_vertices`` (7, the count of
  DiffH2O's grasp boundary) vertices with ``d(v) <= delta``.

Readings we had to make:

- Contact counts penetrating vertices (``d(v) <= delta`` with the signed distance, FlowHOI S5); the
  denominator is all hand vertices (both papers say "ratio of hand vertices").
- Interaction phase (for ``phy``): frames from ``interaction_start`` (argument), else
  ``labels["grasp_frame"]``, else DiffH2O's grasp boundary (first frame whose object lateral and
  vertical speeds exceed 1 cm/s while a hand has >= 7 vertices in contact), else the whole motion.
  By default (``phy_phase="held"``) only the interaction frames on which the object needs a hand
  count: it is lifted (lowest vertex more than 5 mm above the ground) or moving (fastest vertex
  faster than 1 cm/s). Motions that put the object down and let go (as every motion of the
  synthetic data set does) would otherwise all fail, while FlowHOI reports 95.6% for GRAB ground
  truth;
  ``phy_phase="after_grasp"`` is the literal every-frame reading. Joints are keypoints inside
  the fingers except the five tips, so a grasp with the finger pads (70-100 vertices touching)
  can still fail when no tip is within 5 mm; ``phy_points="vertices"`` asks for any vertex.
- Frames with a stride: every per-frame quantity, including Phy's "every frame", uses only the
  evaluated frames; the ground test always uses all frames (it is cheap).

Speed: hand vertices are moved into the object frame for all frames at once; a coarse signed
distance grid of the object (trilinear, error at most sqrt(3) x its spacing because the signed
distance is 1-Lipschitz) discards vertices that are certainly farther than ``delta``; only the
rest get exact libigl distances, signed by pseudonormals (see
:meth:`PreparedObject.signed_distance`). The voxel inside-tests use exact ray
crossing counts on the lattice columns (:mod:`hoisynth.eval._scanline`) instead of per-voxel
winding numbers (``iv_method="winding"`` runs the per-voxel reference, for checks).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from types import ModuleType
from typing import Literal

import numpy as np
import torch
from scipy.ndimage import map_coordinates

from hoisynth.errors import EvaluationError, HoisynthError
from hoisynth.eval._scanline import Lattice, column_crossings, count_inside_both, winding_grid
from hoisynth.geometry.contact import (
    CONTACT_DISTANCE_M,
    CONTACT_MIN_VERTICES,
    LIFT_M,
    STILL_SPEED_M_S,
)
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.sdf_grid import grid_layout, grid_points


def _libigl() -> ModuleType | None:
    """libigl, imported on first use (a declared dependency; ObjectMesh falls back to trimesh
    without it). Not at import time: generating from a built-in object needs no mesh library."""
    try:
        import igl
    except ImportError:  # pragma: no cover
        return None
    return igl


__all__ = [
    "HandPhysicalMetrics",
    "PhysicalBenchmark",
    "PhysicalConfig",
    "PreparedObject",
    "SequencePhysicalMetrics",
    "benchmark_physical",
    "clear_object_cache",
    "hand_physical_metrics",
    "interaction_start_frame",
    "object_mesh_of",
    "physical_metrics",
    "prepare_object",
]

M3_TO_CM3 = 1e6
M2_TO_CM2 = 1e4
M_TO_MM = 1e3


@dataclass(frozen=True)
class PhysicalConfig:
    """Settings of the physical metrics (lengths in metres).

    Attributes:
        pitch_m: voxel pitch of the interpenetration volume (5 mm as DiffH2O; 1-2 mm is finer).
        contact_threshold_m: contact distance ``delta`` (5 mm in both papers).
        in_contact_min_vertices: vertices within ``delta`` that make a hand "in contact".
        frame_stride: evaluate every ``frame_stride``-th frame (1: every frame).
        phy_joint_threshold_m: Phy's joint-to-object signed distance (5 mm).
        ground_z_m: height of the ground plane (the table top, z = 0 in hoisynth).
        ground_tolerance_m: how far below the ground the object's lowest vertex may be for Phy.
        phy_phase: frames on which Phy requires a joint near the object: ``"held"`` (default)
            the interaction frames on which the object is lifted or moving, ``"after_grasp"``
            every interaction frame.
        phy_points: ``"joints"`` (the 21 keypoints within ``phy_joint_threshold_m``, as
            LatentHOI) or ``"vertices"`` (any hand vertex within ``contact_threshold_m``).
        support_tolerance_m: an object whose lowest vertex is within this height of the ground
            rests on it (``"held"``).
        still_speed_m_s: an object whose fastest vertex is slower than this is still.
        iv_method: ``"scanline"`` (exact ray crossings, fast) or ``"winding"`` (per-voxel libigl
            winding numbers of the hand and object, the slow reference).
        prefilter_resolution: samples along the longest axis of the prefilter SDF grid.
    """

    pitch_m: float = 0.005
    contact_threshold_m: float = CONTACT_DISTANCE_M
    in_contact_min_vertices: int = CONTACT_MIN_VERTICES
    frame_stride: int = 1
    phy_joint_threshold_m: float = 0.005
    ground_z_m: float = 0.0
    ground_tolerance_m: float = 0.001
    phy_phase: Literal["held", "after_grasp"] = "held"
    phy_points: Literal["joints", "vertices"] = "joints"
    support_tolerance_m: float = LIFT_M
    still_speed_m_s: float = STILL_SPEED_M_S
    iv_method: Literal["scanline", "winding"] = "scanline"
    prefilter_resolution: int = 64

    def validate(self) -> None:
        """Raise :class:`EvaluationError` naming the first bad setting."""
        positive = ("pitch_m", "contact_threshold_m", "phy_joint_threshold_m")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise EvaluationError(f"{name}={value!r} must be a positive number of metres")
        if self.pitch_m < 2e-4:
            raise EvaluationError(f"pitch_m={self.pitch_m} is below 0.2 mm; use at least 0.0002")
        if not (math.isfinite(self.ground_tolerance_m) and self.ground_tolerance_m >= 0):
            raise EvaluationError("ground_tolerance_m must be a non-negative number of metres")
        if int(self.frame_stride) != self.frame_stride or self.frame_stride < 1:
            raise EvaluationError(f"frame_stride={self.frame_stride!r} must be an integer >= 1")
        if int(self.in_contact_min_vertices) != self.in_contact_min_vertices or (
            self.in_contact_min_vertices < 1
        ):
            raise EvaluationError("in_contact_min_vertices must be an integer >= 1")
        if self.phy_points not in ("joints", "vertices"):
            raise EvaluationError(f"phy_points={self.phy_points!r}; use 'joints' or 'vertices'")
        if self.phy_phase not in ("held", "after_grasp"):
            raise EvaluationError(f"phy_phase={self.phy_phase!r}; use 'held' or 'after_grasp'")
        for name in ("support_tolerance_m", "still_speed_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise EvaluationError(f"{name}={value!r} must be a non-negative number")
        if self.iv_method not in ("scanline", "winding"):
            raise EvaluationError(f"iv_method={self.iv_method!r}; use 'scanline' or 'winding'")
        if int(self.prefilter_resolution) != self.prefilter_resolution or not (
            4 <= self.prefilter_resolution <= 256
        ):
            raise EvaluationError("prefilter_resolution must be an integer in [4, 256]")


# ----------------------------------------------------------------------------------------------
# Object preparation (cached per mesh)
# ----------------------------------------------------------------------------------------------


class PreparedObject:
    """An object mesh with what the metrics query repeatedly, all in the object frame.

    Attributes:
        mesh: the watertight object.
        lattice: voxel lattice of pitch ``pitch_m`` covering the mesh.
        prefix: (nx, ny, nz + 1) int32 prefix sums along z of the object's voxel occupancy.
        overlapping: the mesh has overlapping parts (winding number 2 on the lattice).
        grid_values, grid_origin, grid_spacing: coarse exact signed distance samples.
        grid_margin: bound on the trilinear interpolation error (sqrt(3) * spacing).
        min_padding: distance from the mesh bounds to the grid boundary (metres).
    """

    def __init__(self, mesh: ObjectMesh, pitch_m: float, resolution: int, padding: float) -> None:
        self.mesh = mesh
        self.lattice = Lattice.covering(mesh.bounds, pitch_m)
        winding = winding_grid(mesh.vertices, mesh.faces, self.lattice)
        # Winding number 2 somewhere: the mesh has overlapping parts, where pseudonormal signs
        # can be wrong near internal faces; such meshes use the winding number everywhere.
        self.overlapping = bool(winding.max(initial=0) > 1)
        occupancy = winding >= 1
        nx, ny, nz = self.lattice.shape
        self.prefix = np.zeros((nx, ny, nz + 1), np.int32)
        np.cumsum(occupancy, axis=2, out=self.prefix[:, :, 1:])
        self._mesh_v = np.ascontiguousarray(mesh.vertices, np.float64)
        self._mesh_f = np.ascontiguousarray(mesh.faces, np.int64)
        origin, spacing, shape = grid_layout(mesh.bounds, resolution, padding)
        samples = grid_points(origin, spacing, shape).reshape(-1, 3)
        self.grid_values = self.signed_distance(samples).reshape(shape)
        self.grid_origin = origin
        self.grid_spacing = float(spacing)
        self.grid_margin = math.sqrt(3.0) * self.grid_spacing
        self.min_padding = float(padding)

    @property
    def occupied_volume_m3(self) -> float:
        """Volume of the occupied voxels (converges to the mesh volume as the pitch shrinks)."""
        return float(self.prefix[:, :, -1].sum()) * self.lattice.pitch**3

    def near_mask(self, points: np.ndarray, threshold: float) -> np.ndarray:
        """(N,) bool: False only where the point is certainly farther than ``threshold`` (m)
        outside the object (the coarse grid's bound); (N, 3) points in the object frame."""
        if threshold >= self.min_padding:  # the grid box does not bound the distance then
            return np.ones(len(points), bool)
        g = (points - self.grid_origin) / self.grid_spacing
        top = np.asarray(self.grid_values.shape, np.float64) - 1.0
        in_box = np.all((g >= 0.0) & (g <= top), axis=1)
        near = np.zeros(len(points), bool)
        idx = np.flatnonzero(in_box)
        if idx.size:
            vals = map_coordinates(self.grid_values, g[idx].T, order=1, mode="nearest")
            near[idx] = vals <= threshold + self.grid_margin + 1e-9
        return near

    def signed_distance_near(self, points: np.ndarray, threshold: float) -> np.ndarray:
        """(N,) exact signed distance (m, negative inside) where it may be <= ``threshold``;
        ``+inf`` where the prefilter proves it is larger. (N, 3) points in the object frame."""
        out = np.full(len(points), np.inf)
        near = np.flatnonzero(self.near_mask(points, threshold))
        if near.size:
            out[near] = self.signed_distance(points[near])
        return out

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) exact signed distance (m, negative inside) of (N, 3) object-frame points.

        The distance is libigl's exact point-triangle distance; the sign comes from the
        angle-weighted pseudonormal at the closest point, which is exact for the closed,
        consistently oriented meshes :class:`ObjectMesh` guarantees and costs nothing beyond
        the closest-point query (the winding number is ~5x slower near the surface). As a guard
        against overlapping parts (where pseudonormals can fail), meshes whose lattice winding
        number reaches 2 use :meth:`ObjectMesh.signed_distance` throughout, and every point
        deeper than half a voxel diagonal must agree with the exact ray-crossing occupancy of
        its voxel; points that do not are re-signed with the winding number.
        """
        q = np.ascontiguousarray(points, np.float64)
        if q.size == 0:
            return np.zeros(0)
        igl = _libigl()
        if igl is None or self.overlapping:
            return self.mesh.signed_distance(q)
        s, _, _, _ = igl.signed_distance(
            q, self._mesh_v, self._mesh_f, igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
        )
        lat = self.lattice
        ijk = np.floor((q - lat.origin) / lat.pitch).astype(np.int64)
        inside_lat = np.all((ijk >= 0) & (ijk < np.asarray(lat.shape)), axis=1)
        occ = np.zeros(len(q), bool)
        i = np.flatnonzero(inside_lat)
        a, b, c = ijk[i, 0], ijk[i, 1], ijk[i, 2]
        occ[i] = self.prefix[a, b, c + 1] > self.prefix[a, b, c]
        deep = np.abs(s) > 0.5 * math.sqrt(3.0) * lat.pitch
        bad = np.flatnonzero(deep & ((s < 0) != occ))
        if bad.size:
            s[bad] = self.mesh.signed_distance(q[bad])
        return s


_OBJECT_CACHE: OrderedDict[tuple[str, float, int], PreparedObject] = OrderedDict()
_MESH_CACHE: OrderedDict[str, ObjectMesh] = OrderedDict()
_CACHE_SIZE = 16


def clear_object_cache() -> None:
    """Forget prepared objects and converted sequence meshes (e.g. to time a cold start)."""
    _OBJECT_CACHE.clear()
    _MESH_CACHE.clear()


def prepare_object(mesh: ObjectMesh, config: PhysicalConfig | None = None) -> PreparedObject:
    """The :class:`PreparedObject` of ``mesh`` for ``config``'s pitch (cached, LRU of 16)."""
    cfg = config or PhysicalConfig()
    cfg.validate()
    key = (mesh.fingerprint, float(cfg.pitch_m), int(cfg.prefilter_resolution))
    hit = _OBJECT_CACHE.get(key)
    if hit is not None:
        _OBJECT_CACHE.move_to_end(key)
        return hit
    # The grid must reach beyond the contact distance so points outside it are provably far.
    padding = max(0.01, 2.0 * max(cfg.contact_threshold_m, cfg.phy_joint_threshold_m))
    prepared = PreparedObject(mesh, cfg.pitch_m, int(cfg.prefilter_resolution), padding)
    _OBJECT_CACHE[key] = prepared
    while len(_OBJECT_CACHE) > _CACHE_SIZE:
        _OBJECT_CACHE.popitem(last=False)
    return prepared


def object_mesh_of(seq: object) -> ObjectMesh:
    """The validated :class:`ObjectMesh` of a ``HOISequence`` (object frame), cached by content."""
    tm = seq.object_mesh_trimesh()  # type: ignore[attr-defined]
    v = np.ascontiguousarray(tm.vertices, np.float64)
    f = np.ascontiguousarray(tm.faces, np.int64)
    key = hashlib.sha256(v.tobytes() + f.tobytes()).hexdigest()
    hit = _MESH_CACHE.get(key)
    if hit is not None:
        _MESH_CACHE.move_to_end(key)
        return hit
    try:
        mesh = ObjectMesh.from_arrays(v, f, name=str(getattr(seq, "object_name", "object")))
    except HoisynthError as exc:
        raise EvaluationError(
            f"the sequence's object mesh is unusable for metrics: {exc}"
        ) from None
    _MESH_CACHE[key] = mesh
    while len(_MESH_CACHE) > _CACHE_SIZE:
        _MESH_CACHE.popitem(last=False)
    return mesh


# ----------------------------------------------------------------------------------------------
# Per-hand metrics
# ----------------------------------------------------------------------------------------------


def _nanmean(x: np.ndarray) -> float:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


@dataclass
class HandPhysicalMetrics:
    """Per-frame physical quantities of one hand (F evaluated frames) and their aggregates.

    Attributes:
        side: ``"right"`` or ``"left"``.
        frames: (F,) int64 indices of the evaluated frames in the sequence.
        num_vertices: vertices of the hand mesh (V).
        hand_area_cm2: surface area of the posed hand mesh (Area(M_h)).
        iv_cm3: (F,) voxel interpenetration volume.
        penetrating_vertices: (F,) int64 vertices with ``d < 0``.
        depth_max_mm: (F,) deepest penetration (0 if none).
        depth_mean_mm: (F,) mean depth over penetrating vertices (0 if none).
        contact_vertices: (F,) int64 vertices with ``d <= delta``.
        contact_ratio: (F,) ``contact_vertices / V``.
        in_contact: (F,) bool, at least ``in_contact_min_vertices`` contact vertices.
        ivu_cm: (F,) ``iv / (contact_ratio * area)`` in cm, NaN on frames without contact.
        joint_min_distance_m: (F,) smallest signed distance of the hand's 21 keypoints to the
            object (NaN when no joints were given).
        surface_vertices: (F,) int64 vertices with *unsigned* distance ``|d| < delta`` (inside
            or outside; DiffH2O's released contact count, :mod:`hoisynth.eval.protocols`).
    """

    side: str
    frames: np.ndarray
    num_vertices: int
    hand_area_cm2: float
    iv_cm3: np.ndarray
    penetrating_vertices: np.ndarray
    depth_max_mm: np.ndarray
    depth_mean_mm: np.ndarray
    contact_vertices: np.ndarray
    contact_ratio: np.ndarray
    in_contact: np.ndarray
    ivu_cm: np.ndarray
    joint_min_distance_m: np.ndarray
    surface_vertices: np.ndarray | None = None

    @property
    def contact_frames(self) -> np.ndarray:
        """(F,) bool, frames with ``CR_t > 0`` (FlowHOI's set T_c)."""
        return self.contact_vertices > 0

    def summary(self) -> dict[str, float]:
        """Sequence aggregates of this hand (see the module table); NaN where undefined."""
        c = self.contact_frames
        return {
            "iv_cm3": float(self.iv_cm3.mean()),
            "iv_vertex_count": float(self.penetrating_vertices.mean()),
            "id_max_mm": float(self.depth_max_mm.mean()),
            "id_max_seq_mm": float(self.depth_max_mm.max()),
            "id_mean_mm": float(self.depth_mean_mm.mean()),
            "cr": float(self.contact_ratio.mean()),
            "cr_contact": float(self.contact_ratio[c].mean()) if c.any() else float("nan"),
            "ivu_cm": _nanmean(self.ivu_cm),
            "in_contact_fraction": float(self.in_contact.mean()),
        }


def _check_hand_inputs(
    vertices: np.ndarray, faces: np.ndarray, rotations: np.ndarray, translations: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    r = np.asarray(rotations, np.float64)
    t = np.asarray(translations, np.float64)
    if v.ndim != 3 or v.shape[2] != 3 or v.shape[0] == 0:
        raise EvaluationError(f"hand vertices must have shape (F, V, 3), got {v.shape}")
    n = v.shape[0]
    if f.ndim != 2 or f.shape[1] != 3 or f.size == 0 or f.min() < 0 or f.max() >= v.shape[1]:
        raise EvaluationError(f"hand faces must be (M, 3) indices into {v.shape[1]} vertices")
    if r.shape != (n, 3, 3) or t.shape != (n, 3):
        raise EvaluationError(
            f"object rotations {r.shape} / translations {t.shape} must be ({n}, 3, 3) / ({n}, 3)"
        )
    if not (np.isfinite(v).all() and np.isfinite(r).all() and np.isfinite(t).all()):
        raise EvaluationError("hand vertices or object poses contain NaN/inf; clean the motion")
    return v, f, r, t


def _to_object_frame(x: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(F, N, 3) world points -> object frame, ``R^T (x - t)`` per frame."""
    return np.matmul(x - t[:, None, :], r)


def _mesh_area(v: np.ndarray, f: np.ndarray) -> float:
    tri = v[f]
    return float(
        0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    )


def _overlapping_frames(v_obj: np.ndarray, lattice: Lattice) -> np.ndarray:
    lo = lattice.origin
    hi = lattice.origin + np.asarray(lattice.shape) * lattice.pitch
    vmin, vmax = v_obj.min(axis=1), v_obj.max(axis=1)
    return np.flatnonzero(np.all((vmax >= lo) & (vmin <= hi), axis=1))


def _iv_scanline(v_obj: np.ndarray, faces: np.ndarray, obj: PreparedObject) -> np.ndarray:
    """(F,) voxel counts inside both, by ray crossings of the hand on the object lattice."""
    n, nv = v_obj.shape[:2]
    counts = np.zeros(n, np.int64)
    frames = _overlapping_frames(v_obj, obj.lattice)
    per_chunk = max(1, (1 << 18) // len(faces))
    for s in range(0, frames.size, per_chunk):
        sel = frames[s : s + per_chunk]
        k = sel.size
        flat_v = v_obj[sel].reshape(-1, 3)
        flat_f = (faces[None] + (np.arange(k) * nv)[:, None, None]).reshape(-1, 3)
        group = np.repeat(np.arange(k), len(faces))
        cr = column_crossings(flat_v, flat_f, obj.lattice, group)
        counts[sel] = count_inside_both(cr, obj.prefix, obj.lattice, k)
    return counts


def _iv_winding(v_obj: np.ndarray, faces: np.ndarray, obj: PreparedObject) -> np.ndarray:
    """(F,) the same counts by per-voxel winding numbers (hand: libigl fast winding number,
    object: :meth:`ObjectMesh.contains`) in the overlap of the two bounding boxes."""
    import igl

    lat = obj.lattice
    counts = np.zeros(len(v_obj), np.int64)
    centres = lat.centres()
    for i in _overlapping_frames(v_obj, lat):
        lo = np.floor((v_obj[i].min(axis=0) - lat.origin) / lat.pitch).astype(int)
        hi = np.ceil((v_obj[i].max(axis=0) - lat.origin) / lat.pitch).astype(int)
        lo, hi = np.maximum(lo, 0), np.minimum(hi, lat.shape)
        if np.any(hi <= lo):
            continue
        box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
        q = centres[box].reshape(-1, 3)
        in_obj = obj.mesh.contains(q)
        if not in_obj.any():
            continue
        wn = igl.fast_winding_number(np.ascontiguousarray(v_obj[i]), faces, q[in_obj])
        counts[i] = int(np.count_nonzero(wn > 0.5))
    return counts


def hand_physical_metrics(
    hand_vertices: np.ndarray,
    hand_faces: np.ndarray,
    obj: PreparedObject | ObjectMesh,
    object_rotations: np.ndarray,
    object_translations: np.ndarray,
    config: PhysicalConfig | None = None,
    side: str = "right",
    frames: np.ndarray | None = None,
    hand_joints: np.ndarray | None = None,
) -> HandPhysicalMetrics:
    """Physical metrics of one hand against one rigid object, on F frames at once.

    Args:
        hand_vertices: (F, V, 3) posed hand vertices in the world (metres), a watertight mesh.
        hand_faces: (M, 3) int64 hand triangles (outward-oriented).
        obj: the object (object frame), prepared or not.
        object_rotations: (F, 3, 3) object-to-world rotations.
        object_translations: (F, 3) object positions (``x_world = R x_obj + t``).
        config: metric settings (only the per-frame ones are used here).
        side: label stored in the result.
        frames: (F,) frame indices stored in the result (default ``0..F-1``).
        hand_joints: optional (F, J, 3) keypoints in the world, for Phy.

    Returns:
        The :class:`HandPhysicalMetrics`.
    """
    cfg = config or PhysicalConfig()
    cfg.validate()
    v, f, r, t = _check_hand_inputs(
        hand_vertices, hand_faces, object_rotations, object_translations
    )
    prepared = obj if isinstance(obj, PreparedObject) else prepare_object(obj, cfg)
    n, nv = v.shape[:2]
    delta = float(cfg.contact_threshold_m)
    v_obj = _to_object_frame(v, r, t)
    sd = prepared.signed_distance_near(v_obj.reshape(-1, 3), delta).reshape(n, nv)

    pen = sd < 0.0
    n_pen = pen.sum(axis=1)
    depth = np.where(pen, -sd, 0.0)
    depth_max = depth.max(axis=1)
    depth_mean = np.divide(depth.sum(axis=1), n_pen, out=np.zeros(n), where=n_pen > 0)
    n_contact = (sd <= delta).sum(axis=1)
    n_surface = (np.abs(sd) < delta).sum(axis=1)  # exact where |d| may be < delta
    ratio = n_contact / float(nv)

    if cfg.iv_method == "scanline":
        voxels = _iv_scanline(v_obj, f, prepared)
    else:
        voxels = _iv_winding(v_obj, f, prepared)
    iv = voxels * prepared.lattice.pitch**3 * M3_TO_CM3

    sample = np.unique(np.linspace(0, n - 1, min(n, 8)).round().astype(int))
    area_cm2 = float(np.mean([_mesh_area(v[i], f) for i in sample])) * M2_TO_CM2
    ivu = np.full(n, np.nan)
    has = n_contact > 0
    ivu[has] = iv[has] / (ratio[has] * area_cm2)

    joint_min = np.full(n, np.nan)
    if hand_joints is not None:
        j = np.asarray(hand_joints, np.float64)
        if j.ndim != 3 or j.shape[0] != n or j.shape[2] != 3:
            raise EvaluationError(f"hand joints must have shape ({n}, J, 3), got {j.shape}")
        j_obj = _to_object_frame(j, r, t)
        joint_min = prepared.signed_distance(j_obj.reshape(-1, 3)).reshape(n, -1).min(axis=1)

    idx = np.arange(n, dtype=np.int64) if frames is None else np.asarray(frames, np.int64)
    if idx.shape != (n,):
        raise EvaluationError(f"frames must have shape ({n},), got {idx.shape}")
    return HandPhysicalMetrics(
        side=side,
        frames=idx,
        num_vertices=int(nv),
        hand_area_cm2=area_cm2,
        iv_cm3=iv,
        penetrating_vertices=n_pen.astype(np.int64),
        depth_max_mm=depth_max * M_TO_MM,
        depth_mean_mm=depth_mean * M_TO_MM,
        contact_vertices=n_contact.astype(np.int64),
        contact_ratio=ratio,
        in_contact=n_contact >= cfg.in_contact_min_vertices,
        ivu_cm=ivu,
        joint_min_distance_m=joint_min,
        surface_vertices=n_surface.astype(np.int64),
    )


# ----------------------------------------------------------------------------------------------
# Sequence metrics
# ----------------------------------------------------------------------------------------------


def interaction_start_frame(
    seq: object,
    hands: dict[str, HandPhysicalMetrics] | None = None,
    override: int | None = None,
    min_contact_vertices: int = CONTACT_MIN_VERTICES,
    speed_threshold: float = STILL_SPEED_M_S,
) -> tuple[int, str]:
    """First frame of the interaction phase and where it came from.

    Order: ``override``; ``labels["grasp_frame"]``; DiffH2O's boundary (the first evaluated frame
    whose object lateral and vertical speeds both exceed ``speed_threshold`` m/s while some hand
    has ``min_contact_vertices`` vertices in contact, using ``hands``' contact counts); else 0.

    Returns:
        ``(frame, source)`` with source ``"argument"``, ``"label"``, ``"diffh2o_boundary"`` or
        ``"start"``.
    """
    t = int(seq.num_frames)  # type: ignore[attr-defined]
    if override is not None:
        if not 0 <= int(override) < t:
            raise EvaluationError(f"interaction_start={override} is outside [0, {t})")
        return int(override), "argument"
    labels = getattr(seq, "labels", {}) or {}
    g = labels.get("grasp_frame")
    if isinstance(g, int) and not isinstance(g, bool) and 0 <= g < t:
        return int(g), "label"
    if hands and t >= 2:
        from hoisynth.data.boundary import object_speeds

        lateral, vertical = object_speeds(seq.object_transl, float(seq.fps))  # type: ignore[attr-defined]
        first = next(iter(hands.values()))
        counts = np.max([h.contact_vertices for h in hands.values()], axis=0)
        for k, f in enumerate(first.frames):
            if lateral[f] > speed_threshold and vertical[f] > speed_threshold:
                if counts[k] >= min_contact_vertices:
                    return int(f), "diffh2o_boundary"
    return 0, "start"


@dataclass
class SequencePhysicalMetrics:
    """Physical metrics of one sequence.

    Attributes:
        hands: side -> per-hand metrics (present hands only).
        frames: (F,) evaluated frame indices.
        pitch_m: voxel pitch used for ``iv_cm3``.
        interaction_start: first frame of the interaction phase (Phy).
        interaction_start_source: how it was found (see :func:`interaction_start_frame`).
        phy_contact: Phy condition (i), a hand joint within 5 mm on every interaction frame.
        phy_above_ground: Phy condition (ii), the object never below the ground plane.
        object_min_z_m: lowest object vertex height over all frames (metres).
    """

    hands: dict[str, HandPhysicalMetrics]
    frames: np.ndarray
    pitch_m: float
    interaction_start: int
    interaction_start_source: str
    phy_contact: bool
    phy_above_ground: bool
    object_min_z_m: float
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def phy(self) -> bool:
        """LatentHOI/FlowHOI heuristic physical plausibility of the sequence."""
        return bool(self.phy_contact and self.phy_above_ground)

    def in_contact(self) -> dict[str, np.ndarray]:
        """side -> (F,) bool per-frame in-contact flags."""
        return {side: h.in_contact for side, h in self.hands.items()}

    def summary(self) -> dict[str, float]:
        """Flat per-sequence metrics: hand aggregates averaged over the present hands (NaN
        entries, e.g. ``ivu_cm`` of a hand without contact, are left out of the average), plus
        ``phy`` (0/1) and per-hand values prefixed ``right_``/``left_``."""
        per_hand = {side: h.summary() for side, h in self.hands.items()}
        out: dict[str, float] = {}
        for key in next(iter(per_hand.values())):
            out[key] = _nanmean(np.array([s[key] for s in per_hand.values()]))
        out["phy"] = float(self.phy)
        for side, s in per_hand.items():
            for key, value in s.items():
                out[f"{side}_{key}"] = value
        out.update(self.extra)
        return out


def physical_metrics(
    seq: object,
    hand_model: object,
    object_mesh: ObjectMesh | None = None,
    config: PhysicalConfig | None = None,
    interaction_start: int | None = None,
    frames: np.ndarray | list[int] | None = None,
) -> SequencePhysicalMetrics:
    """All physical metrics of a ``HOISequence`` (see the module docstring for definitions).

    Args:
        seq: the motion (:class:`~hoisynth.data.sequence.HOISequence`).
        hand_model: the hand model its poses are for (``use_pca=False``), e.g. ``OpenHand()``.
        object_mesh: the object in its own frame; default: the sequence's mesh.
        config: settings (pitch, contact threshold, frame stride, ...).
        interaction_start: first interaction frame for Phy (default: see
            :func:`interaction_start_frame`).
        frames: evaluate exactly these frame indices (increasing, unique, in range) instead of
            every ``config.frame_stride``-th frame (the papers' protocols pick their own frames,
            :mod:`hoisynth.eval.protocols`).

    Returns:
        A :class:`SequencePhysicalMetrics`; ``.summary()`` gives the flat per-sequence numbers.
    """
    cfg = config or PhysicalConfig()
    cfg.validate()
    mesh = object_mesh if object_mesh is not None else object_mesh_of(seq)
    prepared = prepare_object(mesh, cfg)
    t = int(seq.num_frames)  # type: ignore[attr-defined]
    if frames is None:
        frames = np.arange(0, t, int(cfg.frame_stride), dtype=np.int64)
    else:
        frames = np.asarray(frames, np.int64).reshape(-1)
        if frames.size == 0 or frames[0] < 0 or frames[-1] >= t or np.any(np.diff(frames) <= 0):
            raise EvaluationError(
                f"frames must be increasing, unique indices in [0, {t}); got {frames.tolist()}"
            )
    with torch.inference_mode():
        outputs = seq.hand_outputs(hand_model, frames=frames)  # type: ignore[attr-defined]
    if not outputs:
        raise EvaluationError("the sequence has no present hand; mark a hand present")
    rot_all = seq.object_rotations()  # type: ignore[attr-defined]
    transl_all = np.asarray(seq.object_transl, np.float64)  # type: ignore[attr-defined]
    rot, transl = rot_all[frames], transl_all[frames]
    hands: dict[str, HandPhysicalMetrics] = {}
    for side, out in outputs.items():
        hands[side] = hand_physical_metrics(
            out.vertices.detach().cpu().double().numpy(),
            out.faces.detach().cpu().numpy(),
            prepared,
            rot,
            transl,
            cfg,
            side=side,
            frames=frames,
            hand_joints=out.joints.detach().cpu().double().numpy(),
        )
    start, source = interaction_start_frame(
        seq, hands, interaction_start, min_contact_vertices=cfg.in_contact_min_vertices
    )
    # Object vertices in the world per frame (z for the ground test, motion for "held").
    world = np.matmul(prepared.mesh.vertices[None], np.swapaxes(rot_all, 1, 2))
    world += transl_all[:, None, :]
    min_z_t = world[..., 2].min(axis=1)
    min_z = float(min_z_t.min())
    phase = frames >= start
    if cfg.phy_phase == "held":
        fps = float(seq.fps)  # type: ignore[attr-defined]
        step = np.linalg.norm(np.diff(world, axis=0), axis=2).max(axis=1) * fps
        # Forward difference; the last frame repeats the previous speed.
        moving = np.append(step, step[-1:] if t > 1 else [0.0]) > cfg.still_speed_m_s
        lifted = min_z_t > cfg.ground_z_m + cfg.support_tolerance_m
        phase &= (moving | lifted)[frames]
    if cfg.phy_points == "joints":
        nearest = np.min([h.joint_min_distance_m for h in hands.values()], axis=0)
        near = nearest <= cfg.phy_joint_threshold_m
    else:  # any hand vertex within the contact distance
        near = np.any([h.contact_vertices > 0 for h in hands.values()], axis=0)
    phy_contact = bool(np.all(near[phase]))
    return SequencePhysicalMetrics(
        hands=hands,
        frames=frames,
        pitch_m=float(cfg.pitch_m),
        interaction_start=start,
        interaction_start_source=source,
        phy_contact=phy_contact,
        phy_above_ground=bool(min_z >= cfg.ground_z_m - cfg.ground_tolerance_m),
        object_min_z_m=min_z,
    )


# ----------------------------------------------------------------------------------------------
# Benchmark
# ----------------------------------------------------------------------------------------------


@dataclass
class PhysicalBenchmark:
    """Timing of :func:`physical_metrics` on one synthetic two-hand sequence.

    Attributes:
        seconds_per_sequence: median wall time with the object already prepared (cached), the
            usual case when many motions share an object.
        cold_seconds: the first run, including the object's preparation (occupancy lattice and
            prefilter grid).
        runs: every warm run's seconds.
        cpu_seconds_per_sequence: median CPU time of this process per warm run (all threads);
            on a shared machine it shows the cost without waiting for other processes.
        num_frames, num_hands, vertices_per_hand, object_faces, pitch_m, iv_method: the setup.
        summary_values: the metric summary of the benchmark sequence (sanity check).
    """

    seconds_per_sequence: float
    cold_seconds: float
    runs: list[float]
    cpu_seconds_per_sequence: float
    num_frames: int
    num_hands: int
    vertices_per_hand: int
    object_faces: int
    pitch_m: float
    iv_method: str
    summary_values: dict[str, float]

    def summary(self) -> str:
        """One line for the CLI."""
        return (
            f"physical metrics: {self.seconds_per_sequence:.3f} s per {self.num_frames}-frame "
            f"{self.num_hands}-hand sequence (object cached; {self.cold_seconds:.3f} s cold; "
            f"{self.cpu_seconds_per_sequence:.3f} s CPU), "
            f"{self.vertices_per_hand} vertices per hand, {self.object_faces}-face object, "
            f"pitch {self.pitch_m * 1000:g} mm, {self.iv_method}"
        )


def benchmark_sequence(num_frames: int = 200, seed: int = 0, target_faces: int = 5000) -> object:
    """A two-hand ``HOISequence`` for timing: a ~``target_faces`` torus (6 cm / 2 cm radii) rests
    on the table for 30% of the frames while OpenHand hands approach it, then both hands hold
    it (palms pressed 3 mm into the tube) while it is lifted, carried and tilted."""
    from scipy.spatial.transform import Rotation

    from hoisynth.data.sequence import HandTrack, HOISequence
    from hoisynth.geometry.bench import benchmark_torus
    from hoisynth.hands import create

    if num_frames < 10:
        raise EvaluationError(f"num_frames={num_frames} is too short; use at least 10")
    rng = np.random.default_rng(seed)
    mesh = benchmark_torus(target_faces)
    model = create("openhand", flat_hand_mean=True)
    fps = 30.0
    grasp = int(0.3 * num_frames)
    u = np.clip((np.arange(num_frames) - grasp) / max(1, num_frames - 1 - grasp), 0.0, 1.0)
    s = u**3 * (10 - 15 * u + 6 * u**2)  # minimum-jerk progress of the carried phase
    obj_t = np.stack([0.12 * s, 0.05 * np.sin(np.pi * s), 0.02 + 0.15 * s], axis=1)
    obj_aa = np.stack([np.radians(30.0) * s, np.zeros_like(s), np.zeros_like(s)], axis=1)
    obj_r = Rotation.from_rotvec(obj_aa).as_matrix()

    hands = {}
    for side, sx in (("right", 1.0), ("left", -1.0)):
        pose = rng.normal(0.0, 0.08, 45)
        # Fingers along the tube (y), palm facing down onto it.
        r_rel = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]) * Rotation.from_rotvec(
            [sx * np.pi / 2, 0.0, 0.0]
        )
        aa_rel = r_rel.as_rotvec()
        with torch.no_grad():
            out = model.forward(
                torch.tensor(aa_rel[None], dtype=torch.float32),
                torch.tensor(pose[None], dtype=torch.float32),
                torch.zeros(1, 3),
                side=side,
            )
        verts = out.vertices[0].double().numpy()
        wrist = out.joints[0, 0].double().numpy()
        # Centre the hand over the tube at x = +-6 cm and lower it until it sinks 3 mm in.
        shift = np.array([sx * 0.06, 0.0, 0.0]) - verts.mean(axis=0)
        shift[2] = 0.02 + 0.02 - verts[:, 2].min() + 0.02

        def deepest(dz: float, verts=verts, shift=shift) -> float:
            return float(mesh.signed_distance(verts + shift - [0.0, 0.0, dz]).min())

        lo, hi = 0.0, 0.08
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if deepest(mid) > -0.003 else (lo, mid)
        t_rel = shift - np.array([0.0, 0.0, lo])  # hand translation relative to the object
        # Approach: start 25 cm away and move in with minimum jerk until the grasp frame.
        a = np.clip(np.arange(num_frames) / max(1, grasp), 0.0, 1.0)
        a = a**3 * (10 - 15 * a + 6 * a**2)
        away = np.array([sx * 0.25, -0.1, 0.15])[None] * (1.0 - a)[:, None]
        # Compose the object pose with the relative hand pose; forward rotates about the wrist.
        orient = (Rotation.from_matrix(obj_r) * r_rel).as_rotvec()
        transl = np.einsum("tij,j->ti", obj_r, wrist + t_rel) + obj_t + away - wrist[None]
        hands[side] = HandTrack(
            global_orient=orient.astype(np.float32),
            hand_pose=np.repeat(pose[None], num_frames, 0).astype(np.float32),
            transl=transl.astype(np.float32),
        )
    return HOISequence(
        fps=fps,
        object_name=mesh.name,
        object_transl=obj_t.astype(np.float32),
        object_orient=obj_aa.astype(np.float32),
        hands=hands,
        hand_model="openhand",
        object_vertices=mesh.vertices.astype(np.float32),
        object_faces=mesh.faces.astype(np.int64),
        labels={"grasp_frame": grasp},
    )


def benchmark_physical(
    num_frames: int = 200,
    pitch_m: float = 0.005,
    repeats: int = 3,
    seed: int = 0,
    target_faces: int = 5000,
    iv_method: Literal["scanline", "winding"] = "scanline",
) -> PhysicalBenchmark:
    """Seconds per sequence of :func:`physical_metrics` on all frames of a synthetic
    ``num_frames``-frame two-hand OpenHand sequence with a ~``target_faces`` object
    (``hoisynth bench eval``). Includes posing the hands; see :class:`PhysicalBenchmark`."""
    from hoisynth.hands import create

    if repeats < 1:
        raise EvaluationError(f"repeats={repeats} must be >= 1")
    seq = benchmark_sequence(num_frames, seed, target_faces)
    model = create("openhand", flat_hand_mean=True)
    cfg = PhysicalConfig(pitch_m=pitch_m, iv_method=iv_method)
    clear_object_cache()
    start = time.perf_counter()
    result = physical_metrics(seq, model, config=cfg)
    cold = time.perf_counter() - start
    runs, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = physical_metrics(seq, model, config=cfg)
        runs.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    first = next(iter(result.hands.values()))
    return PhysicalBenchmark(
        seconds_per_sequence=float(np.median(runs)),
        cold_seconds=cold,
        runs=runs,
        cpu_seconds_per_sequence=float(np.median(cpu)),
        num_frames=num_frames,
        num_hands=len(result.hands),
        vertices_per_hand=first.num_vertices,
        object_faces=int(len(object_mesh_of(seq).faces)),
        pitch_m=pitch_m,
        iv_method=iv_method,
        summary_values=result.summary(),
    )
