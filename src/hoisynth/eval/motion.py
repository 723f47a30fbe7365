"""Motion metrics: diversity, smoothness, guidance adherence and reference errors.

Units are metres, radians and seconds; ``T`` frames at ``fps``, derivatives use ``dt = 1 / fps``.
Hand keypoints are the 21 of ``hoisynth.hands.model_data.KEYPOINT_NAMES`` (index 0 the wrist).

Metrics (unit; definition; paper; our reading in brackets):

- ``sd`` (m), variant ``flowhoi`` (default): for K samples of one condition
  ``2/(K(K-1)) sum_{i<j} ||h_i - h_j||_2 / T'`` with ``h`` the flattened joint trajectory of both
  hands (FlowHOI S9). It is not invariant to T': a constant offset s gives ``|s| sqrt(2J / T')``.
- ``sd`` (m), variant ``diffh2o``: mean pairwise distance between wrist trajectories (DiffH2O Sec.
  5.3.2). [Distance of two trajectories: the mean over frames and hands of the per-frame Euclidean
  wrist distance, so a constant offset s gives |s|.]
- ``od`` (m): the same pairwise mean over all test samples (FlowHOI S10 / DiffH2O).
- ``jerk_pos`` (m/s^3): ``(1/T) sum_t ||d^3 p/dt^3||`` of the object position with derivatives by
  ``np.gradient`` applied three times (FlowHOI S15). [Literally: all T frames with numpy's default
  one-sided differences at the ends, which inflate the 3 frames at each end; ``trim_edges=True``
  averages only the frames where all three differences are central.]
- ``jerk_ang`` (rad/s^3): the same on the object axis-angle (FlowHOI). [Made continuous first:
  each frame takes the equivalent axis-angle (``+-2 pi k`` along its axis) nearest the previous
  frame's, else a 2 pi wrap would read as a jerk.]
- ``acc_g_pos`` (m/s^2): mean absolute second derivative of the wrist position over frames,
  components and hands (FlowHOI S16). ["Second-order finite differences":
  ``(x[t+1] - 2 x[t] + x[t-1]) fps^2`` on the T - 2 inner frames, exact for quadratic motion.]
- ``acc_l_pos`` (m/s^2): the same for the other 20 keypoints relative to the wrist (FlowHOI S16).
- ``acc_g_rot`` / ``acc_l_rot`` (rad/s^2): the same for the wrist axis-angle (``global_orient``)
  and the 15 finger joint axis-angles (``hand_pose``), both made continuous.
- ``t_vel`` (m/s): wrist speed across the grasp/interaction boundary t_g,
  ``|w(t_g + 1) - w(t_g)| * fps`` averaged over the hands (DiffH2O Sec. 5.3.3, "wrist velocities
  at the transition"). [t_g is the last grasping frame, ``labels["grasp_frame"]``; the forward
  difference is the step where a two-stage model would jump.]
- ``ge`` (m): mean per-joint distance to the reference joints at t_g over the joints of the
  grasping hand(s) (FlowHOI S13: the hands near the object at the reference t_g);
  ``hands="all"`` uses both hands, as DiffH2O's reference grasp "contains both hands".
- ``ha`` (0/1): the active hands of the motion equal those of the reference (DiffH2O: "the ratio
  at which the diffusion model maintains the correct handedness according to the reference");
  the set value is the fraction of matches.
- ``fde`` (m): ``||o_gen(N-1) - o_ref(N-1)||`` of the object position in the final frame (FlowHOI
  S14). [Pose read as position; the rotation error is ``fde_rot`` (rad), the geodesic angle
  between the final orientations.]

Active hands (:func:`active_hands`): a hand is active when it is in contact (at least 7 vertices
within 5 mm, :class:`~hoisynth.eval.physical.HandPhysicalMetrics.in_contact`) on at least
``min_fraction`` (10%) of the evaluated interaction frames; the result is ``"right"``, ``"left"``,
``"both"`` or ``None`` (no hand). Sequences of different lengths are compared on their first
``min(T)`` frames, and on the hands present in all of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from hoisynth.errors import EvaluationError

__all__ = [
    "MotionTrajectories",
    "ReferenceMotionMetrics",
    "SequenceMotionMetrics",
    "active_hands",
    "continuous_axis_angle",
    "derivative",
    "final_displacement_error",
    "grasp_error",
    "hand_accelerations",
    "handedness_accuracy",
    "mean_pairwise_distance",
    "motion_metrics",
    "motion_trajectories",
    "object_jerk",
    "overall_diversity",
    "reference_motion_metrics",
    "sample_diversity",
    "second_difference",
    "third_derivative",
    "trajectory_distance",
    "transition_wrist_velocity",
]

Variant = Literal["flowhoi", "diffh2o"]
SIDE_ORDER = ("right", "left")


@dataclass
class MotionTrajectories:
    """What the motion metrics read from a sequence (world frame, metres, radians).

    Attributes:
        fps: frames per second.
        joints: side -> (T, 21, 3) keypoints of each present hand.
        global_orient: side -> (T, 3) wrist axis-angle.
        hand_pose: side -> (T, 45) finger axis-angles.
        object_transl: (T, 3) object position.
        object_orient: (T, 3) object axis-angle.
        grasp_frame: last frame of the grasping stage, or None.
    """

    fps: float
    joints: dict[str, np.ndarray]
    global_orient: dict[str, np.ndarray]
    hand_pose: dict[str, np.ndarray]
    object_transl: np.ndarray
    object_orient: np.ndarray
    grasp_frame: int | None = None

    @property
    def num_frames(self) -> int:
        return int(self.object_transl.shape[0])

    @property
    def sides(self) -> tuple[str, ...]:
        return tuple(s for s in SIDE_ORDER if s in self.joints)


def motion_trajectories(seq: object, hand_model: object) -> MotionTrajectories:
    """Pose the hands of a ``HOISequence`` once and collect the arrays the metrics use."""
    with torch.inference_mode():
        outs = seq.hand_outputs(hand_model)  # type: ignore[attr-defined]
    if not outs:
        raise EvaluationError("the sequence has no present hand; mark a hand present")
    labels = getattr(seq, "labels", {}) or {}
    g = labels.get("grasp_frame")
    return MotionTrajectories(
        fps=float(seq.fps),  # type: ignore[attr-defined]
        joints={s: o.joints.detach().cpu().double().numpy() for s, o in outs.items()},
        global_orient={
            s: np.asarray(seq.hands[s].global_orient, np.float64)  # type: ignore[attr-defined]
            for s in outs
        },
        hand_pose={
            s: np.asarray(seq.hands[s].hand_pose, np.float64)  # type: ignore[attr-defined]
            for s in outs
        },
        object_transl=np.asarray(seq.object_transl, np.float64),  # type: ignore[attr-defined]
        object_orient=np.asarray(seq.object_orient, np.float64),  # type: ignore[attr-defined]
        grasp_frame=int(g) if isinstance(g, int) and not isinstance(g, bool) else None,
    )


# ----------------------------------------------------------------------------------------------
# Derivatives and rotations
# ----------------------------------------------------------------------------------------------


def _check_fps(fps: float) -> float:
    if not (np.isfinite(fps) and fps > 0):
        raise EvaluationError(f"fps={fps!r} must be a positive number")
    return float(fps)


def derivative(x: np.ndarray, fps: float, order: int) -> np.ndarray:
    """``order``-th time derivative along axis 0 by ``np.gradient`` applied ``order`` times
    (central differences inside, one-sided at the ends); (T, ...) -> (T, ...), units per s^order."""
    x = np.asarray(x, np.float64)
    if x.shape[0] < 2:
        raise EvaluationError(f"need at least 2 frames for a derivative, got {x.shape[0]}")
    dt = 1.0 / _check_fps(fps)
    for _ in range(order):
        x = np.gradient(x, dt, axis=0)
    return x


def third_derivative(x: np.ndarray, fps: float) -> np.ndarray:
    """(T, ...) third time derivative (see :func:`derivative`)."""
    return derivative(x, fps, 3)


def second_difference(x: np.ndarray, fps: float) -> np.ndarray:
    """(T - 2, ...) central second difference ``(x[t+1] - 2 x[t] + x[t-1]) * fps^2``."""
    x = np.asarray(x, np.float64)
    if x.shape[0] < 3:
        raise EvaluationError(f"need at least 3 frames for an acceleration, got {x.shape[0]}")
    return (x[2:] - 2.0 * x[1:-1] + x[:-2]) * _check_fps(fps) ** 2


def continuous_axis_angle(aa: np.ndarray) -> np.ndarray:
    """(T, ..., 3) axis-angle made continuous in time without changing any rotation.

    A rotation ``theta * n`` equals ``(theta + 2 pi k) * n`` for every integer k; each frame
    takes the k whose vector is nearest the previous frame's (already continuous) vector.
    """
    a = np.array(aa, np.float64)
    if a.shape[-1] != 3 or a.ndim < 2:
        raise EvaluationError(f"axis-angle arrays must be (T, ..., 3), got {a.shape}")
    flat = a.reshape(a.shape[0], -1, 3)
    for t in range(1, flat.shape[0]):
        v = flat[t]
        ang = np.linalg.norm(v, axis=-1)
        moved = ang > 1e-12
        axis = v / np.maximum(ang, 1e-300)[:, None]
        # The candidates n (ang + 2 pi k) lie on a line; the nearest to the previous vector p
        # has ang + 2 pi k closest to n . p.
        proj = np.einsum("kd,kd->k", axis, flat[t - 1])
        k = np.round((proj - ang) / (2.0 * np.pi))
        flat[t, moved] = (axis * (ang + 2.0 * np.pi * k)[:, None])[moved]
    return flat.reshape(a.shape)


# ----------------------------------------------------------------------------------------------
# Smoothness
# ----------------------------------------------------------------------------------------------


def object_jerk(
    object_transl: np.ndarray, object_orient: np.ndarray, fps: float, trim_edges: bool = False
) -> tuple[float, float]:
    """FlowHOI S15: mean jerk norm of the object position (m/s^3) and axis-angle (rad/s^3).

    Args:
        object_transl: (T, 3) positions in metres.
        object_orient: (T, 3) axis-angles in radians (made continuous first).
        fps: frames per second.
        trim_edges: average only frames 3 .. T-4, where every difference is central (needs
            T >= 7); default: all frames, as FlowHOI writes it.
    """
    p = np.asarray(object_transl, np.float64)
    r = continuous_axis_angle(np.asarray(object_orient, np.float64))
    if p.ndim != 2 or p.shape[1] != 3 or r.shape != p.shape:
        raise EvaluationError(f"object arrays must both be (T, 3), got {p.shape} and {r.shape}")
    jp = np.linalg.norm(third_derivative(p, fps), axis=-1)
    jr = np.linalg.norm(third_derivative(r, fps), axis=-1)
    if trim_edges:
        if len(jp) < 7:
            raise EvaluationError(f"trim_edges needs at least 7 frames, got {len(jp)}")
        jp, jr = jp[3:-3], jr[3:-3]
    return float(jp.mean()), float(jr.mean())


def hand_accelerations(traj: MotionTrajectories) -> dict[str, float]:
    """FlowHOI S16: mean absolute accelerations, averaged over frames, components and hands.

    Returns:
        ``acc_g_pos`` (wrist keypoint, m/s^2), ``acc_l_pos`` (other keypoints minus the wrist,
        m/s^2), ``acc_g_rot`` (wrist axis-angle, rad/s^2), ``acc_l_rot`` (finger axis-angles,
        rad/s^2).
    """
    fps = traj.fps
    g_pos, l_pos, g_rot, l_rot = [], [], [], []
    for side in traj.sides:
        j = traj.joints[side]
        wrist = j[:, 0]
        g_pos.append(np.abs(second_difference(wrist, fps)).mean())
        l_pos.append(np.abs(second_difference(j[:, 1:] - wrist[:, None], fps)).mean())
        go = continuous_axis_angle(traj.global_orient[side])
        g_rot.append(np.abs(second_difference(go, fps)).mean())
        hp = continuous_axis_angle(traj.hand_pose[side].reshape(-1, 15, 3))
        l_rot.append(np.abs(second_difference(hp, fps)).mean())
    return {
        "acc_g_pos": float(np.mean(g_pos)),
        "acc_l_pos": float(np.mean(l_pos)),
        "acc_g_rot": float(np.mean(g_rot)),
        "acc_l_rot": float(np.mean(l_rot)),
    }


def transition_wrist_velocity(
    traj: MotionTrajectories, frame: int | None = None, sides: Sequence[str] | None = None
) -> float:
    """DiffH2O T_vel in m/s: ``|w(t_g + 1) - w(t_g)| * fps`` averaged over ``sides`` (default
    the present hands); ``frame`` defaults to ``traj.grasp_frame``. At the last frame the
    backward difference is used."""
    t_g = traj.grasp_frame if frame is None else int(frame)
    if t_g is None:
        raise EvaluationError("no grasp frame: pass frame= or set labels['grasp_frame']")
    t = traj.num_frames
    if not 0 <= t_g < t or t < 2:
        raise EvaluationError(f"grasp frame {t_g} is outside [0, {t}) or the motion is too short")
    a, b = (t_g, t_g + 1) if t_g + 1 < t else (t_g - 1, t_g)
    use = list(traj.sides if sides is None else sides)
    missing = [s for s in use if s not in traj.joints]
    if missing or not use:
        raise EvaluationError(f"hands {missing or use} are not present in the motion")
    speeds = [np.linalg.norm(traj.joints[s][b, 0] - traj.joints[s][a, 0]) * traj.fps for s in use]
    return float(np.mean(speeds))


# ----------------------------------------------------------------------------------------------
# Diversity
# ----------------------------------------------------------------------------------------------


def _common(trajs: Sequence[MotionTrajectories]) -> tuple[int, tuple[str, ...]]:
    if len(trajs) == 0:
        raise EvaluationError("no motions given; pass at least two")
    t = min(tr.num_frames for tr in trajs)
    sides = tuple(s for s in SIDE_ORDER if all(s in tr.joints for tr in trajs))
    if not sides:
        raise EvaluationError("the motions share no present hand; compare motions of one hand")
    return t, sides


def diversity_features(
    trajs: Sequence[MotionTrajectories], variant: Variant = "flowhoi"
) -> np.ndarray:
    """(S, T, K, 3) the trajectories the diversity compares: all 21 keypoints of the shared
    hands (``flowhoi``, K = 21 H) or their wrists (``diffh2o``, K = H), first ``min T`` frames."""
    if variant not in ("flowhoi", "diffh2o"):
        raise EvaluationError(f"variant={variant!r}; use 'flowhoi' or 'diffh2o'")
    t, sides = _common(trajs)
    pick = slice(None) if variant == "flowhoi" else slice(0, 1)
    return np.stack(
        [np.concatenate([tr.joints[s][:t, pick] for s in sides], axis=1) for tr in trajs]
    )


def trajectory_distance(a: np.ndarray, b: np.ndarray, variant: Variant = "flowhoi") -> float:
    """Distance of two (T, K, 3) trajectories in metres.

    ``flowhoi``: ``||a - b||_2 / T`` of the flattened arrays (FlowHOI S9).
    ``diffh2o``: mean over frames and points of the per-point Euclidean distance.
    """
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[2] != 3:
        raise EvaluationError(
            f"trajectories must be equal (T, K, 3) arrays, got {a.shape}, {b.shape}"
        )
    if variant == "flowhoi":
        return float(np.linalg.norm(a - b) / a.shape[0])
    if variant == "diffh2o":
        return float(np.linalg.norm(a - b, axis=-1).mean())
    raise EvaluationError(f"variant={variant!r}; use 'flowhoi' or 'diffh2o'")


def mean_pairwise_distance(features: np.ndarray, variant: Variant = "flowhoi") -> float:
    """``2/(S(S-1)) sum_{i<j} dist(x_i, x_j)`` over (S, T, K, 3) trajectories (S >= 2)."""
    x = np.asarray(features, np.float64)
    s = x.shape[0]
    if s < 2:
        raise EvaluationError(f"diversity needs at least 2 motions, got {s}")
    t = x.shape[1]
    total = 0.0
    if variant == "flowhoi":
        flat = x.reshape(s, -1)
        sq = np.einsum("ij,ij->i", flat, flat)
        gram = flat @ flat.T
        d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * gram, 0.0)
        iu = np.triu_indices(s, 1)
        # The Gram trick loses digits for nearly equal samples; recompute small ones exactly.
        d = np.sqrt(d2[iu])
        small = d < 1e-6 * np.sqrt(max(sq.max(), 1e-300))
        for k in np.flatnonzero(small):
            d[k] = np.linalg.norm(flat[iu[0][k]] - flat[iu[1][k]])
        total = float(d.sum()) / t
    elif variant == "diffh2o":
        for i in range(s - 1):
            total += float(np.linalg.norm(x[i + 1 :] - x[i], axis=-1).mean(axis=(1, 2)).sum())
    else:
        raise EvaluationError(f"variant={variant!r}; use 'flowhoi' or 'diffh2o'")
    return total * 2.0 / (s * (s - 1))


def sample_diversity(samples: Sequence[MotionTrajectories], variant: Variant = "flowhoi") -> float:
    """SD of K >= 2 samples generated for the same condition (metres)."""
    return mean_pairwise_distance(diversity_features(samples, variant), variant)


def overall_diversity(
    samples: Sequence[MotionTrajectories],
    variant: Variant = "flowhoi",
    max_samples: int | None = None,
    seed: int = 0,
) -> float:
    """OD over all test samples (metres); ``max_samples`` draws a seeded random subset first."""
    items = list(samples)
    if max_samples is not None and len(items) > max_samples:
        pick = np.random.default_rng(seed).choice(len(items), max_samples, replace=False)
        items = [items[i] for i in sorted(pick)]
    return mean_pairwise_distance(diversity_features(items, variant), variant)


# ----------------------------------------------------------------------------------------------
# Guidance and reference metrics
# ----------------------------------------------------------------------------------------------


def active_hands(
    in_contact: dict[str, np.ndarray],
    frames: np.ndarray,
    start: int = 0,
    min_fraction: float = 0.1,
) -> str | None:
    """Which hands interact: ``"right"``, ``"left"``, ``"both"`` or None.

    Args:
        in_contact: side -> (F,) per-frame in-contact flags on the evaluated ``frames``.
        frames: (F,) evaluated frame indices.
        start: first frame of the interaction phase (earlier frames are ignored).
        min_fraction: share of the interaction frames a hand must be in contact on.
    """
    if not 0 < min_fraction <= 1:
        raise EvaluationError(f"min_fraction={min_fraction} must be in (0, 1]")
    f = np.asarray(frames)
    phase = f >= start
    if not phase.any():
        phase = np.ones_like(f, bool)
    sides = []
    for side in SIDE_ORDER:
        flags = in_contact.get(side)
        if flags is None:
            continue
        flags = np.asarray(flags, bool)[phase]
        if flags.any() and flags.mean() >= min_fraction:
            sides.append(side)
    if len(sides) == 2:
        return "both"
    return sides[0] if sides else None


def handedness_accuracy(generated: Sequence[str | None], reference: Sequence[str | None]) -> float:
    """HA: fraction of motions whose active hands equal the reference's (same order)."""
    if len(generated) != len(reference) or not generated:
        raise EvaluationError(
            f"need equally many generated ({len(generated)}) and reference ({len(reference)}) "
            "hand labels, at least one"
        )
    return float(np.mean([g == r for g, r in zip(generated, reference, strict=True)]))


def grasp_error(
    generated: dict[str, np.ndarray], reference: dict[str, np.ndarray], sides: Sequence[str]
) -> float:
    """GE in metres: mean Euclidean distance over the joints of ``sides`` between the generated
    and reference (J, 3) joints at the transition frame (FlowHOI S13 for one motion)."""
    if not sides:
        raise EvaluationError("grasp_error needs at least one hand side")
    dists = []
    for s in sides:
        if s not in generated or s not in reference:
            raise EvaluationError(f"the {s} hand is missing from the generated or reference joints")
        g, r = np.asarray(generated[s], np.float64), np.asarray(reference[s], np.float64)
        if g.shape != r.shape or g.ndim != 2 or g.shape[1] != 3:
            raise EvaluationError(f"joint arrays must be equal (J, 3), got {g.shape}, {r.shape}")
        dists.append(np.linalg.norm(g - r, axis=1))
    return float(np.concatenate(dists).mean())


def final_displacement_error(
    generated: MotionTrajectories, reference: MotionTrajectories
) -> tuple[float, float]:
    """FDE: final-frame object position error (m) and orientation geodesic angle (rad)."""
    from hoisynth.geometry.rotations import axis_angle_to_matrix

    pos = float(np.linalg.norm(generated.object_transl[-1] - reference.object_transl[-1]))
    aa = torch.from_numpy(np.stack([generated.object_orient[-1], reference.object_orient[-1]]))
    r = axis_angle_to_matrix(aa.double()).numpy()
    cos = (np.trace(r[0].T @ r[1]) - 1.0) / 2.0
    return pos, float(np.arccos(np.clip(cos, -1.0, 1.0)))


@dataclass
class SequenceMotionMetrics:
    """Reference-free motion metrics of one sequence (see the module table)."""

    jerk_pos: float
    jerk_ang: float
    acc_g_pos: float
    acc_l_pos: float
    acc_g_rot: float
    acc_l_rot: float
    t_vel: float

    def summary(self) -> dict[str, float]:
        return dict(self.__dict__)


def motion_metrics(
    traj: MotionTrajectories, grasp_frame: int | None = None, trim_edges: bool = False
) -> SequenceMotionMetrics:
    """Jerk, accelerations and T_vel (NaN when no grasp frame is known) of one motion."""
    jp, ja = object_jerk(traj.object_transl, traj.object_orient, traj.fps, trim_edges)
    acc = hand_accelerations(traj)
    t_g = traj.grasp_frame if grasp_frame is None else grasp_frame
    t_vel = transition_wrist_velocity(traj, t_g) if t_g is not None else float("nan")
    return SequenceMotionMetrics(jerk_pos=jp, jerk_ang=ja, t_vel=t_vel, **acc)


@dataclass
class ReferenceMotionMetrics:
    """Metrics of a generated motion against its reference (see the module table).

    Attributes:
        ge_m: grasp error (NaN without a transition frame).
        ge_sides: hands GE averaged over.
        ha: 1.0 if the active hands match, else 0.0.
        active: active hands of the generated motion.
        reference_active: active hands of the reference.
        fde_m: final object position error.
        fde_rot_rad: final object orientation error.
    """

    ge_m: float
    ge_sides: tuple[str, ...]
    ha: float
    active: str | None
    reference_active: str | None
    fde_m: float
    fde_rot_rad: float

    def summary(self) -> dict[str, float]:
        return {"ge": self.ge_m, "ha": self.ha, "fde": self.fde_m, "fde_rot": self.fde_rot_rad}


def reference_motion_metrics(
    generated: MotionTrajectories,
    reference: MotionTrajectories,
    generated_active: str | None,
    reference_active: str | None,
    reference_in_contact_at_grasp: dict[str, bool] | None = None,
    frame: int | None = None,
    hands: Literal["grasping", "all"] = "grasping",
) -> ReferenceMotionMetrics:
    """GE, HA and FDE of one generated motion against its reference.

    Args:
        generated, reference: the two motions' trajectories.
        generated_active, reference_active: their :func:`active_hands`.
        reference_in_contact_at_grasp: side -> whether the reference hand touches the object at
            the transition frame (FlowHOI's "grasping hand(s)"); without it, or when no hand
            touches, GE uses every shared hand.
        frame: transition frame (default the reference's grasp frame).
        hands: ``"grasping"`` (FlowHOI) or ``"all"`` (DiffH2O's two-hand reference grasp).
    """
    t_g = reference.grasp_frame if frame is None else frame
    shared = [s for s in SIDE_ORDER if s in generated.joints and s in reference.joints]
    sides = shared
    if hands == "grasping" and reference_in_contact_at_grasp:
        grasping = [s for s in shared if reference_in_contact_at_grasp.get(s, False)]
        sides = grasping or shared
    elif hands not in ("grasping", "all"):
        raise EvaluationError(f"hands={hands!r}; use 'grasping' or 'all'")
    ge = float("nan")
    if t_g is not None and sides and t_g < min(generated.num_frames, reference.num_frames):
        ge = grasp_error(
            {s: generated.joints[s][t_g] for s in sides},
            {s: reference.joints[s][t_g] for s in sides},
            sides,
        )
    fde, fde_rot = final_displacement_error(generated, reference)
    return ReferenceMotionMetrics(
        ge_m=ge,
        ge_sides=tuple(sides),
        ha=float(generated_active == reference_active),
        active=generated_active,
        reference_active=reference_active,
        fde_m=fde,
        fde_rot_rad=fde_rot,
    )
