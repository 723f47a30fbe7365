"""OpenHand's skin surface: a smooth implicit hand extracted once with marching cubes.

The hand is the zero level set of a signed-distance-like field: the polynomial smooth minimum
(blend radius ``k`` metres) of tapered capsules along every finger bone, rounded knuckle and
fingertip-pad ellipsoids, a rounded palm slab (an extruded polygon, not a capsule), thenar and
hypothenar eminences, and a short forearm stub that is cut flat (with a rounded rim) just
proximal to the wrist so the surface is closed. :func:`extract_mesh` samples it on a regular
grid, runs :func:`skimage.measure.marching_cubes`, decimates the result by shortest-edge collapse
(libigl) and smooths it lightly (Taubin, which does not shrink the hand).
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import trimesh
from skimage.measure import marching_cubes

from hoisynth.hands.openhand.skeleton import FINGER_JOINTS, FINGERS, Skeleton


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum: equals ``min(a, b)`` when ``|a - b| >= k`` (k in metres)."""
    h = np.clip(k - np.abs(a - b), 0.0, None) / k
    return np.minimum(a, b) - h * h * k * 0.25


def smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum (smooth intersection of two fields)."""
    return -smin(-a, -b, k)


def tapered_capsule(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float
) -> np.ndarray:
    """Approximate distance from points ``p`` (N, 3) to a capsule from ``a`` (radius ``ra``) to
    ``b`` (radius ``rb``); the radius is interpolated along the axis (accurate for slow tapers)."""
    ab = b - a
    t = np.clip((p - a) @ ab / ab.dot(ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(p - closest, axis=1) - (ra + (rb - ra) * t)


def ellipsoid(p: np.ndarray, c: np.ndarray, axes: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Approximate distance to an ellipsoid centred at ``c`` with rows of ``axes`` (3, 3) as its
    unit axes and ``radii`` (3,) as semi-axes (scaled-sphere bound, exact on the axes)."""
    q = (p - c) @ axes.T / radii
    return (np.linalg.norm(q, axis=1) - 1.0) * radii.min()


def _polygon_sdf_2d(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance from 2-D points ``q`` (N, 2) to a closed polygon (M, 2), negative inside."""
    d = np.full(q.shape[0], np.inf)
    inside = np.zeros(q.shape[0], dtype=bool)
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        e = b - a
        w = q - a
        t = np.clip(w @ e / e.dot(e), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(w - t[:, None] * e, axis=1))
        # even-odd rule for the sign
        cond = (a[1] > q[:, 1]) != (b[1] > q[:, 1])
        xcross = a[0] + (q[:, 1] - a[1]) * e[0] / (e[1] if e[1] != 0 else 1e-30)
        inside ^= cond & (q[:, 0] < xcross)
    return np.where(inside, -d, d)


def _basis(d: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rows: ``d`` and two unit vectors completing it, the first closest to ``up``."""
    d = d / np.linalg.norm(d)
    u = up - up.dot(d) * d
    u = u / np.linalg.norm(u)
    return np.stack([d, u, np.cross(d, u)])


#: Palm outline in the (x, z) plane, right hand, counter-clockwise (m).
PALM_OUTLINE = np.array(
    [
        [-0.004, -0.025],
        [0.040, -0.0345],
        [0.066, -0.0365],
        [0.077, -0.0335],
        [0.086, -0.013],
        [0.090, 0.006],
        [0.085, 0.029],
        [0.070, 0.0325],
        [0.040, 0.029],
        [0.012, 0.025],
        [-0.004, 0.023],
    ]
)
PALM_DORSAL_Y = -0.0095  # back of the hand
PALM_PALMAR_Y = 0.0150  # palm skin (before the eminences add to it)
PALM_ROUNDING = 0.0075
WRIST_CUT_X = -0.028  # the mesh is cut (and closed) here


@dataclass(frozen=True)
class SurfaceParams:
    """Knobs of the implicit hand (metres)."""

    blend: float = 0.0055  # smooth-union radius between primitives
    finger_blend: float = 0.003  # smaller blend between neighbouring fingers (keeps them apart)


def hand_field(p: np.ndarray, sk: Skeleton, params: SurfaceParams = SurfaceParams()) -> np.ndarray:
    """Evaluate the implicit hand at points ``p`` (N, 3): negative inside, ~metres outside."""
    k = params.blend
    # --- palm slab: extruded, rounded outline; thicker toward the wrist, thinner at the knuckles
    r = PALM_ROUNDING
    d2 = _polygon_sdf_2d(p[:, [0, 2]], PALM_OUTLINE) + r
    x = p[:, 0]
    dorsal = PALM_DORSAL_Y - 0.0015 * np.clip((0.085 - x) / 0.085, 0, 1) + 0.9 * p[:, 2] ** 2
    palmar = PALM_PALMAR_Y + 0.002 * np.clip((0.085 - x) / 0.085, 0, 1)
    yc = 0.5 * (dorsal + palmar)
    hy = 0.5 * (palmar - dorsal) - r
    dy = np.abs(p[:, 1] - yc) - hy
    outside = np.sqrt(np.clip(d2, 0, None) ** 2 + np.clip(dy, 0, None) ** 2)
    palm = outside + np.minimum(np.maximum(d2, dy), 0.0) - r

    # --- forearm stub (elliptic cylinder along x), cut at WRIST_CUT_X with a rounded rim
    q = p - np.array([0.0, 0.0025, -0.001])
    ell = np.sqrt((q[:, 1] / 0.0165) ** 2 + (q[:, 2] / 0.0250) ** 2)
    arm = (ell - 1.0) * 0.0165
    arm = smax(arm, p[:, 0] - 0.008, 0.012)  # it only feeds the proximal palm, fading out
    field = smin(palm, arm, 2 * k)
    field = smax(field, WRIST_CUT_X - p[:, 0], 0.004)

    # --- thenar and hypothenar eminences (palmar muscle pads)
    j = sk.joints
    t_cmc, t_mcp = j[13], j[14]
    tdir = t_mcp - t_cmc
    then_c = t_cmc + 0.45 * tdir + np.array([0.0, 0.004, -0.006])
    then_ax = _basis(tdir, np.array([0.0, 1.0, 0.0]))
    field = smin(field, ellipsoid(p, then_c, then_ax, np.array([0.028, 0.011, 0.016])), k)
    hypo_ax = _basis(np.array([1.0, 0.0, -0.08]), np.array([0.0, 1.0, 0.0]))
    field = smin(
        field,
        ellipsoid(p, np.array([0.036, 0.0085, -0.0235]), hypo_ax, np.array([0.033, 0.010, 0.011])),
        k,
    )

    # --- fingers: tapered capsules, knuckle bumps and fingertip pads
    finger_fields = []
    for fi, name in enumerate(FINGERS):
        ids = FINGER_JOINTS[name]
        f = None
        for n, jid in enumerate(ids):
            a = j[jid]
            b = sk.child_point(jid)
            ra, rb = sk.radii[jid]
            if n == 2:  # the distal capsule ends so that its cap touches the tip point
                b = b - rb * (b - a) / np.linalg.norm(b - a)
            cap = tapered_capsule(p, a, b, ra, rb)
            f = cap if f is None else smin(f, cap, 0.6 * k)
        tip = sk.tips[fi]
        dist_dir = (tip - j[ids[2]]) / np.linalg.norm(tip - j[ids[2]])
        pad = sk.pad_dirs[ids[2]]
        rt = sk.radii[ids[2], 1]
        # fingertip pad: a flattened ellipsoid on the palmar side of the distal phalanx
        pad_c = tip - 1.45 * rt * dist_dir + 0.28 * rt * pad
        pad_ax = _basis(dist_dir, pad)
        f = smin(f, ellipsoid(p, pad_c, pad_ax, np.array([1.25, 0.78, 0.98]) * rt), 0.5 * k)
        # knuckles: slight dorsal bumps over the PIP and DIP joints
        for jid in ids[1:]:
            rk = sk.radii[jid, 0]
            kc = j[jid] - 0.22 * rk * sk.pad_dirs[jid]
            f = smin(f, np.linalg.norm(p - kc, axis=1) - 0.86 * rk, 0.5 * k)
        finger_fields.append(f)
    # metacarpal heads (MCP knuckles) belong to the palm
    for name in ("index", "middle", "ring", "pinky"):
        jid = FINGER_JOINTS[name][0]
        rk = sk.radii[jid, 0]
        kc = j[jid] - np.array([0.0, 0.0005, 0.0])
        field = smin(field, np.linalg.norm(p - kc, axis=1) - 1.02 * rk, k)
    fingers = finger_fields[1]
    for f in finger_fields[2:]:
        fingers = smin(fingers, f, params.finger_blend)
    field = smin(field, fingers, k)
    field = smin(field, finger_fields[0], 1.3 * k)  # thumb web blends more broadly
    return field


@dataclass(frozen=True)
class MeshConfig:
    """Grid and decimation settings for :func:`extract_mesh`."""

    voxel: float = 0.001  # marching-cubes grid spacing (m)
    target_faces: int = 6400  # faces after decimation (about target_faces / 2 vertices)
    smooth_iterations: int = 6  # Taubin smoothing passes after decimation


def grid_bounds(sk: Skeleton, margin: float = 0.006) -> tuple[np.ndarray, np.ndarray]:
    """(3,) lower and upper corner of a box that contains the whole hand surface."""
    pts = np.concatenate([sk.joints, sk.tips, PALM_OUTLINE[:, [0, 0, 1]] * [1, 0, 1]])
    lo = pts.min(0) - 0.016 - margin
    hi = pts.max(0) + 0.016 + margin
    lo[0] = WRIST_CUT_X - margin
    hi[0] = sk.tips[:, 0].max() + margin
    return lo, hi


def extract_mesh(
    sk: Skeleton, config: MeshConfig = MeshConfig(), params: SurfaceParams = SurfaceParams()
) -> tuple[np.ndarray, np.ndarray]:
    """Mesh the implicit hand: returns vertices (V, 3) float64 metres and faces (F, 3) int64.

    The result is closed, 2-manifold, a single component and outward-wound.
    """
    lo, hi = grid_bounds(sk)
    vol = sample_field(sk, lo, hi, config.voxel, params)
    h = config.voxel
    # pad with "outside" so the surface is closed even where it touches the grid box
    vol = np.pad(vol, 1, constant_values=h * 10)
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(h, h, h))
    verts = verts + lo - h
    # process=False: merging vertices by tolerance would tear the exact marching-cubes topology
    mesh = _largest_component(trimesh.Trimesh(verts, faces, process=False))
    if config.target_faces and len(mesh.faces) > config.target_faces:
        u, g, _, _ = igl.decimate(
            np.asfortranarray(mesh.vertices),
            np.asfortranarray(mesh.faces.astype(np.int32)),
            config.target_faces,
        )
        mesh = trimesh.Trimesh(np.asarray(u), np.asarray(g), process=False)
        mesh.remove_unreferenced_vertices()
        mesh = _largest_component(mesh)
    if config.smooth_iterations:
        trimesh.smoothing.filter_taubin(
            mesh, lamb=0.5, nu=-0.53, iterations=config.smooth_iterations
        )
    # edge collapse at midpoints and smoothing pull vertices inside curved skin: put them back
    verts = project_to_surface(np.asarray(mesh.vertices), sk, params)
    mesh = trimesh.Trimesh(verts, mesh.faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def project_to_surface(
    v: np.ndarray, sk: Skeleton, params: SurfaceParams, steps: int = 4, eps: float = 1e-5
) -> np.ndarray:
    """Move points ``v`` (N, 3) onto the zero level set by Newton steps along the gradient."""
    v = v.copy()
    offsets = np.eye(3) * eps
    for _ in range(steps):
        f0 = hand_field(v, sk, params)
        grad = np.stack(
            [
                (hand_field(v + o, sk, params) - hand_field(v - o, sk, params)) / (2 * eps)
                for o in offsets
            ],
            1,
        )
        g2 = np.maximum((grad * grad).sum(1), 1e-8)
        v -= (f0 / g2)[:, None] * grad
    return v


def sample_field(
    sk: Skeleton, lo: np.ndarray, hi: np.ndarray, h: float, params: SurfaceParams, coarse: int = 3
) -> np.ndarray:
    """Field values on the grid ``lo + h * (i, j, k)`` up to ``hi`` (a (nx, ny, nz) array).

    Exact values are computed only in a narrow band around the surface: the field is first
    sampled every ``coarse`` nodes, trilinearly upsampled, and nodes whose upsampled value is
    farther from zero than the coarse cell diagonal keep the upsampled value (its sign is right
    there, and marching cubes only reads the sign far from the surface).
    """
    from scipy.ndimage import map_coordinates

    shape = tuple(int(np.floor((hi[i] - lo[i]) / h + 1e-9)) + 1 for i in range(3))
    shape_c = tuple((n - 1) // coarse + 2 for n in shape)  # coarse grid covers the fine one
    gc = np.stack(
        np.meshgrid(*[lo[i] + h * coarse * np.arange(shape_c[i]) for i in range(3)], indexing="ij"),
        -1,
    ).reshape(-1, 3)
    vc = _eval_chunked(gc, sk, params).reshape(shape_c)
    idx = np.stack(np.meshgrid(*[np.arange(n) / coarse for n in shape], indexing="ij"), 0)
    vol = map_coordinates(vc, idx.reshape(3, -1), order=1, mode="nearest")
    band = np.abs(vol) < 1.5 * coarse * h * np.sqrt(3.0)
    fine_idx = np.nonzero(band)[0]
    pts = np.stack(np.unravel_index(fine_idx, shape), 1) * h + lo
    vol[fine_idx] = _eval_chunked(pts, sk, params)
    return vol.reshape(shape)


def _eval_chunked(pts: np.ndarray, sk: Skeleton, params: SurfaceParams) -> np.ndarray:
    out = np.empty(pts.shape[0])
    chunk = 200_000
    for s in range(0, pts.shape[0], chunk):
        out[s : s + chunk] = hand_field(pts[s : s + chunk], sk, params)
    return out


def _largest_component(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh
    return max(parts, key=lambda m: len(m.faces))
