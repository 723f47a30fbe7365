"""Skinning weights, joint regressor, fingertip vertices and shape blend shapes for OpenHand.

* Skin weights: every joint owns one or more bone segments (the wrist owns the metacarpals,
  the thumb's carpal segment and the forearm stub). A vertex's weight for a bone falls off as a
  Gaussian of how much farther its skin is from that bone than from its nearest bone; only the
  three nearest bones keep weight, rows are normalised, then smoothed over the mesh graph so
  joints bend without creases.
* Joint regressor: each joint is a convex combination of skin vertices around it (a ring
  across the bone near the joint, or the nearest vertices for the palm-embedded joints), found
  by non-negative least squares so that ``j_regressor @ v_template`` equals the designed joint.
* Shape blend shapes: analytic deformations of the skeleton (lengths, widths, thicknesses)
  carried to the skin by the skin weights; see :data:`SHAPE_NAMES`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import nnls

from hoisynth.hands.openhand.skeleton import FINGER_JOINTS, FINGERS, Skeleton

#: What one unit of each beta does (all are about +1 standard deviation of adult hands).
SHAPE_NAMES: tuple[str, ...] = (
    "overall size (+5% uniform scale about the wrist)",
    "palm width (+6% across the palm, fingers move apart)",
    "finger length (+6% long-finger phalanges)",
    "finger and thumb thickness (+8% radius)",
    "thumb length (+7% thumb bones)",
    "palm length (+6% wrist to knuckles, fingers move distally)",
    "palm thickness (+10% dorsal-palmar)",
    "digit ratio (index +5%, ring -5% length)",
    "little finger length (+8%)",
    "fingertip taper (tips thinner by 6%, bases thicker by 4%)",
)


def _segments(sk: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bone segments: starts (B,3), ends (B,3), radii (B,2) and the joint owning each (B,)."""
    a, b, r, owner = [], [], [], []
    for j in range(1, 16):
        a.append(sk.joints[j])
        end = sk.child_point(j)
        if j in (3, 6, 9, 12, 15):  # stop the distal bone one tip radius short of the tip
            d = end - sk.joints[j]
            end = end - sk.radii[j, 1] * d / np.linalg.norm(d)
        b.append(end)
        r.append(sk.radii[j])
        owner.append(j)
    palm_r = 0.011
    for name in ("index", "middle", "ring", "pinky"):
        mcp = sk.joints[FINGER_JOINTS[name][0]]
        base = np.array([0.012, 0.003, 0.35 * mcp[2]])
        a.append(base)
        b.append(mcp - 0.004 * (mcp - base) / np.linalg.norm(mcp - base))
        r.append((palm_r, 0.9 * sk.radii[FINGER_JOINTS[name][0], 0]))
        owner.append(0)
    a.append(np.array([-0.03, 0.002, 0.0]))
    b.append(np.array([0.012, 0.003, 0.0]))
    r.append((0.017, 0.017))
    owner.append(0)
    a.append(np.array([0.0, 0.004, 0.004]))
    b.append(sk.joints[13] - 0.003 * (sk.joints[14] - sk.joints[13]) / 0.046)
    r.append((0.012, 0.012))
    owner.append(0)
    return np.array(a), np.array(b), np.array(r), np.array(owner)


def _skin_distance(v: np.ndarray, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(V, B) distance from each vertex to each bone's nominal skin (axis distance - radius)."""
    ab = b - a
    t = np.clip(((v[:, None, :] - a[None]) * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(v[:, None, :] - closest, axis=-1) - (
        r[None, :, 0] + t * (r[:, 1] - r[:, 0])[None]
    )


def vertex_adjacency(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """(n, n) row-normalised vertex adjacency (uniform Laplacian averaging operator)."""
    i = np.concatenate(
        [faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]]
    )
    j = np.concatenate(
        [faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]]
    )
    adj = sp.csr_matrix((np.ones(i.size), (i, j)), shape=(n, n))
    adj.data[:] = 1.0
    deg = np.asarray(adj.sum(1)).ravel()
    return sp.diags(1.0 / deg) @ adj


def skin_weights(
    v: np.ndarray, faces: np.ndarray, sk: Skeleton, sigma: float = 0.0035, smooth_iters: int = 6
) -> np.ndarray:
    """(V, 16) non-negative LBS weights whose rows sum to one."""
    a, b, r, owner = _segments(sk)
    d = _skin_distance(v, a, b, r)
    # per joint: nearest of its segments
    dj = np.full((v.shape[0], 16), np.inf)
    for s, j in enumerate(owner):
        dj[:, j] = np.minimum(dj[:, j], d[:, s])
    excess = dj - dj.min(1, keepdims=True)
    w = np.exp(-((excess / sigma) ** 2))
    keep = np.argsort(excess, axis=1, kind="stable")[:, :3]
    mask = np.zeros_like(w, dtype=bool)
    np.put_along_axis(mask, keep, True, axis=1)
    w = np.where(mask, w, 0.0)
    w /= w.sum(1, keepdims=True)
    avg = vertex_adjacency(faces, v.shape[0])
    for _ in range(smooth_iters):
        w = 0.5 * w + 0.5 * (avg @ w)
    w[w < 1e-4] = 0.0
    return w / w.sum(1, keepdims=True)


def tip_vertex_ids(v: np.ndarray, weights: np.ndarray, sk: Skeleton) -> np.ndarray:
    """(5,) the vertex at the end of each finger pad (thumb, index, middle, ring, pinky)."""
    ids = []
    for name in FINGERS:
        j3 = FINGER_JOINTS[name][2]
        tip = sk.tips[FINGERS.index(name)]
        d = (tip - sk.joints[j3]) / np.linalg.norm(tip - sk.joints[j3])
        score = (v - sk.joints[j3]) @ d + 0.2 * ((v - sk.joints[j3]) @ sk.pad_dirs[j3])
        score = np.where(weights[:, j3] > 0.5, score, -np.inf)
        ids.append(int(np.argmax(score)))
    return np.array(ids, dtype=np.int64)


def joint_regressor(v: np.ndarray, sk: Skeleton, weights: np.ndarray) -> np.ndarray:
    """(16, V) rows of non-negative weights summing to one with ``J @ v == sk.joints``."""
    n = v.shape[0]
    reg = np.zeros((16, n))
    for j in range(16):
        target = sk.joints[j]
        if j == 0:
            axis = np.array([1.0, 0.0, 0.0])
        else:
            axis = sk.child_point(j) - target
            axis /= np.linalg.norm(axis)
        rel = v - target
        along = rel @ axis
        radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
        if j in (0, 13):  # embedded in the palm: the whole cross-section around the joint
            near = np.ones(n, dtype=bool)
            limit = 0.035
        else:  # the ring of this finger's skin across the joint
            near = weights[:, j] + weights[:, sk.parents[j]] > 0.2
            limit = 0.02
        cand = np.nonzero(near & (np.abs(along) < 0.0035) & (radial < limit))[0]
        reg[j, cand] = _convex_weights(v[cand], target)
    return reg


def _convex_weights(pts: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Non-negative weights summing to one, spread over ``pts`` (K, 3), reproducing ``target``.

    Half of the weight is uniform over the ring; the other half is an NNLS fit to the point that
    makes the mixture hit ``target`` exactly (falls back to pure NNLS if that point is outside).
    """
    k = pts.shape[0]
    centroid = pts.mean(0)
    big = 1e3  # weight of the sum-to-one row
    best = None
    for alpha in (0.5, 0.8, 1.0):
        goal = centroid + (target - centroid) / alpha
        a = np.vstack([pts.T, big * np.ones((1, k))])
        y = np.concatenate([goal, [big]])
        x, res = nnls(a, y, maxiter=50 * k)
        w = (1 - alpha) / k + alpha * x
        err = np.linalg.norm(w @ pts - target)
        if best is None or err < best[1]:
            best = (w, err)
        if err < 1e-7:
            break
    w = best[0]
    return w / w.sum()


def shape_blendshapes(v: np.ndarray, weights: np.ndarray, sk: Skeleton) -> np.ndarray:
    """(V, 3, 10) vertex displacement per unit of each beta (see :data:`SHAPE_NAMES`)."""
    out = np.zeros((v.shape[0], 3, len(SHAPE_NAMES)))
    out[:, :, 0] = 0.05 * v  # the wrist joint is the origin
    long_fingers = ("index", "middle", "ring", "pinky")

    def per_joint_affine(fn) -> np.ndarray:
        """Blend per-joint displacement fields fn(j, v) -> (V, 3) with the skin weights."""
        disp = np.zeros_like(v)
        for j in range(16):
            if weights[:, j].any():
                disp += weights[:, j : j + 1] * fn(j, v)
        return disp

    def chain_stretch(fingers: tuple[str, ...], factor: dict[str, float]):
        # lengthen each bone of the named fingers: points beyond a joint shift by the extra
        # length of every bone between the finger base and them
        def fn(j: int, p: np.ndarray) -> np.ndarray:
            for name in fingers:
                ids = FINGER_JOINTS[name]
                if j in ids:
                    k = ids.index(j)
                    shift = np.zeros(3)
                    for m in ids[:k]:
                        shift += factor[name] * (sk.child_point(m) - sk.joints[m])
                    axis = sk.child_point(j) - sk.joints[j]
                    u = axis / np.linalg.norm(axis)
                    along = np.clip((p - sk.joints[j]) @ u, 0, None)
                    return shift + factor[name] * along[:, None] * u
            return np.zeros_like(p)

        return fn

    def radial_scale(factor_fn):
        def fn(j: int, p: np.ndarray) -> np.ndarray:
            if j == 0:
                return np.zeros_like(p)
            a = sk.joints[j]
            u = sk.child_point(j) - a
            length = np.linalg.norm(u)
            u /= length
            rel = p - a
            along = rel @ u
            radial = rel - along[:, None] * u
            return factor_fn(j, np.clip(along / length, 0, 1))[:, None] * radial

        return fn

    def finger_base_shift(delta_fn) -> np.ndarray:
        # palm deformation: palm vertices deform by delta_fn(p); finger vertices follow their base
        def fn(j: int, p: np.ndarray) -> np.ndarray:
            if j == 0:
                return delta_fn(p)
            name = next(f for f, ids in FINGER_JOINTS.items() if j in ids)
            base = sk.joints[FINGER_JOINTS[name][0]]
            return np.broadcast_to(delta_fn(base[None])[0], p.shape).copy()

        return per_joint_affine(fn)

    out[:, :, 1] = finger_base_shift(lambda p: 0.06 * p * np.array([0.0, 0.0, 1.0]))
    out[:, :, 2] = per_joint_affine(chain_stretch(long_fingers, dict.fromkeys(long_fingers, 0.06)))
    out[:, :, 3] = per_joint_affine(radial_scale(lambda j, t: np.full_like(t, 0.08)))
    out[:, :, 4] = per_joint_affine(chain_stretch(("thumb",), {"thumb": 0.07}))
    out[:, :, 5] = finger_base_shift(
        lambda p: 0.06 * np.clip(p[:, 0:1], 0, None) * np.array([1.0, 0.0, 0.0])
    )
    out[:, :, 6] = finger_base_shift(lambda p: 0.10 * (p - [0, 0.003, 0]) * np.array([0, 1.0, 0]))
    out[:, :, 7] = per_joint_affine(
        chain_stretch(("index", "ring"), {"index": 0.05, "ring": -0.05})
    )
    out[:, :, 8] = per_joint_affine(chain_stretch(("pinky",), {"pinky": 0.08}))

    def taper(j: int, t: np.ndarray) -> np.ndarray:
        name = next(f for f, ids in FINGER_JOINTS.items() if j in ids)
        k = FINGER_JOINTS[name].index(j)
        s = (k + t) / 3.0  # 0 at the finger base, 1 at the tip
        return 0.04 - 0.10 * s

    out[:, :, 9] = per_joint_affine(radial_scale(taper))
    return out
