"""OpenHand's joint limits, named pose library and PCA pose basis.

Poses are written per joint as anatomical angles (flexion, abduction, twist) in radians about
the joint's anatomical axes (:attr:`Skeleton.frames`). Because the axis-angle of ``A R A^T`` is
``A`` times the axis-angle of ``R``, the 45-D MANO-style pose (each joint's rotation relative to
its parent, expressed in the parent's frame, which in the rest pose is the canonical frame) is
the linear map ``frames[j].T @ angles``.

Joint limits are stored the MANO way, as box bounds on the 45 pose components (``(15, 3, 2)``,
radians; axis order x, y, z of the canonical frame): the bounding box of the anatomical range of
motion below mapped through each joint frame. For the long fingers these are close to
(twist about x, -abduction about y, flexion about z).

Anatomical ranges (degrees):

==========  ===============  ===============  ============
joint        flexion          abduction        twist
==========  ===============  ===============  ============
finger MCP   -25 .. 90        -20 .. 20        -8 .. 8
finger PIP   -5 .. 105        -4 .. 4          -4 .. 4
finger DIP   -10 .. 80        -4 .. 4          -4 .. 4
thumb CMC    -30 .. 55        -30 .. 55        -30 .. 45
thumb MCP    -15 .. 70        -12 .. 12        -10 .. 25
thumb IP     -20 .. 85        -5 .. 5          -5 .. 5
==========  ===============  ===============  ============

Thumb-opposing poses (pinches, tripod, key, OK, fist and power grasps) solve the thumb's angles
within these ranges (bounded L-BFGS-B, deterministic) so that its pad meets a target point.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from hoisynth.hands.openhand.skeleton import FINGER_JOINTS, FINGERS, Skeleton

_D = np.deg2rad
LONG_FINGERS = ("index", "middle", "ring", "pinky")

#: (3 joint kinds, 3 axes (flex, abd, twist), [min, max]) anatomical ranges (radians).
FINGER_RANGE = _D(np.array([[[-25, 90], [-20, 20], [-8, 8]],
                            [[-5, 105], [-4, 4], [-4, 4]],
                            [[-10, 80], [-4, 4], [-4, 4]]], dtype=np.float64))  # fmt: skip
THUMB_RANGE = _D(np.array([[[-30, 55], [-30, 55], [-30, 45]],
                           [[-15, 70], [-12, 12], [-10, 25]],
                           [[-20, 85], [-5, 5], [-5, 5]]], dtype=np.float64))  # fmt: skip


def anatomical_ranges() -> np.ndarray:
    """(15, 3, 2) anatomical [min, max] per articulated joint (MANO order 1..15) and axis."""
    out = np.zeros((15, 3, 2))
    for name, ids in FINGER_JOINTS.items():
        rng = THUMB_RANGE if name == "thumb" else FINGER_RANGE
        for k, j in enumerate(ids):
            out[j - 1] = rng[k]
    return out


def anatomical_to_pose(angles: np.ndarray, sk: Skeleton) -> np.ndarray:
    """(..., 15, 3) anatomical (flex, abd, twist) angles -> (..., 45) axis-angle pose."""
    pose = np.einsum("jak,...ja->...jk", sk.frames[1:], angles)
    return pose.reshape(*angles.shape[:-2], 45)


def pose_to_anatomical(pose: np.ndarray, sk: Skeleton) -> np.ndarray:
    """Inverse of :func:`anatomical_to_pose`: (..., 45) -> (..., 15, 3)."""
    p = pose.reshape(*pose.shape[:-1], 15, 3)
    return np.einsum("jak,...jk->...ja", sk.frames[1:], p)


def joint_limits(sk: Skeleton) -> np.ndarray:
    """(15, 3, 2) box bounds on the 45 pose components (radians) that contain every pose whose
    anatomical angles are within :func:`anatomical_ranges`."""
    rng = anatomical_ranges()
    lim = np.zeros((15, 3, 2))
    for j in range(15):
        a = sk.frames[j + 1].T  # pose = a @ angles
        lo = np.where(a > 0, a * rng[j, None, :, 0], a * rng[j, None, :, 1]).sum(1)
        hi = np.where(a > 0, a * rng[j, None, :, 1], a * rng[j, None, :, 0]).sum(1)
        lim[j, :, 0], lim[j, :, 1] = lo, hi
    return lim


# ----------------------------------------------------------------------------- kinematics
def forward_points(
    angles: np.ndarray, sk: Skeleton, local_points: dict[int, np.ndarray] | None = None
) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Rigid forward kinematics of the rest skeleton (no skinning, wrist fixed).

    Args:
        angles: (15, 3) anatomical angles.
        local_points: joint id -> (K, 3) rest-pose points carried rigidly by that joint.

    Returns:
        (16, 3) posed joints and the posed ``local_points``.
    """
    pose = anatomical_to_pose(angles, sk).reshape(15, 3)
    rots = [np.eye(3)] + list(Rotation.from_rotvec(pose).as_matrix())
    g_rot = [np.eye(3)] * 16
    g_pos = np.zeros((16, 3))
    for j in range(1, 16):
        p = sk.parents[j]
        g_rot[j] = g_rot[p] @ rots[j]
        g_pos[j] = g_pos[p] + g_rot[p] @ (sk.joints[j] - sk.joints[p])
    posed = {}
    for j, pts in (local_points or {}).items():
        posed[j] = (pts - sk.joints[j]) @ g_rot[j].T + g_pos[j]
    return g_pos, posed


def pad_point(sk: Skeleton, finger: str, depth: float = 0.8) -> np.ndarray:
    """(3,) rest-pose centre of a fingertip pad, ``depth`` radii inside the skin."""
    j3 = FINGER_JOINTS[finger][2]
    tip = sk.tips[FINGERS.index(finger)]
    d = (tip - sk.joints[j3]) / np.linalg.norm(tip - sk.joints[j3])
    r = sk.radii[j3, 1]
    return tip - 1.5 * r * d + (1.0 - depth) * r * sk.pad_dirs[j3]


def _fingers(spec: dict[str, tuple[float, float, float, float]]) -> np.ndarray:
    """(15, 3) anatomical angles from per-finger (mcp flex, pip flex, dip flex, mcp abd) degrees."""
    ang = np.zeros((15, 3))
    for name, (mcp, pip, dip, abd) in spec.items():
        i1, i2, i3 = FINGER_JOINTS[name]
        ang[i1 - 1, 0], ang[i1 - 1, 1] = _D(mcp), _D(abd)
        ang[i2 - 1, 0] = _D(pip)
        ang[i3 - 1, 0] = _D(dip)
    return ang


def _all(mcp: float, pip: float, dip: float, spread: float = 0.0) -> dict:
    # spread > 0 fans the fingers out (index radial, pinky ulnar)
    fan = {"index": 1.0, "middle": 0.2, "ring": -0.6, "pinky": -1.2}
    return {f: (mcp, pip, dip, spread * fan[f]) for f in LONG_FINGERS}


def _set_thumb(ang: np.ndarray, t: tuple[float, ...]) -> np.ndarray:
    """Set thumb (cmc flex, cmc abd, cmc twist, mcp flex, ip flex) in degrees."""
    ang = ang.copy()
    ang[12] = _D([t[0], t[1], t[2]])
    ang[13, 0] = _D(t[3])
    ang[14, 0] = _D(t[4])
    return ang


def solve_thumb(
    ang: np.ndarray, sk: Skeleton, target_fn, prior: tuple[float, ...], reg: float = 2e-5
) -> np.ndarray:
    """Choose the thumb's angles (within range) so its pad centre reaches ``target_fn(joints,
    posed)``; ``prior`` is the starting (cmc flex, cmc abd, cmc twist, mcp flex, ip flex) in
    degrees, also used as a weak regulariser so the solution stays natural."""
    rng = anatomical_ranges()
    bounds_idx = [(12, 0), (12, 1), (12, 2), (13, 0), (13, 1), (13, 2), (14, 0)]
    x0 = np.array([_D(prior[0]), _D(prior[1]), _D(prior[2]), _D(prior[3]), 0.0, 0.0, _D(prior[4])])
    bounds = [tuple(rng[j, a]) for j, a in bounds_idx]
    pad_t = pad_point(sk, "thumb")[None]
    others = {FINGER_JOINTS[f][k]: None for f in LONG_FINGERS for k in range(3)}
    del others

    fixed_joints, _ = forward_points(ang, sk)

    def objective(x: np.ndarray) -> float:
        a = ang.copy()
        for (j, ax), val in zip(bounds_idx, x, strict=True):
            a[j, ax] = val
        joints, posed = forward_points(a, sk, {15: pad_t})
        target = target_fn(fixed_joints, ang)
        err = posed[15][0] - target
        return float(err @ err) + reg * float(((x - x0) ** 2).sum())

    res = minimize(objective, x0, method="L-BFGS-B", bounds=bounds, options={"maxiter": 400})
    out = ang.copy()
    for (j, ax), val in zip(bounds_idx, res.x, strict=True):
        out[j, ax] = val
    return out


def _pad_target(sk: Skeleton, finger: str, gap: float):
    """Target for the thumb pad: ``gap`` metres out of ``finger``'s posed pad."""
    j3 = FINGER_JOINTS[finger][2]
    pts = np.stack([pad_point(sk, finger), pad_point(sk, finger) + sk.pad_dirs[j3]])

    def fn(_joints: np.ndarray, ang: np.ndarray) -> np.ndarray:
        _, posed = forward_points(ang, sk, {j3: pts})
        c, n = posed[j3][0], posed[j3][1] - posed[j3][0]
        return c + gap * n

    return fn


def _bone_target(sk: Skeleton, finger: str, k: int, side: np.ndarray, gap: float, t: float = 0.5):
    """Target: ``gap`` metres from the axis of bone ``k`` of ``finger`` along rest direction
    ``side`` (carried with the bone), at fraction ``t`` along it."""
    j = FINGER_JOINTS[finger][k]
    a = sk.joints[j] + t * (sk.child_point(j) - sk.joints[j])
    pts = np.stack([a, a + side])

    def fn(_joints: np.ndarray, ang: np.ndarray) -> np.ndarray:
        _, posed = forward_points(ang, sk, {j: pts})
        return posed[j][0] + gap * (posed[j][1] - posed[j][0])

    return fn


def _wrap(diameter: float, sk: Skeleton, finger: str) -> tuple[float, float, float]:
    """MCP, PIP, DIP flexion (deg) of a finger wrapped around a cylinder of ``diameter``."""
    ids = FINGER_JOINTS[finger]
    lengths = [np.linalg.norm(sk.child_point(j) - sk.joints[j]) for j in ids]
    rho = 0.5 * diameter + sk.radii[ids[1], 0]
    th = [2 * np.arcsin(min(1.0, ln / (2 * rho))) for ln in lengths]
    mcp = np.rad2deg(0.5 * th[0]) + 8.0
    pip = np.rad2deg(0.5 * (th[0] + th[1]))
    dip = np.rad2deg(0.5 * (th[1] + th[2]))
    return min(mcp, 88.0), min(pip, 104.0), min(dip, 78.0)


def build_pose_library(sk: Skeleton) -> dict[str, np.ndarray]:
    """Named poses: name -> (45,) axis-angle pose (radians), all within the joint limits."""
    lib: dict[str, np.ndarray] = {}
    ang_lib: dict[str, np.ndarray] = {}
    z = np.zeros((15, 3))
    ang_lib["flat"] = z
    ang_lib["relaxed"] = _set_thumb(
        _fingers({"index": (12, 18, 8, 1), "middle": (16, 24, 10, 0), "ring": (20, 30, 12, -1),
                  "pinky": (24, 34, 14, -2)}), (12, 12, 8, 10, 10))  # fmt: skip
    ang_lib["open_wide"] = _set_thumb(_fingers(_all(-12, 0, 0, 12)), (-20, 20, -5, -5, -5))
    fist = _fingers({"index": (82, 100, 55, 0), "middle": (85, 100, 55, 0),
                     "ring": (86, 100, 55, -1), "pinky": (86, 100, 55, -3)})  # fmt: skip
    ang_lib["fist"] = solve_thumb(
        fist, sk, _bone_target(sk, "index", 1, -sk.pad_dirs[2], 0.0175, 0.35), (40, 5, 20, 30, 20)
    )
    ang_lib["point"] = _set_thumb(
        _fingers({"index": (0, 4, 2, 2), "middle": (80, 100, 55, 0), "ring": (84, 100, 55, -1),
                  "pinky": (86, 100, 55, -3)}), (30, 10, 15, 25, 15))  # fmt: skip
    ang_lib["point"] = solve_thumb(
        ang_lib["point"],
        sk,
        _bone_target(sk, "middle", 1, -sk.pad_dirs[5], 0.0175, 0.3),
        (40, 5, 20, 30, 20),
    )
    for d_mm in (30, 45, 60):
        d = d_mm / 1000.0
        spec = {f: (*_wrap(d, sk, f), {"index": 2, "middle": 0, "ring": -2, "pinky": -4}[f])
                for f in LONG_FINGERS}  # fmt: skip
        fingers = _fingers(spec)
        # thumb pad on the cylinder's far (palmar) side, wrapping it opposite to the fingers,
        # level with the index finger; the cylinder lies against the palm at the knuckles
        rho = 0.5 * d + 0.008
        idx_mcp = sk.joints[FINGER_JOINTS["index"][0]]
        c = idx_mcp + np.array([-0.004, 0.5 * d + 0.010, 0.0])
        tgt = c + rho * np.array([-0.35, 0.94, 0.0]) / np.linalg.norm([-0.35, 0.94, 0.0])
        ang_lib[f"power_{d_mm}mm"] = solve_thumb(
            fingers, sk, lambda _j, _a, t=tgt: t, (35, 25, 20, 20, 15)
        )
    pinch = _fingers({"index": (38, 42, 22, 0), "middle": (20, 25, 10, 0),
                      "ring": (24, 30, 12, -1), "pinky": (28, 34, 14, -2)})  # fmt: skip
    ang_lib["pinch"] = solve_thumb(pinch, sk, _pad_target(sk, "index", 0.011), (30, 30, 20, 15, 15))
    tripod = _fingers({"index": (40, 40, 20, -2), "middle": (42, 42, 22, 3),
                       "ring": (35, 40, 18, -1), "pinky": (38, 42, 20, -2)})  # fmt: skip
    tripod_target_i = _pad_target(sk, "index", 0.011)
    tripod_target_m = _pad_target(sk, "middle", 0.011)
    ang_lib["tripod"] = solve_thumb(
        tripod,
        sk,
        lambda j, a: 0.5 * (tripod_target_i(j, a) + tripod_target_m(j, a)),
        (30, 30, 20, 15, 15),
    )
    ok = _fingers({"index": (45, 60, 35, 0), "middle": (10, 12, 5, 2),
                   "ring": (12, 14, 6, -2), "pinky": (14, 16, 8, -6)})  # fmt: skip
    ang_lib["ok"] = solve_thumb(ok, sk, _pad_target(sk, "index", 0.011), (30, 30, 20, 15, 15))
    key = _fingers({"index": (55, 85, 35, 0), "middle": (65, 90, 45, 0),
                    "ring": (70, 95, 50, -1), "pinky": (75, 95, 50, -3)})  # fmt: skip
    ang_lib["lateral_pinch"] = solve_thumb(
        key,
        sk,
        _bone_target(sk, "index", 1, np.array([0.0, 0.0, 1.0]), 0.0155),
        (10, 5, 25, 20, 10),
    )
    sph = _fingers(_all(30, 35, 20, 10))
    sph_t = _pad_target(sk, "middle", 0.065)
    ang_lib["spherical"] = solve_thumb(sph, sk, sph_t, (35, 35, 25, 10, 10))
    ang_lib["disc"] = solve_thumb(
        _fingers(_all(22, 22, 15, 14)), sk, _pad_target(sk, "middle", 0.09), (35, 40, 25, 5, 5)
    )
    ang_lib["hook"] = _set_thumb(_fingers(_all(5, 90, 60)), (0, 10, 5, 5, 5))
    rng = anatomical_ranges()
    for name, ang in ang_lib.items():
        ang = np.clip(ang, rng[..., 0], rng[..., 1])
        lib[name] = anatomical_to_pose(ang, sk)
    return lib


def pca_basis(
    library: dict[str, np.ndarray], sk: Skeleton, num_samples: int = 4000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of poses sampled around the library (seeded).

    Samples are random convex blends of two library poses plus Gaussian jitter of the anatomical
    angles (5 degrees), clipped to the anatomical ranges.

    Returns:
        components (45, 45) rows sorted by decreasing variance, mean (45,), variances (45,).
    """
    rng = np.random.default_rng(seed)
    names = sorted(library)
    poses = np.stack([library[n] for n in names])
    ang = pose_to_anatomical(poses, sk)
    i = rng.integers(0, len(names), size=num_samples)
    j = rng.integers(0, len(names), size=num_samples)
    t = rng.uniform(0, 1, size=(num_samples, 1, 1))
    samples = (1 - t) * ang[i] + t * ang[j] + rng.normal(0, _D(5.0), size=(num_samples, 15, 3))
    lim = anatomical_ranges()
    samples = np.clip(samples, lim[..., 0], lim[..., 1])
    x = anatomical_to_pose(samples, sk)
    mean = x.mean(0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    var = s**2 / (num_samples - 1)
    # fix each component's sign (largest-magnitude entry positive) for determinism
    sign = np.sign(vt[np.arange(45), np.abs(vt).argmax(1)])
    return vt * sign[:, None], mean, var
