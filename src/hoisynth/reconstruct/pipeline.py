"""From tracks to a ``HOISequence``: fit, detect transitions, align, carry, filter.

:func:`reconstruct` runs the steps of :mod:`hoisynth.reconstruct` on one
:class:`~hoisynth.reconstruct.tracks.TrackSequence` and returns a :class:`Reconstruction`: the
sequence when every filter passes, else the reason it was rejected (one line).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import HoisynthError
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.sdf_grid import SDFGrid
from hoisynth.hands.base import HandModel
from hoisynth.reconstruct.align import AlignConfig, AlignResult, align_grasp, merge_alignments
from hoisynth.reconstruct.carry import Hold, carry_object, rigid_motion
from hoisynth.reconstruct.fit import PALM_KEYPOINTS, FitConfig, HandFit, fit_hand, gap_runs
from hoisynth.reconstruct.tracks import TrackSequence
from hoisynth.reconstruct.transitions import TransitionConfig, detect_grasp, detect_release

__all__ = ["FilterConfig", "Reconstruction", "ReconstructConfig", "reconstruct"]

TIP_KEYPOINTS = (4, 8, 12, 16, 20)


@dataclass(frozen=True)
class FilterConfig:
    """When a reconstruction is rejected (metres, seconds).

    Attributes:
        min_keypoints: a frame is observed with at least this many confident keypoints.
        max_gap_s: a run of unobserved frames (the hand out of view, not detected) longer than
            this rejects the sequence; shorter gaps are filled by the fit from the frames
            around them (:func:`~hoisynth.reconstruct.fit.fill_gaps`) and flagged in the
            output's ``metadata["filled_frames"]``.
        max_missing_fraction: more unobserved frames than this in all rejects the sequence.
        max_fit_error: median keypoint error of the fit above this rejects it.
        max_penetration: deepest hand-vertex penetration while holding (95th percentile over
            the held frames) above this rejects it.
        max_jerk: 95th percentile wrist jerk (m/s^3) above this rejects it.
        require_contact: reject when the contact hypotheses fail after alignment.
    """

    min_keypoints: int = 15
    max_gap_s: float = 3.0
    max_missing_fraction: float = 0.5
    max_fit_error: float = 0.03
    max_penetration: float = 0.01
    max_jerk: float = 1000.0
    require_contact: bool = True


@dataclass(frozen=True)
class ReconstructConfig:
    """All settings of :func:`reconstruct`.

    Attributes:
        align_moves: where the alignment's offset goes: ``"hands"`` (default: the grasping
            hands move by -offset over the hold, ramped in and out like the pose correction,
            and the object keeps the pose the tracks give) or ``"object"`` (the paper: the
            object's whole trajectory moves by the offset).
        carry: ``"keypoints"`` or ``"wrist"`` (:func:`~hoisynth.reconstruct.carry.carry_object`).
        support_tolerance: the carried object rests on the table when its lowest point is
            within this of where it was at the start (metres; for releases without a visible
            opening, :func:`~hoisynth.reconstruct.transitions.detect_release`).
        video_thumb_gate: the grasp's thumb gate on keypoints lifted from video
            (:meth:`for_video`; metres): MediaPipe's thumb is its least accurate chain, and
            on rendered hands the lifted thumb tip sits 6-10 cm from the surface at the true
            grasp of some hands whose other tips touch (the tracks' 5 cm gate stays shut).
    """

    fit: FitConfig = FitConfig()
    transitions: TransitionConfig = TransitionConfig()
    align: AlignConfig = AlignConfig()
    filters: FilterConfig = FilterConfig()
    align_enabled: bool = True
    align_moves: str = "hands"
    carry: str = "keypoints"
    sdf_resolution: int = 48
    pose_ramp_s: float = 0.5
    support_tolerance: float = 0.02
    video_thumb_gate: float = 0.10

    def for_video(self) -> ReconstructConfig:
        """These settings for keypoints lifted from video: the thumb gate ``video_thumb_gate``."""
        return replace(self, transitions=replace(self.transitions,
                                                 thumb_gate=self.video_thumb_gate))  # fmt: skip

    def __post_init__(self) -> None:
        if self.align_moves not in ("hands", "object"):
            raise HoisynthError(
                f"align_moves is {self.align_moves!r}; use 'hands' (keep the given object pose) "
                "or 'object' (the paper's object offset)"
            )


@dataclass
class Reconstruction:
    """The outcome for one recording.

    Attributes:
        name: the recording's name.
        sequence: the reconstructed sequence (also set for rejected ones, for inspection).
        accepted: whether every filter passed.
        reason: why it was rejected ("" when accepted).
        fits: side -> :class:`HandFit`.
        holds: the (side, grasp, release) intervals found.
        alignment: the alignment at the first grasp, or None.
        info: figures behind the filters (JSON-serialisable).
    """

    name: str
    sequence: HOISequence | None
    accepted: bool
    reason: str
    fits: dict[str, HandFit] = field(default_factory=dict)
    holds: list[Hold] = field(default_factory=list)
    alignment: AlignResult | None = None
    info: dict[str, Any] = field(default_factory=dict)


def _object_local(points: np.ndarray, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """(T, N, 3) world points -> object frame for (T, 3, 3) rotations and (T, 3) positions."""
    return np.einsum("tji,tnj->tni", rot, points - pos[:, None])


def _sdf(sdf: SDFGrid, points: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return sdf(torch.as_tensor(points, dtype=sdf.values.dtype)).double().numpy()


def _tip_distances(
    sdf: SDFGrid, joints: np.ndarray, rot: np.ndarray, pos: np.ndarray
) -> np.ndarray:
    return _sdf(sdf, _object_local(joints[:, list(TIP_KEYPOINTS)], rot, pos))


def _held_trajectory(rot0: np.ndarray, pos0: np.ndarray, wr: np.ndarray, wp: np.ndarray, g: int,
                     joints: np.ndarray | None = None):  # fmt: skip
    """Object poses if the hand held it fixed from frame g (pose rot0/pos0 at g): moved by the
    Kabsch motion of the palm keypoints (``joints`` (T, 21, 3); robust to one bad wrist frame,
    blind to the fingers opening), else fixed in the wrist frame (wr, wp)."""
    if joints is None:
        rel_r = wr[g].T @ rot0
        rel_p = wr[g].T @ (pos0 - wp[g])
        return wr @ rel_r, wp + np.einsum("tij,j->ti", wr, rel_p)
    palm = joints[:, list(PALM_KEYPOINTS)]
    rot, pos = np.empty((len(joints), 3, 3)), np.empty((len(joints), 3))
    for t in range(len(joints)):
        r, d = rigid_motion(palm[g], palm[t])
        rot[t], pos[t] = r @ rot0, r @ pos0 + d
    return rot, pos


def _lowest_points(mesh: ObjectMesh, count: int = 256) -> np.ndarray:
    """Up to ``count`` vertices of the mesh (an even subsample): enough for its lowest point."""
    v = np.asarray(mesh.vertices, np.float64)
    return v[:: max(1, len(v) // count)]


def _ramp(T: int, start: int, end: int, width: int) -> np.ndarray:
    """(T,) weight 1 on [start, end], linear to 0 over ``width`` frames on each side."""
    t = np.arange(T, dtype=np.float64)
    up = np.clip((t - (start - width)) / max(1, width), 0, 1)
    down = np.clip(((end + width) - t) / max(1, width), 0, 1)
    return np.minimum(up, down)


def reconstruct(
    tracks: TrackSequence,
    mesh: ObjectMesh,
    hand: HandModel,
    config: ReconstructConfig = ReconstructConfig(),
    sdf: SDFGrid | None = None,
    fits: dict[str, HandFit] | None = None,
) -> Reconstruction:
    """Reconstruct one recording (see the package docstring for the steps).

    Args:
        tracks: the recording.
        mesh: the object mesh (object frame).
        hand: hand model built with ``flat_hand_mean=True`` (``hoisynth.hands.create``).
        sdf: the object's SDF grid (built from ``mesh`` when None).
        fits: side -> the hand fit of these tracks with ``config.fit`` when already made
            (``hoisynth bench reconstruct --fit-cache``); fitted here when None.
    """
    T, fps, flt = tracks.num_frames, tracks.fps, config.filters
    info: dict[str, Any] = {}

    def reject(reason: str, **kw: Any) -> Reconstruction:
        return Reconstruction(tracks.name, kw.pop("sequence", None), False, reason, info=info, **kw)

    for side, h in tracks.hands.items():
        observed = (h.confidence >= config.fit.min_confidence).sum(1) >= flt.min_keypoints
        missing = 1.0 - observed.mean()
        info[f"missing_{side}"] = round(float(missing), 4)
        gap = max((b - a + 1 for a, b in gap_runs(~observed)), default=0) / fps
        info[f"longest_gap_s_{side}"] = round(float(gap), 3)
        if gap > flt.max_gap_s:
            return reject(f"{side} hand: unobserved for {gap:.1f} s in one gap (fewer than "
                          f"{flt.min_keypoints} confident keypoints; max {flt.max_gap_s:g} s)")  # fmt: skip
        if missing > flt.max_missing_fraction:
            return reject(f"{side} hand: {missing:.0%} of frames have fewer than "
                          f"{flt.min_keypoints} confident keypoints (max "
                          f"{flt.max_missing_fraction:.0%})")  # fmt: skip
    if fits is None:
        fits = {s: fit_hand(hand, s, h, config.fit) for s, h in tracks.hands.items()}
    elif set(fits) != set(tracks.hands):
        raise HoisynthError(f"fits are given for {sorted(fits)} but the tracks have "
                            f"{sorted(tracks.hands)}; give one fit per tracked hand")  # fmt: skip
    for s, f in fits.items():
        err = float(np.nanmedian(f.error))
        info[f"fit_error_{s}"] = round(err, 5)
        if err > flt.max_fit_error:
            return reject(f"{s} hand: median fit error {err * 1000:.0f} mm > "
                          f"{flt.max_fit_error * 1000:.0f} mm", fits=fits)  # fmt: skip
    if sdf is None:
        sdf = SDFGrid.from_mesh(mesh, resolution=config.sdf_resolution, dtype=torch.float64)
    wr = {s: f.wrist_rotations for s, f in fits.items()}
    wp = {s: f.joints[:, 0] for s, f in fits.items()}
    rot0 = Rotation.from_rotvec(tracks.object_initial_orient).as_matrix()
    pos0 = np.asarray(tracks.object_initial_transl, np.float64)
    given = tracks.has_object_poses
    if given:
        obj_r = Rotation.from_rotvec(tracks.object_orient).as_matrix()
        obj_p = np.asarray(tracks.object_transl, np.float64).copy()
    else:
        obj_r, obj_p = np.tile(rot0, (T, 1, 1)), np.tile(pos0, (T, 1))
    tc = config.transitions

    # 1. first grasp of any hand on the static (or given) object
    grasps = {
        s: detect_grasp(wp[s], wr[s], _tip_distances(sdf, f.joints, obj_r, obj_p), fps, tc)
        for s, f in fits.items()
    }
    found = {s: g for s, g in grasps.items() if g is not None}
    if not found:
        return reject("no grasp found (no wrist-speed minimum with two fingertips and the thumb "
                      "near the object)", fits=fits)  # fmt: skip
    g0 = min(found.values())
    first = [s for s, g in found.items() if g - g0 <= tc.window_s * fps / 2]
    for s in first:
        found[s] = g0 if len(first) > 1 else found[s]
    alignment = None
    if config.align_enabled:
        poses = {s: (fits[s].global_orient[g0], fits[s].hand_pose[g0], fits[s].transl[g0],
                     fits[s].scale) for s in first}  # fmt: skip
        if config.align_moves == "object":  # the paper: one object offset for all hands
            alignment = align_grasp(hand, sdf, obj_r[g0], obj_p[g0], poses, config.align)
            obj_p = obj_p + alignment.offset
            pos0 = pos0 + alignment.offset
        else:  # each grasping hand moves onto the object on its own
            alignment = merge_alignments({
                s: align_grasp(hand, sdf, obj_r[g0], obj_p[g0], {s: poses[s]}, config.align)
                for s in poses})  # fmt: skip
    # 2. releases of the first graspers; then later grasps (handover) on the carried object
    holds: list[Hold] = []
    low = _lowest_points(mesh)
    rest_bottom = float((low @ rot0.T + pos0)[:, 2].min())

    def on_table(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """(T,) bool: the object at these poses rests on (or, mis-tracked, in) the table."""
        bottom = (np.einsum("tij,vj->tvi", rot, low) + pos[:, None])[..., 2].min(1)
        return bottom - rest_bottom <= config.support_tolerance

    def let_go_in_air(s: str, g: int, r: int) -> bool:
        """Whether hand s, holding from g, lets go at r of an object the table does not hold."""
        if given:
            return not bool(on_table(obj_r[r : r + 1], obj_p[r : r + 1])[0])
        rot, pos = held(s, g, obj_r[g], obj_p[g])
        return not bool(on_table(rot[r : r + 1], pos[r : r + 1])[0])

    def held(s: str, g: int, r0: np.ndarray, p0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The object's poses if hand s held it fixed from frame g (pose r0, p0 there)."""
        palm = fits[s].joints if config.carry == "keypoints" else None
        return _held_trajectory(r0, p0, wr[s], wp[s], g, palm)

    def release(s: str, g: int, other_from: int | None = None,
                receiver: str | None = None) -> int | None:  # fmt: skip
        """Release of hand s grasping at g; ``other_from``: another hand (``receiver``) holds
        it from then (a handover: the object then moves with the receiver)."""
        if given:
            held_r, held_p = obj_r, obj_p
        else:
            held_r, held_p = held(s, g, obj_r[g], obj_p[g])
            if other_from is not None and receiver is not None:
                rr, rp = held(receiver, other_from, held_r[other_from], held_p[other_from])
                held_r, held_p = held_r.copy(), held_p.copy()
                held_r[other_from:], held_p[other_from:] = rr[other_from:], rp[other_from:]
        supported = on_table(held_r, held_p)
        if other_from is not None:
            supported[other_from:] = True
        tips = _tip_distances(sdf, fits[s].joints, held_r, held_p)
        return detect_release(wp[s], tips, g, fps, tc, supported=supported,
                              handover_from=other_from)  # fmt: skip

    holds: list[Hold] = [(s, g0, release(s, g0)) for s in first]
    joints = {s: f.joints for s, f in fits.items()}
    if not given:
        obj_r, obj_p = carry_object(rot0, pos0, T, holds, wr, wp, joints, config.carry)
    for s in fits:
        if s in first:
            continue
        g = detect_grasp(wp[s], wr[s], _tip_distances(sdf, fits[s].joints, obj_r, obj_p), fps,
                         tc, start=g0 + 1)  # fmt: skip
        if g is None:
            continue
        # a handover: a giver still holding when the receiver grasps (or found letting go of
        # it in the air) lets go once its fingertips leave the object the receiver carries
        holds = [(h, a, release(h, a, other_from=g, receiver=s)
                  if b is None or b >= g or let_go_in_air(h, a, b) else b)
                 for h, a, b in holds]  # fmt: skip
        holds.append((s, g, release(s, g)))
        if not given:
            obj_r, obj_p = carry_object(rot0, pos0, T, holds, wr, wp, joints, config.carry)
    # 3. the aligned hand poses, the sequence
    hands: dict[str, HandTrack] = {}
    ramp = max(1, int(round(config.pose_ramp_s * fps)))
    for s, f in fits.items():
        pose, transl = f.hand_pose.copy(), f.transl.copy()
        if alignment is not None and s in alignment.pose_correction:
            hold = next(h for h in holds if h[0] == s)
            w = _ramp(T, hold[1], T - 1 if hold[2] is None else hold[2], ramp)
            pose = pose + w[:, None] * alignment.pose_correction[s][None]
            if config.align_moves == "hands":
                transl = transl - w[:, None] * alignment.offsets[s][None]
            if hand.has_joint_limits(s):
                pose = (
                    hand.clamp_to_limits(torch.as_tensor(pose, dtype=hand.dtype), s)
                    .double()
                    .numpy()
                )
        hands[s] = HandTrack(global_orient=f.global_orient, hand_pose=pose, transl=transl,
                             scale=f.scale)  # fmt: skip
    for s in ("right", "left"):
        hands.setdefault(s, HandTrack.absent(T))
    graspers = sorted({h[0] for h in holds if h[1] == g0})
    labels = {
        "action": tracks.action or "unknown",
        "active_hands": graspers[0] if len(graspers) == 1 else "both",
        "hands_used": "both" if len({h[0] for h in holds}) > 1 else graspers[0],
        "grasp_frame": int(g0),
        "hold_frames": {s: [int(g), int(T - 1 if r is None else r)] for s, g, r in holds},
    }
    seq = HOISequence(
        fps=fps, object_name=tracks.object_name,
        object_vertices=np.asarray(mesh.vertices, np.float32),
        object_faces=np.asarray(mesh.faces, np.int64),
        object_transl=obj_p.astype(np.float32),
        object_orient=Rotation.from_matrix(obj_r).as_rotvec().astype(np.float32),
        hands=hands, hand_model=hand.name,
        texts={"simple": [tracks.text] if tracks.text else [], "detailed": [], "grasp": []},
        labels=labels,
        metadata={"source": "hoisynth.reconstruct", "tracks": tracks.name,
                  "object_poses_given": bool(given),
                  "filled_frames": {s: [list(r) for r in gap_runs(f.filled)]
                                    for s, f in fits.items()}},
    )  # fmt: skip
    # 4. filters on the result
    out = Reconstruction(tracks.name, seq, True, "", fits, holds, alignment, info)
    if alignment is not None:
        info["contact_met"] = bool(alignment.hypotheses_met)
        info["align_offset_mm"] = round(float(np.linalg.norm(alignment.offset)) * 1000, 2)
        if flt.require_contact and not alignment.hypotheses_met:
            return _rejected(out, "contact hypotheses not met at the grasp (fingertip pads on "
                             "the surface, no deep penetration)")  # fmt: skip
    depth = _hold_penetration(seq, hand, sdf, holds)
    info["max_penetration_mm"] = round(depth * 1000, 2)
    if depth > flt.max_penetration:
        return _rejected(out, f"penetration {depth * 1000:.1f} mm while holding > "
                         f"{flt.max_penetration * 1000:.0f} mm")  # fmt: skip
    for s, f in fits.items():
        jerk = np.diff(f.joints[:, 0], n=3, axis=0) * fps**3
        j95 = float(np.percentile(np.linalg.norm(jerk, axis=1), 95)) if T > 3 else 0.0
        info[f"jerk95_{s}"] = round(j95, 2)
        if j95 > flt.max_jerk:
            return _rejected(out, f"{s} wrist jerk {j95:.0f} m/s^3 (95th percentile) > "
                             f"{flt.max_jerk:.0f}")  # fmt: skip
    return out


def _rejected(out: Reconstruction, reason: str) -> Reconstruction:
    out.accepted, out.reason = False, reason
    return out


def _hold_penetration(seq: HOISequence, hand: HandModel, sdf: SDFGrid, holds: list[Hold]) -> float:
    """95th percentile over the held frames (every second one) of the deepest hand-vertex
    penetration (m): one badly tracked frame does not reject a sequence."""
    frames = sorted({t for s, g, r in holds for t in range(g, (seq.num_frames - 1 if r is None
                                                               else r) + 1, 2)})  # fmt: skip
    if not frames:
        return 0.0
    idx = np.asarray(frames)
    outs = seq.hand_outputs(hand, frames=idx, check_model=False)
    rot, pos = seq.object_rotations()[idx], np.asarray(seq.object_transl, np.float64)[idx]
    depth = np.zeros(len(idx))
    for o in outs.values():
        sd = _sdf(sdf, _object_local(o.vertices.detach().double().numpy(), rot, pos))
        depth = np.maximum(depth, np.maximum(-sd, 0).max(1))
    return float(np.percentile(depth, 95))
