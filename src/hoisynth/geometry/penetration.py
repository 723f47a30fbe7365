"""How deep one surface's points are inside another closed surface given by its vertices and
outward vertex normals (hand into hand), and the normals themselves: kernels shared by the
functional metrics (:mod:`hoisynth.eval.functional`) and the contact-consistent post-processing
(:mod:`hoisynth.refine_track`)."""

from __future__ import annotations

import numpy as np


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(T, V, 3) unit area-weighted vertex normals of a (T, V, 3) mesh batch with (M, 3) faces
    (outward for an outward-oriented mesh); one sparse product for all frames."""
    from scipy import sparse

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    t, nv = v.shape[:2]
    a, b, c = v[:, f[:, 0]], v[:, f[:, 1]], v[:, f[:, 2]]
    e1, e2 = b - a, c - a
    fn = np.stack(  # cross product (T, M, 3), length = 2 x area (np.cross is slower)
        [
            e1[..., 1] * e2[..., 2] - e1[..., 2] * e2[..., 1],
            e1[..., 2] * e2[..., 0] - e1[..., 0] * e2[..., 2],
            e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0],
        ],
        axis=-1,
    )
    rows = f.reshape(-1)
    cols = np.repeat(np.arange(len(f)), 3)
    incidence = sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(nv, len(f)))
    n = (incidence @ fn.transpose(1, 0, 2).reshape(len(f), -1)).reshape(nv, t, 3)
    n = n.transpose(1, 0, 2)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def mesh_penetration_depth(
    points: np.ndarray,
    other_vertices: np.ndarray,
    other_normals: np.ndarray,
    max_depth: float = 0.05,
    directions: bool = False,
) -> tuple[np.ndarray, ...]:
    """How deep points are inside a closed surface given by its vertices and outward normals:
    per frame the deepest point's depth (m, 0 if none is inside), its index and the index of
    the surface vertex nearest to it (both -1 if none).

    A point is inside by ``d`` when its offset from the surface's nearest vertex, projected on
    that vertex's normal, is ``-d`` < 0 (point-to-plane distance; for a dense mesh such as a
    hand's 3,202 vertices it is close to the exact signed distance near the surface, and it
    needs one k-d tree per frame instead of a mesh distance structure). Only points within the
    other surface's bounding box are queried; depths beyond ``max_depth`` are not looked for.

    Args:
        points: (T, P, 3) query points.
        other_vertices: (T, V, 3) the surface's vertices.
        other_normals: (T, V, 3) their unit outward normals.
        directions: also return (T, 3) the unit mean of the nearest normals of all the points
            inside (0 where none is): the way out, steadier than the deepest point's normal.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, np.float64)
    q = np.asarray(other_vertices, np.float64)
    n = np.asarray(other_normals, np.float64)
    t = p.shape[0]
    depth = np.zeros(t)
    index = np.full(t, -1, np.int64)
    surface = np.full(t, -1, np.int64)
    way_out = np.zeros((t, 3))
    lo, hi = q.min(axis=1), q.max(axis=1)  # (T, 3)
    p_lo, p_hi = p.min(axis=1), p.max(axis=1)
    overlap = np.all((p_lo <= hi) & (p_hi >= lo), axis=1)
    for i in np.nonzero(overlap)[0]:
        box = np.all((p[i] >= lo[i]) & (p[i] <= hi[i]), axis=1)
        if not box.any():
            continue
        cand = np.nonzero(box)[0]
        # The surface's vertices near the candidates (a nearest vertex is within max_depth).
        c_lo, c_hi = p[i, cand].min(axis=0) - max_depth, p[i, cand].max(axis=0) + max_depth
        near = np.nonzero(np.all((q[i] >= c_lo) & (q[i] <= c_hi), axis=1))[0]
        dist, k_near = cKDTree(q[i, near]).query(p[i, cand], distance_upper_bound=max_depth)
        ok = np.isfinite(dist)
        if not ok.any():
            continue
        cand, nearest = cand[ok], near[k_near[ok]]
        signed = np.einsum("ij,ij->i", p[i, cand] - q[i, nearest], n[i, nearest])
        k = int(signed.argmin())
        if signed[k] < 0:
            depth[i], index[i], surface[i] = -signed[k], cand[k], nearest[k]
            if directions:
                mean = n[i, nearest[signed < 0]].sum(axis=0)
                way_out[i] = mean / max(float(np.linalg.norm(mean)), 1e-12)
    if directions:
        return depth, index, surface, way_out
    return depth, index, surface


def hand_hand_depth(
    right: np.ndarray, left: np.ndarray, right_faces: np.ndarray, left_faces: np.ndarray
) -> np.ndarray:
    """(T,) deepest vertex of either hand inside the other (m, 0 if none), from (T, V, 3)
    world vertices (:func:`mesh_penetration_depth` both ways; normals only on the frames
    whose bounding boxes overlap)."""
    r, le = np.asarray(right, np.float64), np.asarray(left, np.float64)
    overlap = np.all((r.min(axis=1) <= le.max(axis=1)) & (r.max(axis=1) >= le.min(axis=1)), axis=1)
    depth = np.zeros(r.shape[0])
    idx = np.nonzero(overlap)[0]
    if idx.size:
        r, le = r[idx], le[idx]
        d1, _, _ = mesh_penetration_depth(r, le, vertex_normals(le, left_faces))
        d2, _, _ = mesh_penetration_depth(le, r, vertex_normals(r, right_faces))
        depth[idx] = np.maximum(d1, d2)
    return depth
