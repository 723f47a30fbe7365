"""Exact inside tests of voxel centres by casting +z rays through a closed triangle mesh.

Why not a point-wise winding number: the interpenetration volume needs "is this voxel centre
inside the hand" for thousands of voxels on hundreds of frames, and the posed hand changes every
frame (a new BVH per frame). Instead every triangle is rasterised onto the columns of the voxel
lattice (the x-y centres): where a column's +z ray crosses a triangle we record the height and
the crossing direction. Along a ray the winding number of a closed mesh is the running sum of
``+1`` (entering: the face looks down, n_z < 0) and ``-1`` (leaving: n_z > 0), so every column
is split into intervals of constant winding number. This is the generalized winding number of a
closed mesh evaluated exactly on the lattice, and it costs one pass over the triangles.

Robustness: a column centre exactly on a shared edge or vertex of the projection must be counted
by exactly one of two triangles on the same side of the surface, and by both or neither of a
front/back pair at a silhouette. The rasteriser uses the top-left fill rule on edge functions
that are computed with a canonical vertex order (lower vertex index first), so the two
triangles sharing an edge get bitwise opposite edge values. Vertical triangles (zero projected
area) never cross a +z ray.

Lattice convention: a :class:`Lattice` has voxel centres at ``origin + (i + 0.5) * pitch`` for
``i`` in ``[0, n)`` per axis (metres). A crossing at height ``z`` affects the voxel centres
strictly above it, so a centre exactly on a horizontal face belongs to the region below the face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Triangles are rasterised in chunks of this many (bounds the temporary arrays to ~100 MB).
_TRI_CHUNK = 1 << 19


@dataclass(frozen=True)
class Lattice:
    """A regular voxel lattice (metres).

    Attributes:
        origin: (3,) corner of voxel (0, 0, 0); its centre is ``origin + pitch / 2``.
        pitch: voxel edge length in metres.
        shape: voxels per axis (nx, ny, nz).
    """

    origin: np.ndarray
    pitch: float
    shape: tuple[int, int, int]

    @classmethod
    def covering(cls, bounds: np.ndarray, pitch: float) -> Lattice:
        """The lattice of pitch ``pitch`` anchored at integer multiples of the pitch (so two
        boxes in the same frame share voxel centres) covering the (2, 3) ``bounds``."""
        lo = np.floor(np.asarray(bounds[0], np.float64) / pitch) * pitch
        hi = np.asarray(bounds[1], np.float64)
        n = np.maximum(np.ceil((hi - lo) / pitch).astype(np.int64), 1)
        return cls(lo, float(pitch), (int(n[0]), int(n[1]), int(n[2])))

    def centres(self) -> np.ndarray:
        """(nx, ny, nz, 3) voxel centre positions."""
        axes = [self.origin[a] + (np.arange(self.shape[a]) + 0.5) * self.pitch for a in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def count_below(self, z: np.ndarray) -> np.ndarray:
        """Number of voxel centres of a column at or below height ``z`` (clipped to [0, nz])."""
        k = np.floor((z - self.origin[2]) / self.pitch - 0.5).astype(np.int64) + 1
        return np.clip(k, 0, self.shape[2])


@dataclass
class Crossings:
    """Ray-triangle crossings of lattice columns, one entry per (triangle, column) hit.

    Attributes:
        group: (N,) int64 group (frame) of the triangle.
        ix, iy: (N,) int64 column indices.
        z: (N,) float64 crossing height in metres.
        sign: (N,) int64 +1 entering (face looks down), -1 leaving.
    """

    group: np.ndarray
    ix: np.ndarray
    iy: np.ndarray
    z: np.ndarray
    sign: np.ndarray


def _edge(
    u: np.ndarray, v: np.ndarray, iu: np.ndarray, iv: np.ndarray, px: np.ndarray, py: np.ndarray
) -> np.ndarray:
    """Edge function of directed edge u -> v at points p, evaluated from the lower-index vertex
    so that the reversed edge gives exactly the negated value."""
    swap = iu > iv
    a = np.where(swap[:, None], v, u)
    b = np.where(swap[:, None], u, v)
    e = (b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (b[:, 1] - a[:, 1]) * (px - a[:, 0])
    return np.where(swap, -e, e)


def _crossings_chunk(
    tri: np.ndarray, idx: np.ndarray, group: np.ndarray, lattice: Lattice
) -> Crossings | None:
    ox, oy = lattice.origin[0], lattice.origin[1]
    p = lattice.pitch
    nx, ny = lattice.shape[0], lattice.shape[1]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    xs, ys = tri[:, :, 0], tri[:, :, 1]
    lo_x = np.minimum(np.minimum(xs[:, 0], xs[:, 1]), xs[:, 2])
    hi_x = np.maximum(np.maximum(xs[:, 0], xs[:, 1]), xs[:, 2])
    lo_y = np.minimum(np.minimum(ys[:, 0], ys[:, 1]), ys[:, 2])
    hi_y = np.maximum(np.maximum(ys[:, 0], ys[:, 1]), ys[:, 2])
    ix0 = np.maximum(np.ceil((lo_x - ox) / p - 0.5).astype(np.int64), 0)
    ix1 = np.minimum(np.floor((hi_x - ox) / p - 0.5).astype(np.int64), nx - 1)
    iy0 = np.maximum(np.ceil((lo_y - oy) / p - 0.5).astype(np.int64), 0)
    iy1 = np.minimum(np.floor((hi_y - oy) / p - 0.5).astype(np.int64), ny - 1)
    wx = ix1 - ix0 + 1
    wy = iy1 - iy0 + 1
    keep = (wx > 0) & (wy > 0) & (area2 != 0.0)
    if not keep.any():
        return None
    t = np.flatnonzero(keep)
    count = wx[t] * wy[t]
    rep = np.repeat(t, count)
    start = np.repeat(np.cumsum(count) - count, count)
    off = np.arange(rep.size, dtype=np.int64) - start
    ix = ix0[rep] + off % wx[rep]
    iy = iy0[rep] + off // wx[rep]
    px = ox + (ix + 0.5) * p
    py = oy + (iy + 0.5) * p

    ta, tb, tc = a[rep], b[rep], c[rep]
    ia, ib, ic = idx[rep, 0], idx[rep, 1], idx[rep, 2]
    ar = area2[rep]
    e_ab = _edge(ta, tb, ia, ib, px, py)  # opposite vertex c
    e_bc = _edge(tb, tc, ib, ic, px, py)  # opposite vertex a
    e_ca = _edge(tc, ta, ic, ia, px, py)  # opposite vertex b
    ccw = ar > 0
    orient = np.where(ccw, 1.0, -1.0)

    def accepted(e: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        # Direction of the edge in the counter-clockwise traversal of the triangle.
        d = np.where(ccw[:, None], v[:, :2] - u[:, :2], u[:, :2] - v[:, :2])
        top_left = (d[:, 1] < 0) | ((d[:, 1] == 0) & (d[:, 0] < 0))
        s = e * orient
        return (s > 0) | ((s == 0) & top_left)

    inside = accepted(e_ab, ta, tb) & accepted(e_bc, tb, tc) & accepted(e_ca, tc, ta)
    if not inside.any():
        return None
    sel = np.flatnonzero(inside)
    z = (e_bc[sel] * ta[sel, 2] + e_ca[sel] * tb[sel, 2] + e_ab[sel] * tc[sel, 2]) / ar[sel]
    return Crossings(
        group=group[rep[sel]],
        ix=ix[sel],
        iy=iy[sel],
        z=z,
        sign=np.where(ar[sel] > 0, -1, 1).astype(np.int64),
    )


def column_crossings(
    vertices: np.ndarray, faces: np.ndarray, lattice: Lattice, face_group: np.ndarray | None = None
) -> Crossings:
    """All crossings of the lattice columns' +z rays with the triangles.

    Args:
        vertices: (N, 3) float64 positions in the lattice frame (metres).
        faces: (F, 3) int64 indices into ``vertices``; the canonical edge order uses these
            indices, so triangles sharing an edge must share the vertex indices.
        lattice: the voxel lattice; only its columns (x-y centres) are used.
        face_group: (F,) int64 group id of each face (e.g. the frame), default 0.

    Returns:
        The :class:`Crossings`, unordered.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    g = np.zeros(len(f), np.int64) if face_group is None else np.asarray(face_group, np.int64)
    # Cohen-Sutherland style trivial reject: a triangle whose three vertices are all on the
    # outer side of one face of the lattice's column box (or all above its top) cannot change
    # any count. Triangles entirely below the lattice are kept: they shift the winding number.
    lo = lattice.origin
    hi = lattice.origin + np.asarray(lattice.shape) * lattice.pitch
    code = (
        (v[:, 0] < lo[0]).astype(np.uint8)
        | ((v[:, 0] > hi[0]).astype(np.uint8) << 1)
        | ((v[:, 1] < lo[1]).astype(np.uint8) << 2)
        | ((v[:, 1] > hi[1]).astype(np.uint8) << 3)
        | ((v[:, 2] > hi[2]).astype(np.uint8) << 4)
    )
    keep = np.flatnonzero((code[f[:, 0]] & code[f[:, 1]] & code[f[:, 2]]) == 0)
    f, g = f[keep], g[keep]
    parts = []
    for s in range(0, len(f), _TRI_CHUNK):
        fc = f[s : s + _TRI_CHUNK]
        part = _crossings_chunk(v[fc], fc, g[s : s + _TRI_CHUNK], lattice)
        if part is not None:
            parts.append(part)
    if not parts:
        empty_i = np.zeros(0, np.int64)
        return Crossings(empty_i, empty_i, empty_i, np.zeros(0), empty_i)
    return Crossings(
        *(
            np.concatenate([getattr(p, k) for p in parts])
            for k in ("group", "ix", "iy", "z", "sign")
        )
    )


def winding_grid(vertices: np.ndarray, faces: np.ndarray, lattice: Lattice) -> np.ndarray:
    """(nx, ny, nz) int32 winding number of a closed mesh at every voxel centre.

    For a closed outward-oriented mesh it is 1 inside and 0 outside (2 where two parts overlap).
    """
    cr = column_crossings(vertices, faces, lattice)
    nx, ny, nz = lattice.shape
    diff = np.zeros((nx, ny, nz + 1), np.int32)
    np.add.at(diff, (cr.ix, cr.iy, lattice.count_below(cr.z)), cr.sign.astype(np.int32))
    return np.cumsum(diff, axis=2, dtype=np.int32)[:, :, :nz]


def count_inside_both(
    crossings: Crossings, prefix: np.ndarray, lattice: Lattice, num_groups: int
) -> np.ndarray:
    """Per group, the number of voxel centres inside mesh A (the crossings) and inside B.

    Args:
        crossings: crossings of mesh A's triangles with ``lattice``'s columns, grouped.
        prefix: (nx, ny, nz + 1) int prefix sums along z of B's occupancy (``prefix[..., k]`` is
            the number of occupied centres among the first k of the column).
        lattice: the lattice of ``prefix``.
        num_groups: number of groups G.

    Returns:
        (G,) int64 counts of centres where A's winding number is >= 1 and B is occupied.
    """
    out = np.zeros(num_groups, np.int64)
    if crossings.z.size < 2:
        return out
    nx, ny, _ = lattice.shape
    key = (crossings.group * nx + crossings.ix) * ny + crossings.iy
    order = np.lexsort((crossings.z, key))
    key = key[order]
    z = crossings.z[order]
    sign = crossings.sign[order]
    cum = np.cumsum(sign)
    first = np.ones(key.size, bool)
    first[1:] = key[1:] != key[:-1]
    # Winding number just above each crossing: running sum restarted at each column.
    base = np.maximum.accumulate(np.where(first, np.arange(key.size), 0))
    winding = cum - (cum[base] - sign[base])
    # A segment runs from a crossing to the next one of its column. The last crossing of a
    # column may leave the winding at >= 1 when triangles above the lattice were dropped
    # (see column_crossings): that segment runs to the top of the lattice.
    last = np.ones(key.size, bool)
    last[:-1] = first[1:]
    seg = np.flatnonzero(winding >= 1)
    if seg.size == 0:
        return out
    ix = crossings.ix[order][seg]
    iy = crossings.iy[order][seg]
    k_lo = lattice.count_below(z[seg])
    nxt = np.minimum(seg + 1, key.size - 1)
    k_hi = np.where(last[seg], lattice.shape[2], lattice.count_below(z[nxt]))
    counts = prefix[ix, iy, k_hi].astype(np.int64) - prefix[ix, iy, k_lo]
    grp = crossings.group[order][seg]
    return np.bincount(grp, weights=counts, minlength=num_groups).astype(np.int64)
