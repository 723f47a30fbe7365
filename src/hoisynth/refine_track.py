"""Contact-consistent post-processing: the object moves only when a hand holds it.

A generated motion's object and hands come from separate feature columns, so they disagree:
the object drifts before a hand reaches it, jumps at the join of the two stages, floats beside
a hand, or stays in the air after the hands let go; idle hands sink into the table and two-hand
grasps overlap. :func:`consistent_track` rebuilds the motion so that these are true by
construction (world z-up, table at z = 0):

1. Every hand's own motion is lifted above the table (a smooth per-frame offset, never below
   what each frame needs).
2. *Holds*: a hand holds the object on frames where at least ``hold_vertices`` of its (every
   ``vertex_stride``-th) vertices are within ``contact_threshold`` of it (on the object's signed
   distance grid; with ``exact_contacts``, the mesh's exact distances near the surface); gaps
   up to ``fill_gap_frames`` are filled, runs shorter than ``min_hold_frames`` dropped. When
   one hand lets go in the air and another takes hold within ``bridge_frames``, the first holds
   on until the second has it (a pass).
3. *Object*: static where no hand holds it (at its pose before the first hold: on the table);
   while held, it follows the network's own object motion *relative to the first held frame*
   (so nothing jumps when the hold starts, wherever the raw object was), lifted where it would
   go through the table. When the last hand lets go with the object in the air, or the text
   says it is put down and the hold lasts to the end, the object is lowered to rest on the table
   over the last ``lower_frames`` held frames; after a release it stays where it was put.
4. *Hands*: a holding hand is rigidly attached to the object: its wrist pose relative to the
   object is the one at its first held frame (its own motion relative to the raw object then),
   so the contact it had is kept; fingers keep their own articulation. Over ``blend_frames``
   before a hold and after a release the wrist blends (slerp / lerp, smoothstep weights) from
   its own motion into the attached pose and back.
5. Hands that go through each other (deeper than ``hand_gap``; the other hand's nearest vertex
   and normal, :func:`hoisynth.geometry.penetration.mesh_penetration_depth`) are pushed apart
   along that normal, half each, by smoothed translation offsets; finally every hand that is still
   below the table is lifted (where it holds the object, the object and the other holder with
   it, so the attachment stays rigid).

Everything is done on the once-posed hand vertices (a rigid change of the wrist moves them
rigidly, so the hands are never re-skinned); about 0.1-0.3 s per sequence.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import torch

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.geometry.contact import CONTACT_DISTANCE_M, HOLD_MIN_VERTICES, LIFT_M
from hoisynth.geometry.mesh import ObjectMesh

if TYPE_CHECKING:
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.hands.base import HandModel
    from hoisynth.refine import Support

__all__ = ["TrackConfig", "consistent_track", "hold_runs", "lift_above_table", "separate_hands"]


@dataclass(frozen=True)
class TrackConfig:
    """Settings of :func:`consistent_track` (metres, frames)."""

    contact_threshold: float = CONTACT_DISTANCE_M
    hold_vertices: int = HOLD_MIN_VERTICES
    vertex_stride: int = 2
    min_hold_frames: int = 4
    fill_gap_frames: int = 6
    bridge_frames: int = 20
    lift: float = LIFT_M
    lower_frames: int = 16
    lower_step: float = 0.006
    settle_frames: int = 4
    jump: float = 0.008
    ease_frames: int = 12
    max_accel: float = 0.004
    blend_frames: int = 8
    table_margin: float = 0.0005
    hand_gap: float = 0.001
    hand_passes: int = 8
    hand_stride: int = 1
    sigma: float = 2.0
    pull: bool = True
    pull_reach: float = 0.05
    #: the holds from the mesh's exact distances near the surface (libigl; +0.3 s for its
    #: import on the first sequence) instead of the object's SDF grid alone, which the contact
    #: refinement and the summaries use too (docs/benchmarks.md: the holds' ends move by a
    #: frame or two in half of the sequences, the penetration and contact figures do not)
    exact_contacts: bool = False


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive (start, end) of the True runs of a (T,) bool array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0] - 1, strict=True))


def hold_runs(mask: np.ndarray, fill_gap: int = 6, min_len: int = 4) -> np.ndarray:
    """(T,) bool ``mask`` with gaps of up to ``fill_gap`` frames between runs filled and runs
    shorter than ``min_len`` frames dropped (after filling)."""
    out = np.asarray(mask, bool).copy()
    runs = _runs(out)
    for (_, e0), (s1, _) in zip(runs[:-1], runs[1:], strict=True):
        if s1 - e0 - 1 <= fill_gap:
            out[e0 + 1 : s1] = True
    for s, e in _runs(out):
        if e - s + 1 < min_len:
            out[s : e + 1] = False
    return out


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _cover(need: np.ndarray, sigma: float) -> np.ndarray:
    """A smooth (T,) signal >= ``need`` >= 0: a max filter over the Gaussian's reach,
    smoothed, then never below ``need`` (so no frame is left under-corrected)."""
    from hoisynth.geometry.smoothing import gaussian_smooth

    need = np.asarray(need, np.float64)
    if sigma <= 0 or not need.any():
        return need
    r = int(2 * sigma + 0.5)
    padded = np.concatenate([np.repeat(need[:1], r), need, np.repeat(need[-1:], r)])
    wide = np.lib.stride_tricks.sliding_window_view(padded, 2 * r + 1).max(axis=1)
    return np.maximum(gaussian_smooth(wide, sigma, axis=0), need)


def _despike(trans: np.ndarray, jump: float) -> np.ndarray:
    """(T, 3) positions whose per-frame steps that differ by more than ``jump`` from the median
    of the five steps around them (a jump, such as at the join of two stages) are replaced by
    that median; the track is integrated again from its first frame."""
    v = np.diff(trans, axis=0)
    if len(v) < 3:
        return trans
    pad = np.concatenate([v[:1], v[:1], v, v[-1:], v[-1:]])
    med = np.median(np.lib.stride_tricks.sliding_window_view(pad, 5, axis=0), axis=-1)
    bad = np.linalg.norm(v - med, axis=1) > jump
    if not bad.any():
        return trans
    v = np.where(bad[:, None], med, v)
    return np.concatenate([trans[:1], trans[:1] + np.cumsum(v, axis=0)])


def _ease_in(start: np.ndarray, track: np.ndarray, frames: int, max_accel: float) -> np.ndarray:
    """(n, 3) positions ``track`` (continuing from the still position ``start``) whose per-frame
    step may change by at most ``max_accel`` metres per frame over the first ``frames`` steps,
    then follows the track's own steps: an object that the raw motion has already carried off
    (a jump at the join of two stages) starts moving smoothly instead, and keeps the offset."""
    steps = np.diff(np.concatenate([start[None], track]), axis=0)  # (n, 3)
    out = steps.copy()
    prev = np.zeros(3)
    for k in range(min(frames, len(steps))):
        change = steps[k] - prev
        norm = float(np.linalg.norm(change))
        if norm > max_accel:
            change *= max_accel / norm
        out[k] = prev = prev + change
    return start[None] + np.cumsum(out, axis=0)


def _slerp_rot(r0: np.ndarray, r1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations from ``r0`` toward ``r1`` by weights (T,) in [0, 1]."""
    from hoisynth.geometry.rotations import (
        matrix_to_quaternion,
        quaternion_slerp,
        quaternion_to_matrix,
    )

    q0 = matrix_to_quaternion(torch.as_tensor(r0, dtype=torch.float64))
    q1 = matrix_to_quaternion(torch.as_tensor(r1, dtype=torch.float64))
    q = quaternion_slerp(q0, q1, torch.as_tensor(w, dtype=torch.float64))
    return quaternion_to_matrix(q).numpy()


def _pose_hand(
    hand_model: HandModel,
    track: HandTrack,
    side: str,
    go: np.ndarray,
    pose: np.ndarray,
    transl: np.ndarray,
) -> np.ndarray:
    """(B, V, 3) world vertices of ``track``'s hand posed with these (B, .) parameters."""
    dtype = hand_model.dtype
    p = torch.as_tensor(pose, dtype=dtype)
    if not hand_model.flat_hand_mean:
        p = hand_model.encode_hand_pose(p, side)
    out = hand_model.forward(
        torch.as_tensor(go, dtype=dtype),
        p,
        torch.as_tensor(transl, dtype=dtype),
        betas=torch.as_tensor(track.betas, dtype=dtype) if track.betas.size else None,
        scale=float(track.scale),
        side=side,
    )
    return out.vertices.detach().double().numpy()


def _near_distances(
    mesh: ObjectMesh, sdf: SDFGrid, points: np.ndarray, threshold: float, exact: bool = False
) -> np.ndarray:
    """(N,) signed distances of (N, 3) object-frame points as far as they decide "within
    ``threshold``": the grid's (:meth:`~hoisynth.geometry.sdf_grid.SDFGrid.query_in_box`, +inf
    outside its box, which lies farther than any threshold from a padded grid's mesh), and with
    ``exact`` the mesh's own where they may be within ``threshold`` of the surface (the
    trilinear grid of the 1-Lipschitz signed distance errs by at most sqrt(3) x its spacing, as
    in the evaluation's contact test, :meth:`hoisynth.eval.physical.PreparedObject.
    signed_distance_near`, without building the evaluation's voxel lattice)."""
    pts = torch.as_tensor(points, dtype=torch.float32)
    grid = sdf.bounds
    lo, hi = np.asarray(mesh.bounds, np.float64)
    with torch.no_grad():
        if min((lo - grid[0]).min(), (grid[1] - hi).min()) >= threshold:
            d = sdf.query_in_box(pts).double().numpy()
        else:  # a box too tight to tell: every point interpolated
            d = sdf.query(pts).double().numpy()
    if exact:
        near = d <= threshold + np.sqrt(3.0) * float(sdf.spacing) + 1e-4
        if near.any():
            d[near] = mesh.signed_distance(points[near])
    return d


def _lowest(mesh_v: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(T,) z of the lowest object vertex for object poses (T, 3, 3), (T, 3)."""
    return (rot[:, 2, :] @ mesh_v.T).min(axis=1) + trans[:, 2]


def consistent_track(
    seq: HOISequence,
    mesh: ObjectMesh,
    hand_model: HandModel,
    grasp_frame: int = 0,
    text: str | None = None,
    sdf: SDFGrid | None = None,
    config: TrackConfig | None = None,
    support: Support | None = None,
    vertices: dict[str, torch.Tensor] | None = None,
) -> HOISequence:
    """A copy of ``seq`` whose object moves only with the hands that hold it (see the module
    docstring); ``metadata["contact_track"]`` records the holds found. ``support``: the height
    of what the object rests on under each position (a scene's shelf board; None: the table),
    which a put-down object is lowered onto instead of the table. ``vertices``: side -> (T, V,
    3) posed world vertices of ``seq``'s hands when the caller has them (the contact
    refinement's, :func:`hoisynth.refine.refine_contacts` ``posed=``); the others are posed
    here."""
    from hoisynth.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
    from hoisynth.refine import support_heights
    from hoisynth.text.prompt import parse_prompt, says_put_down

    cfg = config or TrackConfig()
    sides = seq.present_sides
    t_n = seq.num_frames
    if not sides or t_n < 3:
        return seq
    if sdf is None:
        from hoisynth.refine import object_sdf

        sdf = object_sdf(mesh)
    put_down = bool(text) and says_put_down(text, parse_prompt(text).action)
    given = {s: v for s, v in (vertices or {}).items() if s in sides}
    if len(given) < len(sides):
        with torch.inference_mode():
            outputs = seq.hand_outputs(hand_model)
        given = {s: given.get(s, outputs[s].vertices) for s in sides}
    stride = max(int(cfg.vertex_stride), 1)
    full_verts = {s: torch.as_tensor(given[s]).detach().double().numpy() for s in sides}
    verts = {s: full_verts[s][:, ::stride].copy() for s in sides}
    wrist0 = {}
    rot_own, pos_own = {}, {}
    for s in sides:
        track = seq.hands[s]
        betas = (
            torch.as_tensor(track.betas, dtype=hand_model.dtype)[None] if track.betas.size else None
        )
        j0 = hand_model.rest_joints(s, betas)
        wrist0[s] = np.asarray(j0.reshape(-1, 3)[0].detach().double().numpy())
        rot_own[s] = axis_angle_to_matrix(
            torch.as_tensor(track.global_orient, dtype=torch.float64)
        ).numpy()
        pos_own[s] = np.asarray(track.transl, np.float64) + wrist0[s]

    # 1. own motions above the table
    for s in sides:
        need = np.maximum(cfg.table_margin - full_verts[s][..., 2].min(axis=1), 0.0)
        lift = _cover(need, cfg.sigma)
        pos_own[s][:, 2] += lift
        verts[s][..., 2] += lift[:, None]
        full_verts[s][..., 2] += lift[:, None]

    # 2. holds against the network's object
    rot_o = seq.object_rotations()
    t_o = np.asarray(seq.object_transl, np.float64)
    mesh_v = np.asarray(mesh.vertices, np.float64)
    holds, counts = {}, {}
    for s in sides:
        local = np.matmul(verts[s] - t_o[:, None], rot_o)  # R^T (v - t), row vectors
        d = _near_distances(
            mesh, sdf, local.reshape(-1, 3), cfg.contact_threshold, cfg.exact_contacts
        )
        d = d.reshape(local.shape[:2])
        counts[s] = (d <= cfg.contact_threshold).sum(axis=1)
        holds[s] = hold_runs(
            counts[s] >= cfg.hold_vertices, cfg.fill_gap_frames, cfg.min_hold_frames
        )
    # A hand that lets go in the air holds on until the other one has taken over.
    if len(sides) == 2:
        lowest_raw = _lowest(mesh_v, rot_o, t_o)
        for s, o in (("right", "left"), ("left", "right")):
            for _, e in _runs(holds[s]):
                if e >= t_n - 1 or holds[o][e + 1] or lowest_raw[e] <= cfg.lift:
                    continue
                later = np.nonzero(holds[o][e + 1 : e + 1 + cfg.bridge_frames])[0]
                if later.size:
                    holds[s][e + 1 : e + 1 + later[0] + 2] = True
    carry = np.any(np.stack([holds[s] for s in sides]), axis=0)
    t_d = _despike(t_o, cfg.jump)  # the raw object's motion without its jumps

    def build_object(extra: np.ndarray, lower: bool = True) -> tuple[np.ndarray, np.ndarray]:
        rot_n, t_new = rot_o.copy(), t_o.copy()
        cur_r, cur_t = rot_o[0].copy(), t_o[0].copy()
        cur_t[2] = max(cur_t[2], cur_t[2] - _lowest(mesh_v, cur_r[None], cur_t[None])[0])
        done = 0
        runs = _runs(carry)
        for k, (a, b) in enumerate(runs):
            rot_n[done:a], t_new[done:a] = cur_r, cur_t
            dr = rot_o[a : b + 1] @ rot_o[a].T
            dt = t_d[a : b + 1] - dr @ t_d[a]
            rot_n[a : b + 1] = dr @ cur_r
            t_new[a : b + 1] = dr @ cur_t + dt
            seg = slice(a, b + 1)
            t_new[seg] = _ease_in(cur_t, t_new[seg], cfg.ease_frames, cfg.max_accel)
            t_new[seg, 2] += np.maximum(-_lowest(mesh_v, rot_n[seg], t_new[seg]), 0.0)
            last = k == len(runs) - 1
            high = _lowest(mesh_v, rot_n[b : b + 1], t_new[b : b + 1])[0]
            high -= support_heights(support, t_new[b])[0]
            if lower and high > cfg.lift and (b < t_n - 1 or (last and put_down)):
                stop = b
                if b >= t_n - 1:  # held to the end: it comes to rest a few frames before
                    stop = max(a, b - cfg.settle_frames)
                    rot_n[stop + 1 : b + 1], t_new[stop + 1 : b + 1] = rot_n[stop], t_new[stop]
                    high = _lowest(mesh_v, rot_n[stop : stop + 1], t_new[stop : stop + 1])[0]
                    high -= support_heights(support, t_new[stop])[0]
                n_req = int(np.ceil(high / cfg.lower_step))
                n = int(np.clip(n_req, cfg.lower_frames, stop - a + 1))
                ramp = _smoothstep((np.arange(a, b + 1) - (stop - n + 1) + 1) / n)
                t_new[seg, 2] -= high * ramp
                t_new[seg, 2] += np.maximum(-_lowest(mesh_v, rot_n[seg], t_new[seg]), 0.0)
            t_new[seg, 2] += extra[seg]
            cur_r, cur_t = rot_n[b].copy(), t_new[b].copy()
            done = b + 1
        rot_n[done:], t_new[done:] = cur_r, cur_t
        return rot_n, t_new

    def attach(rot_n: np.ndarray, t_new: np.ndarray) -> dict[str, tuple]:
        """side -> (R (T,3,3), p (T,3), weight (T,), anchor (T,)) of the wrist after attachment:
        over a hold the hand keeps its wrist pose relative to the object and its fingers of
        the anchor frame (its best contact in the first half of the hold)."""
        out = {}
        for s in sides:
            r_fin, p_fin = rot_own[s].copy(), pos_own[s].copy()
            weight = np.zeros(t_n)
            anchor = np.arange(t_n)
            best = np.zeros(t_n) - 1.0
            for a, b in _runs(holds[s]):
                lo, hi = max(a - cfg.blend_frames, 0), min(b + cfg.blend_frames, t_n - 1)
                idx = np.arange(lo, hi + 1)
                w = np.ones(len(idx))
                nb = max(cfg.blend_frames, 1)
                w[idx < a] = _smoothstep((idx[idx < a] - (a - nb - 1)) / (nb + 1))
                w[idx > b] = _smoothstep(((b + nb + 1) - idx[idx > b]) / (nb + 1))
                k = a + int(np.argmax(counts[s][a : a + max((b - a) // 2, 1) + 1]))
                # wrist relative to the raw object at the anchor frame
                rel_r = rot_o[k].T @ rot_own[s][k]
                rel_p = rot_o[k].T @ (pos_own[s][k] - t_o[k])
                # A hand that held the raw object in the air would go through the table when
                # it takes the object where it really is: it takes it higher up instead.
                r_a = rot_n[a] @ rel_r
                p_a = rot_n[a] @ rel_p + t_new[a]
                v_a = (full_verts[s][k] - pos_own[s][k]) @ rot_own[s][k] @ r_a.T + p_a
                up = max(cfg.table_margin - float(v_a[:, 2].min()), 0.0)
                rel_p = rel_p + rot_n[a].T @ np.array([0.0, 0.0, up])
                att_r = rot_n[idx] @ rel_r
                att_p = np.einsum("tij,j->ti", rot_n[idx], rel_p) + t_new[idx]
                take = w > best[idx]
                ti = idx[take]
                r_fin[ti] = _slerp_rot(rot_own[s][ti], att_r[take], w[take])
                p_fin[ti] = (1 - w[take, None]) * pos_own[s][ti] + w[take, None] * att_p[take]
                weight[ti], best[ti], anchor[ti] = w[take], w[take], k
            out[s] = (r_fin, p_fin, weight, anchor)
        return out

    def hand_vertices(
        s: str,
        r_fin: np.ndarray,
        p_fin: np.ndarray,
        weight: np.ndarray,
        anchor: np.ndarray,
        exact: bool = False,
    ) -> np.ndarray:
        """(T, V, 3) world vertices of hand ``s`` with wrists (``r_fin``, ``p_fin``): held
        frames move the anchor frame's hand rigidly, blending frames are posed again
        (``exact``; else approximated by their own frame's fingers), the rest move their own."""
        src = np.where(weight >= 1.0, anchor, np.arange(t_n))
        v = moved_from(s, src, r_fin, p_fin)
        blend = np.nonzero((weight > 0) & (weight < 1))[0]
        if exact and blend.size:
            track = seq.hands[s]
            w = weight[blend, None]
            pose = (1 - w) * track.hand_pose[blend] + w * track.hand_pose[anchor[blend]]
            go = matrix_to_axis_angle(torch.as_tensor(r_fin[blend], dtype=torch.float64))
            with torch.inference_mode():
                outp = _pose_hand(hand_model, track, s, go.numpy(), pose, p_fin[blend] - wrist0[s])
            v[blend] = outp
        return v

    def lowest_z(
        s: str, r_fin: np.ndarray, p_fin: np.ndarray, weight: np.ndarray, anchor: np.ndarray
    ) -> np.ndarray:
        """(T,) lowest vertex height of :func:`hand_vertices` (not exact on blend frames),
        computing the z row only."""
        src = np.where(weight >= 1.0, anchor, np.arange(t_n))
        rel_z = np.einsum("tj,tkj->tk", r_fin[:, 2, :], rot_own[s][src])  # row 2 of R R_own^T
        base = full_verts[s][src] - pos_own[s][src][:, None]
        return np.einsum("tvj,tj->tv", base, rel_z).min(axis=1) + p_fin[:, 2]

    def moved_from(s: str, src: np.ndarray, r_fin: np.ndarray, p_fin: np.ndarray) -> np.ndarray:
        rel = np.matmul(r_fin, np.swapaxes(rot_own[s][src], 1, 2))
        base = full_verts[s][src] - pos_own[s][src][:, None]
        return np.matmul(base, np.swapaxes(rel, 1, 2)) + p_fin[:, None]

    # 3-4. object and attached hands; a hold too short to lower the object at ``lower_step``
    # per frame lasts longer; where a holder would go below the table, the object and its
    # holders go up together.
    extra = np.zeros(t_n)
    rot_n, t_new = build_object(extra, lower=False)
    for k, (a, b) in enumerate(runs := _runs(carry)):
        high = _lowest(mesh_v, rot_n[b : b + 1], t_new[b : b + 1])[0]
        high -= support_heights(support, t_new[b])[0]
        if high <= cfg.lift or (b >= t_n - 1 and not (k == len(runs) - 1 and put_down)):
            continue
        short = int(np.ceil(high / cfg.lower_step)) - (b - a + 1)
        if short > 0 and b < t_n - 1:
            for s in sides:
                if holds[s][b]:
                    holds[s][b + 1 : b + 1 + short] = True
    carry = np.any(np.stack([holds[s] for s in sides]), axis=0)
    rot_n, t_new = build_object(extra)
    wrists = attach(rot_n, t_new)
    need = np.zeros(t_n)
    for s in sides:
        z = lowest_z(s, *wrists[s])
        need = np.maximum(need, np.where(holds[s], np.maximum(cfg.table_margin - z, 0.0), 0.0))
    if need.any():
        extra = np.where(carry, _cover(need, cfg.sigma), 0.0)
        rot_n, t_new = build_object(extra)
        wrists = attach(rot_n, t_new)

    pos = {s: wrists[s][1].copy() for s in sides}
    # finally every hand above the table (holders with the object stay rigid: lift the object
    # and the other holder too)
    group = np.zeros(t_n)
    single = {}
    for s in sides:
        z = lowest_z(s, wrists[s][0], pos[s], *wrists[s][2:])
        need = np.maximum(cfg.table_margin - z, 0.0)
        single[s] = np.where(holds[s], 0.0, need)
        group = np.maximum(group, np.where(holds[s], need, 0.0))
    if group.any():
        group = np.where(carry, _cover(group, cfg.sigma), 0.0)
        t_new = t_new.copy()
        t_new[:, 2] += group
        # after the last carried frame the object stays where it was left
        runs = _runs(carry)
        for (_, b), nxt in zip(runs, [r[0] for r in runs[1:]] + [t_n], strict=True):
            t_new[b + 1 : nxt, 2] = t_new[b, 2]
    for s in sides:
        lift = _cover(single[s], cfg.sigma)
        pos[s][:, 2] += lift + np.where(holds[s], group, 0.0)

    hands = dict(seq.hands)
    for s in sides:
        track = seq.hands[s]
        go = matrix_to_axis_angle(torch.as_tensor(wrists[s][0], dtype=torch.float64)).numpy()
        w, anchor = wrists[s][2][:, None], wrists[s][3]
        pose = (1 - w) * track.hand_pose + w * track.hand_pose[anchor]
        hands[s] = HandTrack(
            go.astype(np.float32),
            pose.astype(np.float32),
            (pos[s] - wrist0[s]).astype(np.float32),
            track.betas,
            track.scale,
            track.present,
        )
    orient = matrix_to_axis_angle(torch.as_tensor(rot_n, dtype=torch.float64)).numpy()
    meta = dict(seq.metadata)
    meta["contact_track"] = {
        "holds": {s: [[int(a), int(b)] for a, b in _runs(holds[s])] for s in sides},
        "put_down": put_down,
    }
    out = replace(
        seq,
        object_transl=t_new.astype(np.float32),
        object_orient=orient.astype(np.float32),
        hands=hands,
        metadata=meta,
    )
    # final world vertices of the hands (a rigid change of each wrist)
    final = {s: hand_vertices(s, wrists[s][0], pos[s], *wrists[s][2:], exact=True) for s in sides}
    if cfg.pull:
        # A hand attached where the raw grasp was impossible (e.g. fingers under an object that
        # is really on the table) holds it a little higher: where the object then needs a hand
        # and none touches it, the nearest one is pulled onto it (and none is left inside it).
        from hoisynth.refine import RefineConfig, refine_contacts

        pull_cfg = RefineConfig(settle_after_release=False, reach=cfg.pull_reach)
        before = {s: np.asarray(out.hands[s].transl, np.float64) for s in sides}
        given = {s: torch.as_tensor(final[s], dtype=torch.float32) for s in sides}
        out = refine_contacts(
            out, mesh, hand_model, int(grasp_frame), pull_cfg, sdf=sdf, vertices=given,
            support=support,
        )  # fmt: skip
        for s in sides:
            shift = np.asarray(out.hands[s].transl, np.float64) - before[s]
            final[s] = final[s] + shift[:, None]
    grip = {s: np.where(wrists[s][2] >= 1.0, counts[s][wrists[s][3]], 0.0) for s in sides}
    out = separate_hands(out, hand_model, cfg, vertices=final, grip=grip)
    out = lift_above_table(out, hand_model, cfg.table_margin, cfg.sigma, vertices=final)
    return out


def _posed(seq: HOISequence, hand_model: HandModel) -> dict[str, np.ndarray]:
    with torch.inference_mode():
        outputs = seq.hand_outputs(hand_model)
    return {s: o.vertices.detach().double().numpy() for s, o in outputs.items()}


def lift_above_table(
    seq: HOISequence,
    hand_model: HandModel,
    margin: float = 0.0005,
    sigma: float = 2.0,
    vertices: dict[str, np.ndarray] | None = None,
) -> HOISequence:
    """A copy of ``seq`` with every present hand lifted (a smooth translation offset, never
    less than a frame needs) so that no vertex is lower than ``margin`` above the table.
    ``vertices``: side -> (T, V, 3) posed world vertices of the hands when the caller has
    them (updated in place)."""
    verts = _posed(seq, hand_model) if vertices is None else vertices
    hands = dict(seq.hands)
    for s in seq.present_sides:
        need = np.maximum(margin - verts[s][..., 2].min(axis=1), 0.0)
        if not need.any():
            continue
        lift = _cover(need, sigma)
        track = seq.hands[s]
        transl = np.asarray(track.transl, np.float64).copy()
        transl[:, 2] += lift
        verts[s] = verts[s] + np.stack([0 * lift, 0 * lift, lift], axis=1)[:, None]
        hands[s] = replace(track, transl=transl.astype(np.float32))
    return replace(seq, hands=hands)


def separate_hands(
    seq: HOISequence,
    hand_model: HandModel,
    config: TrackConfig | None = None,
    vertices: dict[str, np.ndarray] | None = None,
    grip: dict[str, np.ndarray] | None = None,
) -> HOISequence:
    """A copy of ``seq`` whose two hands do not go through each other deeper than
    ``hand_gap``: on each frame where one does, both are moved apart (half each) along the
    mean normal of the other hand at the penetrating vertices
    (:func:`hoisynth.geometry.penetration.mesh_penetration_depth`), by smooth translation offsets,
    re-measured for ``hand_passes`` passes (the other hand's vertices, every
    ``hand_stride``-th of the moved one). ``vertices``: side -> (T, V, 3) posed world vertices
    when the caller has them (updated in place). ``grip``: side -> (T,) how firmly each hand
    holds the object (contact vertices; 0: not holding): on a frame where one grips more, the
    other one moves away all the way, so the object keeps a hand."""
    from hoisynth.geometry.penetration import mesh_penetration_depth, vertex_normals
    from hoisynth.geometry.smoothing import gaussian_smooth

    cfg = config or TrackConfig()
    if seq.present_sides != ["right", "left"]:
        return seq
    t_n = seq.num_frames
    stride = max(int(cfg.hand_stride), 1)
    full = _posed(seq, hand_model) if vertices is None else vertices
    faces = {s: hand_model.faces(s).numpy() for s in ("right", "left")}
    off = np.zeros((t_n, 3))  # the right hand moves by share * off, the left by (share - 1) * off
    share = np.full(t_n, 0.5)
    if grip is not None:
        g_r, g_l = np.asarray(grip["right"], float), np.asarray(grip["left"], float)
        share = np.where(g_r > g_l, 0.0, np.where(g_l > g_r, 1.0, 0.5))
    check = np.ones(t_n, bool)
    # Translations leave the normals as they are: one computation on the frames that may touch.
    lo = {s: full[s].min(axis=1) for s in ("right", "left")}
    hi = {s: full[s].max(axis=1) for s in ("right", "left")}
    margin = 0.03  # the offsets stay far below this
    touch = np.all(
        (lo["right"] <= hi["left"] + margin) & (hi["right"] >= lo["left"] - margin), axis=1
    )
    normals = {s: np.zeros_like(full[s]) for s in ("right", "left")}
    if touch.any():
        for s in ("right", "left"):
            normals[s][touch] = vertex_normals(full[s][touch], faces[s])
    reach = int(3 * cfg.sigma + 1)
    for _ in range(int(cfg.hand_passes)):
        o_r, o_l = share[:, None] * off, (share[:, None] - 1.0) * off
        box = np.all(
            (lo["right"] + o_r <= hi["left"] + o_l) & (hi["right"] + o_r >= lo["left"] + o_l),
            axis=1,
        )
        idx = np.nonzero(box & check & touch)[0]
        if idx.size == 0:
            break
        r = full["right"][idx] + o_r[idx, None]
        le = full["left"][idx] + o_l[idx, None]
        push = np.zeros((t_n, 3))
        n_l, n_r = normals["left"][idx], normals["right"][idx]
        d1, _, _, out1 = mesh_penetration_depth(r[:, ::stride], le, n_l, directions=True)
        d2, _, _, out2 = mesh_penetration_depth(le[:, ::stride], r, n_r, directions=True)
        for j, f in enumerate(idx):
            if d1[j] >= d2[j] and d1[j] > cfg.hand_gap:  # right inside left: out along n_l
                push[f] = out1[j] * (d1[j] + cfg.hand_gap)
            elif d2[j] > cfg.hand_gap:  # left inside right
                push[f] = -out2[j] * (d2[j] + cfg.hand_gap)
        mag = np.linalg.norm(push, axis=1)
        if not mag.any():
            break
        check = np.zeros(t_n, bool)
        for f in np.nonzero(mag > 0)[0]:  # the next pass re-measures only near corrections
            check[max(f - reach, 0) : f + reach + 1] = True
        direction = np.where(mag[:, None] > 0, push / np.maximum(mag, 1e-12)[:, None], 0.0)
        direction = gaussian_smooth(direction, cfg.sigma, axis=0)
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        direction = np.where(norm > 1e-9, direction / np.maximum(norm, 1e-12), 0.0)
        off += direction * _cover(mag, cfg.sigma)[:, None]
    if not off.any():
        return seq
    hands = dict(seq.hands)
    for s, part in (("right", share), ("left", share - 1.0)):
        track = seq.hands[s]
        shift = part[:, None] * off
        transl = np.asarray(track.transl, np.float64) + shift
        full[s] = full[s] + shift[:, None]
        hands[s] = replace(track, transl=transl.astype(np.float32))
    return replace(seq, hands=hands)
