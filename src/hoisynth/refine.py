"""Contact refinement: a light, switchable clean-up of generated motions' hand placement.

A small generative model gets the hand *roughly* right: a few millimetres inside the object, or
hovering a few millimetres off it while the object flies. :func:`refine_contacts` moves each
hand's translation (never its pose or the object) by a smooth per-frame offset so that

- no hand vertex is deeper than ``max_depth`` inside the object (pushed out along the signed
  distance gradient at the deepest vertex), and
- on every frame after the grasp where the object is off the table or moving, the hand
  nearest to the object touches it (pulled in along the gradient at its closest vertex, to
  ``contact_gap`` from the surface) when it is within ``reach`` of it, or every one of the
  ``holders`` does (the pipeline passes both hands when the text names both); a hand further
  away is left alone, as the motion is then not a grasp that a nudge could fix.

Finally, after the last frame a hand touches the object, the object stays where it was let go,
and if that was in the air the hands that held it carry it down to the table first (a small
model sometimes lets go while the object still drifts or hovers).

Offsets are found in the object's frame on the object's signed-distance grid, rotated to the
world, Gaussian-smoothed over time (``sigma`` frames) and applied in a few passes (smoothing
spreads an isolated correction, so each pass re-measures), then one unsmoothed pass puts the
small remaining corrections exactly in place. Pure translations move every vertex by the same
vector, so the hands are posed once and each pass costs one grid query per hand.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import torch

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.geometry.contact import (
    CONTACT_DISTANCE_M,
    HOLD_MIN_VERTICES,
    LIFT_M,
    NEEDS_HAND_SPEED_M_S,
)
from hoisynth.geometry.mesh import ObjectMesh

if TYPE_CHECKING:
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.hands.base import HandModel

#: ``support(positions (T, 3)) -> (T,)``: the height of the surface under the object's base
#: centre at each position (a scene's shelf board, box top or the table); None: the table, z = 0.
Support = Callable[[np.ndarray], np.ndarray]


def support_heights(support: Support | None, positions: np.ndarray) -> np.ndarray:
    """(T,) heights of what the object rests on at positions (T, 3) (zeros without ``support``)."""
    p = np.asarray(positions, np.float64).reshape(-1, 3)
    if support is None:
        return np.zeros(len(p))
    return np.asarray(support(p), np.float64).reshape(len(p))


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine_contacts` (metres, frames).

    Attributes:
        max_depth: deepest allowed penetration of any hand vertex.
        contact_gap: distance to the surface a pulled-in hand's ``contact_vertices``-th
            closest vertex is brought to.
        contact_threshold: a hand touches the object when ``contact_vertices`` of its vertices
            are within this distance (the contact test of the evaluation).
        reach: only hands within this distance are pulled in.
        lift, speed, angular_speed_deg: the object needs a hand on frames where it is
            higher than ``lift`` above the table or moves faster (:func:`unsupported_frames`).
        sigma: Gaussian smoothing of the offsets over time (frames).
        passes: measure-correct-smooth passes (then one unsmoothed pass).
        settle_after_release: after the last frame a hand touches the object, keep the object
            where it was let go (it does not move by itself); let go in the air, it is carried
            down to the table by the hands that held it (``carry_speed`` m/s), which then return
            to their own motion over ``blend_frames`` frames.
        grid_resolution: cells along the longest side of the object's SDF grid.
        vertex_stride: use every n-th hand vertex, for speed (the contact count is asked of the
            subsample, so the whole mesh has at least as many touching vertices).
    """

    max_depth: float = 0.002
    contact_gap: float = 0.003
    contact_threshold: float = CONTACT_DISTANCE_M
    contact_vertices: int = HOLD_MIN_VERTICES
    reach: float = 0.05
    lift: float = LIFT_M
    speed: float = NEEDS_HAND_SPEED_M_S
    angular_speed_deg: float = 30.0
    sigma: float = 1.5
    passes: int = 3
    settle_after_release: bool = True
    carry_speed: float = 0.08
    blend_frames: int = 8
    grid_resolution: int = 40
    vertex_stride: int = 2


def unsupported_frames(
    seq: HOISequence,
    lift: float = LIFT_M,
    speed: float = NEEDS_HAND_SPEED_M_S,
    angular_speed_deg: float = 30.0,
    support: Support | None = None,
) -> np.ndarray:
    """(T,) bool: frames on which the object needs a hand: it is off the table (its lowest
    vertex more than ``lift`` above z = 0, or above ``support``'s surface under it) or moving
    (faster than ``speed`` m/s or ``angular_speed_deg`` deg/s, central differences). An object
    resting on the table (or a shelf), wherever it was put down, needs no hand."""
    from hoisynth.geometry.rotations import geodesic_angle

    rot = seq.object_rotations()
    trans = np.asarray(seq.object_transl, np.float64)
    verts = np.asarray(seq.object_vertices, np.float64)
    lowest = (verts @ rot[:, 2, :].T).min(axis=0) + trans[:, 2]  # z of R_t v, per frame
    need = lowest - support_heights(support, trans) > lift
    if seq.num_frames >= 3:
        vel = np.gradient(trans, axis=0) * seq.fps
        r = torch.as_tensor(rot, dtype=torch.float64)
        ang = np.zeros(seq.num_frames)
        step = geodesic_angle(r[:-1], r[1:]).numpy() * seq.fps  # rad/s between frames
        ang[1:] = np.maximum(ang[1:], step)
        ang[:-1] = np.maximum(ang[:-1], step)
        need |= np.linalg.norm(vel, axis=1) > speed
        need |= ang > np.deg2rad(angular_speed_deg)
    return need


def object_sdf(mesh: ObjectMesh, config: RefineConfig | None = None) -> SDFGrid:
    """The signed-distance grid :func:`refine_contacts` works on (padding covers ``reach``);
    build it once per object and pass it to every sequence of that object."""
    from hoisynth.data.builtin_meshes import shipped_sdf
    from hoisynth.geometry.sdf_grid import SDFGrid

    cfg = config or RefineConfig()
    shipped = shipped_sdf(mesh, cfg.grid_resolution, grid_padding(cfg))  # built-in objects
    if shipped is not None:
        return shipped
    return SDFGrid.from_mesh(mesh, resolution=cfg.grid_resolution, padding=grid_padding(cfg))


def grid_padding(config: RefineConfig) -> float:
    """Margin (metres) of the refinement's SDF grid around the object: it covers ``reach``."""
    return config.reach + 0.01


def refine_contacts(
    seq: HOISequence,
    mesh: ObjectMesh,
    hand_model: HandModel,
    grasp_frame: int = 0,
    config: RefineConfig | None = None,
    sdf: SDFGrid | None = None,
    holders: tuple[str, ...] | None = None,
    vertices: dict[str, torch.Tensor] | None = None,
    support: Support | None = None,
    posed: dict[str, torch.Tensor] | None = None,
) -> HOISequence:
    """A copy of ``seq`` with hand translations refined (see the module docstring).

    Args:
        seq: the motion; its object is ``mesh`` (object frame = the mesh's coordinates).
        mesh: the object mesh.
        hand_model: the hand model of ``seq``.
        grasp_frame: contact is only enforced from this frame on.
        config: thresholds and smoothing.
        sdf: a prebuilt signed-distance grid of ``mesh`` (padding >= ``reach``), else built here.
        holders: the hands that hold the object (e.g. both, when the text says so): each of them
            within ``reach`` is pulled onto it where it needs support. None: the nearest hand,
            where no hand touches.
        vertices: side -> (T, V, 3) posed world vertices of ``seq``'s hands, when the caller
            has them (else the hands are posed here).
        support: the height of what the object rests on (a scene's shelf; None: the table),
            for "needs a hand" and where a released object comes down to.
        posed: a dict filled with side -> (T, V, 3) float32 world vertices of the returned
            sequence's hands (the posed vertices moved by the offsets: the next step need not
            pose them again); a hand that the release step re-posed is left out.
    """
    from hoisynth.geometry.smoothing import gaussian_smooth

    cfg = config or RefineConfig()
    sides = seq.present_sides
    if not sides:
        return seq
    if sdf is None:
        sdf = object_sdf(mesh, cfg)
    rot = seq.object_rotations()  # (T, 3, 3) object -> world
    trans_t, rot_t = _object_pose(seq, rot)
    moved = unsupported_frames(seq, cfg.lift, cfg.speed, cfg.angular_speed_deg, support)
    moved[: max(int(grasp_frame), 0)] = False
    offsets = {s: np.zeros((seq.num_frames, 3)) for s in sides}
    # One forward pass: a change of translation moves every vertex by the same vector.
    if vertices is None:
        outputs = seq.hand_outputs(hand_model)
        vertices = {s: outputs[s].vertices.detach() for s in sides}
    stride = max(int(cfg.vertex_stride), 1)
    base = {s: torch.as_tensor(vertices[s])[:, ::stride].float().contiguous() for s in sides}
    # Ask the subsample for the full count: then the whole mesh surely has it.
    needed = max(int(cfg.contact_vertices), 1)
    distances = _distances(sdf, mesh, cfg.reach)
    passes = max(int(cfg.passes), 1)
    for k_pass in range(passes + 1):
        # The last pass is not smoothed: it puts the remaining corrections exactly in place
        # (small, as the smoothed passes did most of the work).
        smooth = cfg.sigma > 0 and k_pass < passes
        step = {s: np.zeros((seq.num_frames, 3)) for s in sides}
        closest = {}
        for side in sides:
            verts = _shifted(base[side], offsets[side])  # (T, V, 3) world
            pts = _object_frame(verts, trans_t, rot_t)
            dist = distances(pts)  # (T, V)
            t_idx = np.arange(seq.num_frames)
            deep = dist.argmin(axis=1)  # the deepest (or closest) vertex of each frame
            dmin = dist[t_idx, deep]
            # "Touching" means a patch, not one vertex: the k-th closest vertex's distance.
            k = min(needed, dist.shape[1]) - 1
            dk = np.partition(np.abs(dist), k, axis=1)[:, k]
            normal = sdf.gradient(pts[t_idx, deep]).detach().double().numpy()  # (T, 3)
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
            push = np.where(dmin < -cfg.max_depth, -dmin - cfg.max_depth * 0.5, 0.0)
            step[side] += np.einsum("tij,tj->ti", rot, normal * push[:, None])
            closest[side] = (dmin, dk, np.einsum("tij,tj->ti", rot, normal))
        # Pull the nearest hand in on moved frames where no hand touches (or every holder that
        # does not touch).
        near = np.stack([closest[s][1] for s in sides])  # (H, T) k-th closest distances
        nearest = near.argmin(axis=0)
        gap = near[nearest, np.arange(seq.num_frames)]
        pull = moved & (gap > cfg.contact_threshold) & (gap < cfg.reach)
        for h, side in enumerate(sides):
            dmin, dk, normal_w = closest[side]
            if holders:
                reachable = (dk > cfg.contact_threshold) & (dk < cfg.reach)
                sel = moved & reachable & (side in holders)
            else:
                sel = pull & (nearest == h)
            # Bring the k-th vertex to ``contact_gap`` without sinking the closest one.
            amount = np.minimum(dk - cfg.contact_gap, dmin + cfg.max_depth * 0.5)
            step[side] -= normal_w * np.where(sel, np.maximum(amount, 0.0), 0.0)[:, None]
        changed = False
        for side in sides:
            if np.abs(step[side]).max() > 1e-5:
                changed = True
            offsets[side] = offsets[side] + step[side]
            if smooth:
                offsets[side] = gaussian_smooth(offsets[side], cfg.sigma, axis=0)
        if not changed:
            break
    out = _with_offsets(seq, offsets)
    shifted = out
    if cfg.settle_after_release:
        verts = {s: _shifted(base[s], offsets[s]) for s in sides}
        out = _settle_after_release(out, verts, distances, int(grasp_frame), cfg, needed, support)
    if posed is not None:
        for s in sides:
            if out.hands[s] is shifted.hands[s]:  # only translated: the same vertices, moved
                posed[s] = _shifted(torch.as_tensor(vertices[s]).float(), offsets[s])
    return out


def _distances(
    sdf: SDFGrid, mesh: ObjectMesh, reach: float
) -> Callable[[torch.Tensor], np.ndarray]:
    """``points (..., 3) -> (...,)`` float64 signed distances on ``sdf``, where only those
    nearer than ``reach`` matter: when the grid's box extends at least ``reach`` beyond the
    mesh (the refinement's own grid has ``grid_padding``), points outside it are farther than
    that from the surface and get +inf without being interpolated
    (:meth:`~hoisynth.geometry.sdf_grid.SDFGrid.query_in_box`: the same values inside, the same
    decisions, most hand vertices skipped); else every point is interpolated."""
    grid = sdf.bounds
    lo, hi = np.asarray(mesh.bounds, np.float64)
    margin = float(min((lo - grid[0]).min(), (grid[1] - hi).min()))
    boxed = margin >= reach

    def distances(points: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            d = sdf.query_in_box(points) if boxed else sdf.query(points)
        return d.double().numpy()

    return distances


def _contact_frames(
    seq: HOISequence,
    hand_verts: dict[str, torch.Tensor],
    distances: Callable[[torch.Tensor], np.ndarray],
    cfg: RefineConfig,
    needed: int,
) -> dict[str, np.ndarray]:
    """side -> (T,) bool: the hand (world vertices (T, V, 3) per side) touches the object
    (``needed`` vertices within the threshold; ``distances``: of object-frame points, from
    :func:`_distances`)."""
    trans_t, rot_t = _object_pose(seq)
    touch = {}
    for side, verts in hand_verts.items():
        dist = distances(_object_frame(verts, trans_t, rot_t))
        touch[side] = (np.abs(dist) < cfg.contact_threshold).sum(axis=1) >= needed
    return touch


def _settle_after_release(
    seq: HOISequence,
    hand_verts: dict[str, torch.Tensor],
    distances: Callable[[torch.Tensor], np.ndarray],
    grasp_frame: int,
    cfg: RefineConfig,
    needed: int,
    support: Support | None = None,
) -> HOISequence:
    """After the last frame a hand touches the object, the object stays where it was let go (a
    released object does not go on moving by itself). Let go higher than ``lift`` above the
    table, the hands that held it carry it down first (at ``carry_speed``, keeping their pose
    relative to it), then return to their own motion over ``blend_frames``."""
    from hoisynth.geometry.rotations import (
        axis_angle_to_quaternion,
        quaternion_slerp,
        quaternion_to_axis_angle,
    )

    touch_by = _contact_frames(seq, hand_verts, distances, cfg, needed)
    touch = np.any(np.stack(list(touch_by.values())), axis=0)
    touching = np.nonzero(touch[grasp_frame:])[0]
    if touching.size == 0:
        return seq
    last = grasp_frame + int(touching[-1])
    n = seq.num_frames
    need = unsupported_frames(seq, cfg.lift, cfg.speed, cfg.angular_speed_deg, support)
    if last >= n - 1 or not need[last + 1 :].any():
        return seq
    transl = np.asarray(seq.object_transl, np.float64).copy()
    orient = np.asarray(seq.object_orient, np.float64).copy()
    transl[last + 1 :] = transl[last]
    orient[last + 1 :] = orient[last]
    rot = seq.object_rotations()[last]
    lowest = (np.asarray(seq.object_vertices, np.float64) @ rot.T)[:, 2].min() + transl[last, 2]
    lowest -= float(support_heights(support, transl[last])[0])  # above what it comes down on
    hands = dict(seq.hands)
    if lowest > cfg.lift:
        per_frame = cfg.carry_speed / seq.fps
        steps = max(int(np.ceil(lowest / per_frame)), 1)
        after = np.arange(last + 1, n)
        drop = lowest * np.clip((after - last) / steps, 0.0, 1.0)  # (n - last - 1,)
        transl[last + 1 :, 2] -= drop
        end = min(last + steps, n - 1)
        for side, held in touch_by.items():
            if not held[last]:
                continue
            track = seq.hands[side]
            go = np.asarray(track.global_orient, np.float64).copy()
            hp = np.asarray(track.hand_pose, np.float64).copy()
            tr = np.asarray(track.transl, np.float64).copy()
            carry = slice(last + 1, end + 1)
            go[carry], hp[carry], tr[carry] = go[last], hp[last], tr[last]
            tr[carry, 2] -= drop[: end - last]
            for j, t in enumerate(range(end + 1, min(end + 1 + cfg.blend_frames, n))):
                w = (j + 1) / (cfg.blend_frames + 1)
                q0, q1 = axis_angle_to_quaternion(
                    torch.as_tensor(
                        np.stack([go[end], track.global_orient[t]]), dtype=torch.float64
                    )
                )
                go[t] = quaternion_to_axis_angle(quaternion_slerp(q0, q1, w)).numpy()
                hp[t] = (1 - w) * hp[end] + w * track.hand_pose[t]
                tr[t] = (1 - w) * tr[end] + w * track.transl[t]
            hands[side] = HandTrack(
                go.astype(np.float32),
                hp.astype(np.float32),
                tr.astype(np.float32),
                track.betas,
                track.scale,
                track.present,
            )
    return replace(
        seq,
        object_transl=transl.astype(np.float32),
        object_orient=orient.astype(np.float32),
        hands=hands,
    )


def _shifted(verts: torch.Tensor, offsets: np.ndarray) -> torch.Tensor:
    """(T, V, 3) float32 vertices moved by per-frame (T, 3) offsets."""
    return verts + torch.as_tensor(offsets, dtype=torch.float32)[:, None]


def _object_pose(
    seq: HOISequence, rot: np.ndarray | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The object's (T, 3) translations and (T, 3, 3) rotations (object -> world; ``rot`` when
    the caller has them already), float32."""
    trans = torch.as_tensor(np.asarray(seq.object_transl), dtype=torch.float32)
    rot = seq.object_rotations() if rot is None else rot
    return trans, torch.as_tensor(rot, dtype=torch.float32)


def _object_frame(points: torch.Tensor, trans: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """(T, V, 3) world points in the object's frame per frame, ``R_t^T (p - t_t)`` (row vectors);
    float32 torch (one batched matmul; numpy float64 took ~10x longer)."""
    return torch.bmm(points - trans[:, None], rot)


def _with_offsets(seq: HOISequence, offsets: dict[str, np.ndarray]) -> HOISequence:
    hands = dict(seq.hands)
    for side, off in offsets.items():
        track = seq.hands[side]
        hands[side] = HandTrack(
            track.global_orient,
            track.hand_pose,
            (np.asarray(track.transl, np.float64) + off).astype(np.float32),
            track.betas,
            track.scale,
            track.present,
        )
    return replace(seq, hands=hands)
