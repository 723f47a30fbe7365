"""Fit a hand model to tracked 3D keypoints over time (inverse kinematics, batched over frames).

Per side, all T frames are fitted together with torch on the CPU:

1. **Initialisation**: the wrist rotation of every frame by Kabsch (orthogonal Procrustes) between
   the model's flat-hand palm keypoints (wrist, thumb base and the four finger bases, which only
   the wrist rotation moves) and the tracked ones; the translation puts the model's wrist on the
   tracked wrist. Frames with too few confident palm keypoints are interpolated (slerp).
2. **Optimisation** (Adam, learning rates decayed 100x, a fixed number of steps): a residual
   wrist rotation, the translation, an optional per-sequence hand scale and 24 PCA pose
   coefficients (the fingers in the hand model's PCA space; ``residual=True`` adds a small full
   45-D residual), minimising
   - a robust keypoint loss (Huber or Geman-McClure on the distance, weighted by confidence),
   - temporal terms: squared keypoint velocity and acceleration (noise is rough, motion smooth),
   - a pose prior: small PCA coefficients, the coefficients over the model's PCA variances
     (``w_mahalanobis``: toward the model's pose distribution), a smaller 45-D residual, joint
     limits when the model has them.
3. **Gaps**: frames without any confident keypoint (the hand out of view) get the pose of the
   observed frames around them (:func:`fill_gaps`) and are flagged (``HandFit.filled``).

Units: metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from hoisynth.errors import HoisynthError
from hoisynth.geometry import rotations
from hoisynth.hands.base import HandModel
from hoisynth.reconstruct.tracks import HandKeypoints

__all__ = ["FitConfig", "HandFit", "fill_gaps", "fit_hand", "gap_runs", "kabsch"]

#: Keypoints that only the wrist rotation moves (wrist, thumb1, index1, middle1, ring1, pinky1).
PALM_KEYPOINTS: tuple[int, ...] = (0, 1, 5, 9, 13, 17)


@dataclass(frozen=True)
class FitConfig:
    """Settings of :func:`fit_hand`.

    Attributes:
        steps: Adam steps (all frames at once).
        lr: base learning rate (rotation radians, pose coefficients); translation uses lr / 10.
        robust: ``"huber"`` or ``"gm"`` (Geman-McClure) keypoint loss.
        robust_scale: metres where the robust loss turns from quadratic to linear / saturating.
        w_velocity, w_acceleration: weights of the squared keypoint velocity / acceleration per
            frame (in units of ``robust_scale``): the temporal terms.
        w_pca, w_residual, w_limits: pose prior weights.
        fit_scale: fit one hand scale per sequence (tracked hands differ in size).
        min_confidence: keypoints below it count as missing.
        residual: fit a small 45-D pose residual besides the PCA coefficients (False, the
            default: the fingers stay in the hand model's PCA space of ``num_pca_comps``
            components; the residual reached the keypoints with poses 6 sd off the data's in
            the low-variance components).
        w_mahalanobis: weight of a prior toward the hand model's pose distribution: the PCA
            coefficients squared over their variances in the model (OpenHand ships them; other
            models: unit variances), summed, per frame. 0: off.
    """

    steps: int = 150
    lr: float = 0.1
    robust: str = "huber"
    robust_scale: float = 0.01
    w_velocity: float = 0.02
    w_acceleration: float = 0.05
    w_pca: float = 1e-3
    w_residual: float = 1e-2
    w_limits: float = 1.0
    fit_scale: bool = False
    min_confidence: float = 0.3
    residual: bool = False
    w_mahalanobis: float = 0.01


@dataclass
class HandFit:
    """A fitted hand over T frames (hoisynth's MANO layout, flat-hand relative pose).

    Attributes:
        global_orient: (T, 3) axis-angle of the wrist.
        hand_pose: (T, 45) full axis-angle finger pose.
        transl: (T, 3) translation as passed to ``HandModel.forward``.
        scale: fitted hand scale (1.0 unless ``fit_scale``).
        joints: (T, 21, 3) the fitted model's keypoints.
        error: (T,) confidence-weighted mean keypoint distance to the tracks (metres; NaN where
            a frame has no confident keypoint).
        valid: (T,) frames with enough confident keypoints to be observed.
    """

    global_orient: np.ndarray
    hand_pose: np.ndarray
    transl: np.ndarray
    scale: float
    joints: np.ndarray
    error: np.ndarray
    valid: np.ndarray

    @property
    def wrist_rotations(self) -> np.ndarray:
        """(T, 3, 3) wrist rotation matrices."""
        return Rotation.from_rotvec(self.global_orient).as_matrix()

    @property
    def filled(self) -> np.ndarray:
        """(T,) bool: frames without any confident keypoint (the hand out of view), whose pose
        was filled in from the nearest observed frames (:func:`fill_gaps`), not fitted."""
        return ~np.isfinite(self.error)


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rotation R (3, 3) minimising sum w |R (source - mean) - (target - mean)|^2.

    Args:
        source, target: (N, 3) corresponding points (N >= 3, not collinear).
        weights: (N,) non-negative weights (default 1).
    """
    w = np.ones(len(source)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    a = source - (w[:, None] * source).sum(0)
    b = target - (w[:, None] * target).sum(0)
    u, _, vt = np.linalg.svd((w[:, None] * a).T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def _robust(dist: torch.Tensor, kind: str, scale: float) -> torch.Tensor:
    r = dist / scale
    if kind == "huber":
        return torch.where(r < 1.0, 0.5 * r * r, r - 0.5)
    if kind == "gm":
        return r * r / (r * r + 1.0)
    raise HoisynthError(f"unknown robust loss {kind!r}; use 'huber' or 'gm'")


def _initial_rotations(
    rest: np.ndarray, kp: np.ndarray, conf: np.ndarray, min_conf: float
) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) Kabsch wrist rotations and (T,) bool frames that had >= 4 palm keypoints."""
    T = kp.shape[0]
    palm = np.asarray(PALM_KEYPOINTS)
    ok = conf[:, palm] >= min_conf
    frames = ok.sum(1) >= 4
    mats = np.tile(np.eye(3), (T, 1, 1))
    for t in np.flatnonzero(frames):
        m = ok[t]
        mats[t] = kabsch(rest[palm][m], kp[t, palm][m], conf[t, palm][m])
    if not frames.any():
        raise HoisynthError("no frame has 4 confident palm keypoints; the hand cannot be fitted")
    known = np.flatnonzero(frames)
    if len(known) == 1:
        mats[:] = mats[known[0]]
    elif len(known) < T:
        times = np.clip(np.arange(T), known[0], known[-1])
        mats = Slerp(known, Rotation.from_matrix(mats[known]))(times).as_matrix()
    return mats, frames


def _interp(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill rows of (T, D) ``values`` not in ``known`` by linear interpolation (held at ends)."""
    idx = np.flatnonzero(known)
    t = np.arange(len(values))
    return np.stack([np.interp(t, idx, values[idx, d]) for d in range(values.shape[1])], 1)


def pca_variance(hand: HandModel, side: str) -> np.ndarray:
    """(num_pca_comps,) variances of the hand model's PCA pose coefficients: OpenHand's from its
    asset (``pca_variance``), else ones."""
    k = hand.num_pca_comps
    if hand.name == "openhand":
        from hoisynth.hands.openhand import DEFAULT_ASSET

        with np.load(DEFAULT_ASSET) as d:
            if "pca_variance" in d:
                return np.asarray(d["pca_variance"][:k], np.float64)
    return np.ones(k)


def gap_runs(missing: np.ndarray) -> list[tuple[int, int]]:
    """The runs ``(first, last)`` (inclusive) of True in a (T,) bool array, in time order."""
    m = np.concatenate([[False], np.asarray(missing, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(d[::2], d[1::2], strict=True)]


def fill_gaps(
    global_orient: np.ndarray, hand_pose: np.ndarray, transl: np.ndarray, observed: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand's parameters in unobserved frames from the observed ones: in a gap between two
    observed frames the wrist rotation is slerped and the translation and finger pose are
    interpolated linearly; before the first / after the last observed frame they are held.
    Arrays are (T, 3), (T, 45), (T, 3); ``observed`` (T,) bool with at least one True."""
    known = np.flatnonzero(observed)
    if len(known) == len(observed):
        return global_orient, hand_pose, transl
    t = np.clip(np.arange(len(observed)), known[0], known[-1])
    if len(known) == 1:
        orient = np.repeat(global_orient[known], len(observed), axis=0)
    else:
        orient = Slerp(known, Rotation.from_rotvec(global_orient[known]))(t).as_rotvec()
    orient[known] = global_orient[known]
    return orient, _interp(hand_pose, observed), _interp(transl, observed)


def fit_hand(
    hand: HandModel, side: str, track: HandKeypoints, config: FitConfig = FitConfig()
) -> HandFit:
    """Fit ``hand`` (built with ``flat_hand_mean=True``, ``use_pca=False``) to one side's track.

    Deterministic: the same inputs give the same fit.
    """
    if hand.use_pca or not hand.flat_hand_mean:
        raise HoisynthError("fit_hand needs a hand model built with flat_hand_mean=True, no PCA")
    dtype = hand.dtype
    kp = np.asarray(track.keypoints, np.float64)
    conf = np.where(np.asarray(track.confidence) >= config.min_confidence, track.confidence, 0.0)
    T = kp.shape[0]
    zeros3 = torch.zeros(1, 3, dtype=dtype)
    with torch.no_grad():
        rest = hand(zeros3, torch.zeros(1, 45, dtype=dtype), side=side, keypoints_only=True)
    rest_kp = rest.joints[0].double().numpy()
    r_init, valid = _initial_rotations(rest_kp, kp, conf, config.min_confidence)
    wrist_known = valid & (conf[:, 0] > 0)
    if not wrist_known.any():
        raise HoisynthError(f"the {side} hand's wrist is never tracked; it cannot be fitted")
    wrist = _interp(np.nan_to_num(kp[:, 0]), wrist_known)
    # the model's wrist keypoint for the initial rotation and zero translation
    with torch.no_grad():
        aa0 = rotations.matrix_to_axis_angle(torch.as_tensor(r_init, dtype=dtype))
        w0 = hand(aa0, torch.zeros(T, 45, dtype=dtype), side=side, keypoints_only=True).joints[:, 0]
    transl0 = wrist - w0.double().numpy()

    r0 = torch.as_tensor(r_init, dtype=dtype)
    d_rot = torch.zeros(T, 3, dtype=dtype, requires_grad=True)
    transl = torch.as_tensor(transl0, dtype=dtype).clone().requires_grad_(True)
    coef = torch.zeros(T, hand.num_pca_comps, dtype=dtype, requires_grad=True)
    resid = torch.zeros(T, 45, dtype=dtype, requires_grad=True)
    log_scale = torch.zeros(1, dtype=dtype, requires_grad=config.fit_scale)
    target = torch.as_tensor(np.nan_to_num(kp), dtype=dtype)
    weight = torch.as_tensor(conf, dtype=dtype)
    wsum = weight.sum().clamp_min(1e-9)
    limits = hand.has_joint_limits(side)
    inv_var = torch.as_tensor(1.0 / pca_variance(hand, side), dtype=dtype)
    groups = [
        {"params": [d_rot, coef, resid] if config.residual else [d_rot, coef], "lr": config.lr},
        {"params": [transl], "lr": config.lr / 10},
    ]
    if config.fit_scale:
        groups.append({"params": [log_scale], "lr": config.lr / 10})
    opt = torch.optim.Adam(groups)
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.01 ** (1.0 / max(1, config.steps)))

    def pose_now() -> tuple[torch.Tensor, torch.Tensor]:
        rot = r0 @ rotations.axis_angle_to_matrix(d_rot)
        full = hand.pose_from_pca(coef, side) + resid
        return rot, full

    for _ in range(config.steps):
        rot, full = pose_now()
        out = hand(rotations.matrix_to_axis_angle(rot), full, transl, scale=log_scale.exp(),
                   side=side, keypoints_only=True)  # fmt: skip
        joints = out.joints
        dist = (joints - target).norm(dim=-1)
        loss = (weight * _robust(dist, config.robust, config.robust_scale)).sum() / wsum
        if T >= 3 and config.w_acceleration:
            acc = (joints[2:] - 2 * joints[1:-1] + joints[:-2]) / config.robust_scale
            loss = loss + config.w_acceleration * (acc * acc).sum(-1).mean()
        if T >= 2 and config.w_velocity:
            vel = (joints[1:] - joints[:-1]) / config.robust_scale
            loss = loss + config.w_velocity * (vel * vel).sum(-1).mean()
        loss = loss + config.w_pca * (coef * coef).sum(-1).mean()
        if config.w_mahalanobis:
            loss = loss + config.w_mahalanobis * (coef * coef * inv_var).sum(-1).mean()
        loss = loss + config.w_residual * (resid * resid).sum(-1).mean()
        if limits and config.w_limits:
            over = full - hand.clamp_to_limits(full, side)
            loss = loss + config.w_limits * (over * over).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()

    with torch.no_grad():
        rot, full = pose_now()
        orient = rotations.matrix_to_axis_angle(rot)
        if limits:
            full = hand.clamp_to_limits(full, side)
        observed = conf.sum(1) > 0
        if not observed.all():  # frames out of view: from the nearest observed ones
            o, p, d = fill_gaps(orient.double().numpy(), full.double().numpy(),
                                transl.double().numpy(), observed)  # fmt: skip
            orient, full = torch.as_tensor(o, dtype=dtype), torch.as_tensor(p, dtype=dtype)
            transl = torch.as_tensor(d, dtype=dtype)
        joints = hand(orient, full, transl, scale=log_scale.exp(), side=side,
                      keypoints_only=True).joints  # fmt: skip
        dist = (joints - target).norm(dim=-1).double().numpy()
    w = conf
    with np.errstate(invalid="ignore", divide="ignore"):
        error = (w * dist).sum(1) / w.sum(1)
    return HandFit(
        global_orient=orient.double().numpy(),
        hand_pose=full.double().numpy(),
        transl=transl.detach().double().numpy(),
        scale=float(log_scale.exp()),
        joints=joints.double().numpy(),
        error=np.where(w.sum(1) > 0, error, np.nan),
        valid=valid,
    )
