"""Robot grasps synthesised at the holding frames (``--grasp synth``; ``replay`` keeps the human's).

An open-loop replay of the person's grasp often cannot hold the object with a robot hand: the
human's fingers sit 1-2 cm off the surface where the robot's thicker or longer fingers do not
reach, or touch it where the robot's do not. For each *holding window* of each simulated hand
this module optimises, starting from the retargeted robot configuration, the joints of the fingers
the person uses and a bounded offset of the hand's root, so that

- each used finger's pad presses ``squeeze`` into the object at the surface point the person's
  finger is closest to (its skin within ``near``, :class:`~hoisynth.sim.motion.FingerContacts`);
- no other hand geom sinks more than ``margin`` into the object, none comes closer than the
  retargeting's clearance to the table, at the key frame and also as the grasp is carried
  rigidly with the object to the window's first and last frames (:func:`table_at`), where the
  object stands on the table (the key frame is a lifted one: a grasp solved there alone put the
  Shadow's thumb or palm into the table at the window's start, items 1, 6 and 18 of 20);
- the palm moves at most ``max_shift`` and turns at most ``max_turn_deg`` from the retargeting
  (a hand 10 cm away is not pulled onto the object);
- fingers the person does not use keep their retargeted angles. A finger is used when its
  skin is within ``near`` of the surface at the key frame and the person bends it (its three
  joints rotated at least ``min_bend`` in all from the flat hand): a flat finger lying on the
  object is not grasping it, and the opened-hand control (every finger flat) gets no grasp.

The result is accepted only if the hand's contacts with the object at the solution include an
*opposing pair* (:func:`opposing`): two contacts whose connecting line lies inside both friction
cones (two-contact force closure, as the simulator's squeeze rule), of this hand, or one of this
hand and one of another hand's grasp in an overlapping window (two-hand holds). Otherwise the
window keeps the replay: an opened hand whose flat fingers lie on one face gets no grasp.

Windows: runs of frames where some distal finger segment of the person is within ``touch`` of the
surface (gaps up to the blend length merged), kept when the reference object is lifted
(COM > ``lifted`` above its start) in some of them. The key frame is the lifted frame of the run
where the most fingers are within ``near`` (ties: the one nearest the middle). During the run the
root follows the grasp rigidly with the reference object (``O_t O_k^-1 X'_k``) and the joints hold
the grasp's angles; over ``blend_s`` before and after the run, root and joints blend from and back
to the replay. The simulator's closed-loop squeeze (:mod:`hoisynth.sim.rollout`) still acts on
top. No weld, equality or force between hand and object is added: only the PD targets change.

Other contact sets (:data:`GRASP_VARIANTS`, tried in turn by
:func:`hoisynth.sim.simulate.plan_grasps` when a planning rollout of the previous one does not
hold): ``antipodal`` puts the thumb on the surface point that best opposes the other used
fingers near the person's thumb contact and above the table at the window's start (robot
contact points: the person's thumb point can be one the robot's thicker thumb cannot press
without meeting the table, and a hook grasp has no thumb at all); ``clear_table`` keeps every
hand geom off the table as the grasp is carried to the window's first and last frames.

Everything is deterministic (damped least squares on MuJoCo's kinematics and collision
distances, fixed iteration counts).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hoisynth.sim.ik import FrameIK, IKWeights, quat_of, rotvec_of
from hoisynth.sim.motion import FINGER_ORDER, HumanMotion
from hoisynth.sim.retarget import Retargeting, RobotTrajectory
from hoisynth.sim.robots import RobotHand, load_robot

__all__ = [
    "GRASP_MODES", "GRASP_VARIANTS", "GraspConfig", "GraspReport", "antipodal_point", "opposing", "synthesize_grasps",
    "table_at",
]  # fmt: skip

#: ``--grasp`` choices: ``synth`` (this module) or ``replay`` (the retargeted human grasp).
GRASP_MODES: tuple[str, ...] = ("synth", "replay")

#: The contact sets :func:`hoisynth.sim.simulate.plan_grasps` tries in turn (changes to
#: :class:`GraspConfig`): the person's contact points; the thumb opposite the other fingers
#: (``antipodal``); each also clearing the table at the window's ends (``clear_table``).
GRASP_VARIANTS: tuple[dict[str, bool], ...] = (
    {},
    {"antipodal": True},
    {"clear_table": True},
    {"antipodal": True, "clear_table": True},
)


@dataclass
class GraspConfig:
    """Grasp synthesis settings; lengths in the sequence's metres (scaled with the world).

    Attributes:
        near: a finger whose distal-segment skin is within this of the surface at the key frame
            is used (its pad is pressed onto the object); the others keep their angles.
        min_bend: a finger counts as used only if its joints are rotated this much in all
            (radians) from the flat hand (:attr:`HumanMotion.finger_bend`; the ground-truth
            fingers within 2 cm at a key frame bend 0.238 rad or more on 20 test items,
            an opened hand's 0).
        touch: a frame belongs to a hand's window when some finger's skin is within this.
        lifted: the reference object counts as lifted above this height over its start.
        squeeze: depth the used pads are placed inside the surface.
        margin: deepest allowed penetration of any other hand geom into the object.
        max_shift: bound on the palm centre's offset from the retargeting.
        max_turn_deg: bound on the palm's rotation from the retargeting.
        blend_s: seconds over which the grasp blends in before and out after a window.
        contact_tol: a hand geom within this of the object counts as a contact of the grasp.
        closure_angle_deg: half-angle of the friction cones of the opposition test.
        closure_gap: two opposing contacts are at least this far apart.
        iters: damped least-squares iterations per grasp.
        clear_table: the grasp also clears the table of the window's first and last frames,
            carried rigidly with the object into the key frame (:func:`table_at`).
        antipodal: the thumb's target is the surface point that best opposes the other used
            fingers' contacts (two-contact force closure within ``closure_angle_deg``) within
            ``antipodal_radius`` of the person's thumb contact, at least ``table_gap`` above
            the table at the window's start (:func:`_antipodal_thumb`); the thumb is pressed
            there even if the person does not use it (a hook grasp gets an opposing thumb).
            Needs another used finger: an opened hand still gets no grasp.
        antipodal_radius: search radius of ``antipodal`` around the person's thumb contact.
        table_gap: ``antipodal`` points are at least this far above the table.
    """

    near: float = 0.02
    min_bend: float = 0.15
    touch: float = 0.01
    lifted: float = 0.01
    squeeze: float = 0.003
    margin: float = 0.002
    max_shift: float = 0.02
    max_turn_deg: float = 15.0
    blend_s: float = 0.25
    contact_tol: float = 0.001
    closure_angle_deg: float = 60.0
    closure_gap: float = 0.005
    iters: int = 60
    clear_table: bool = False
    antipodal: bool = False
    antipodal_radius: float = 0.03
    table_gap: float = 0.01


@dataclass
class HandGrasp:
    """One synthesised grasp of one hand (robot-scale world)."""

    side: str
    start: int
    stop: int  # exclusive
    key: int
    fingers: list[str]
    qpos: np.ndarray  # (nq,) kinematic-model qpos at the key frame
    contacts: np.ndarray  # (n, 3) contact points, object frame at the key frame
    normals: np.ndarray  # (n, 3) inward normals, object frame
    pad_error: np.ndarray  # (K,) used pads' distance to their targets (sequence metres)
    penetration: float  # deepest non-pad geom inside the object (sequence metres)
    shift: float  # palm centre offset (sequence metres)
    turn_deg: float
    accepted: bool = False
    reason: str = ""


@dataclass
class GraspReport:
    """What :func:`synthesize_grasps` did: every window tried, accepted or not (and why)."""

    grasps: list[HandGrasp] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        acc = [g for g in self.grasps if g.accepted]
        return {
            "grasp_windows": float(len(self.grasps)),
            "grasp_accepted": float(len(acc)),
            "grasp_pad_error_mm": float(np.mean([g.pad_error.mean() for g in acc]) * 1e3)
            if acc
            else float("nan"),
        }


def opposing(
    who: np.ndarray, pos: np.ndarray, inward: np.ndarray, cos_cone: float, gap: float
) -> np.ndarray:
    """(n, n) bool: contacts i and j press the object against each other.

    The line from i to j lies within ``acos(cos_cone)`` of i's inward normal and the line from j
    to i within it of j's (two-contact force closure with friction cones of that half-angle),
    and they are more than ``gap`` apart. ``who`` is carried for the caller (same or other hand).
    """
    del who
    diff = pos[None, :, :] - pos[:, None, :]
    dist = np.linalg.norm(diff, axis=2)
    u = diff / np.maximum(dist, 1e-12)[..., None]
    along = np.einsum("ik,ijk->ij", inward, u)
    return (along >= cos_cone) & (along.T >= cos_cone) & (dist > gap)


def _runs(mask: np.ndarray, merge: int) -> list[tuple[int, int]]:
    """[start, stop) runs of True, merging runs separated by at most ``merge`` frames."""
    runs: list[list[int]] = []
    for t in np.flatnonzero(mask):
        if runs and t - runs[-1][1] <= merge:
            runs[-1][1] = t + 1
        else:
            runs.append([int(t), int(t) + 1])
    return [(a, b) for a, b in runs]


def _finger_dofs(ik: FrameIK) -> dict[str, np.ndarray]:
    """Per robot finger, the dof indices the grasp may move: the thumb's hinges between its pad
    body and the palm (it must rotate to oppose), a finger's flexion joints only (its spread
    stays retargeted: with it two flat fingers could scissor an object between them)."""
    m = ik.model
    palm = ik.palm_body
    out = {}
    for tip in ik.robot.tips:
        b = m.body(tip.body).id
        flex = set(ik.robot.flexion_joints.get(tip.finger, ()))
        dofs = []
        while b > 0 and b != palm:
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    continue
                if tip.finger == "thumb" or m.joint(j).name in flex:
                    dofs.append(int(m.jnt_dofadr[j]))
            b = int(m.body_parentid[b])
        out[tip.finger] = np.array(sorted(dofs), int)
    return out


class _GraspSolver:
    """Damped least squares for one hand's grasp at one frame."""

    def __init__(self, robot: RobotHand, world: HumanMotion, scale: float, cfg: GraspConfig):
        w = IKWeights()
        w.clearance *= scale
        # two extra tables: the table at the window's first and last frames, carried into the key
        # frame with the object (the grasp moves rigidly with the object, so where the object
        # stands on the table there the fingers must clear the table too)
        self.ik = FrameIK(robot, world.vertices, w, world.parts, moving_tables=2)
        self.cfg, self.scale = cfg, scale
        self.fdofs = _finger_dofs(self.ik)
        m = self.ik.model
        self.is_pad_geom = self.ik.pad_of >= 0
        self.obj_geoms = np.flatnonzero(self.ik.is_object)
        self.hinge_of_dof = {int(d): i for i, d in enumerate(self.ik.dadr)}
        self.nv = m.nv

    def solve(self, q0: np.ndarray, used: list[int], targets: np.ndarray) -> np.ndarray:
        """Grasp qpos from ``q0`` pressing pads ``used`` (indices into tips) onto ``targets``."""
        ik, cfg, s = self.ik, self.cfg, self.scale
        m, d = ik.model, ik.data
        free = np.zeros(self.nv, bool)
        free[:6] = True
        for k in used:
            free[self.fdofs[ik.robot.tips[k].finger]] = True
        ik.clearances(q0)
        c0 = d.site_xpos[ik.palm_site].copy()
        r0 = d.xmat[ik.palm_body].reshape(3, 3).copy()
        qh0 = q0[ik.qadr].copy()
        max_shift, max_turn = cfg.max_shift * s, np.radians(cfg.max_turn_deg)
        squeeze, margin = cfg.squeeze * s, cfg.margin * s
        used_set = set(used)

        def residuals(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            pairs = ik.clearances(q)
            rows, jacs = [], []
            jp = np.zeros((3, m.nv))
            jr = np.zeros((3, m.nv))
            for k in used:
                sid = ik.tip_sites[k]
                mujoco.mj_jacSite(m, d, jp, None, sid)
                rows.append(d.site_xpos[sid] - targets[k])
                jacs.append(jp.copy())
            # the palm stays near the retargeting (weak), hard-ish beyond the bounds
            mujoco.mj_jacSite(m, d, jp, None, ik.palm_site)
            dc = d.site_xpos[ik.palm_site] - c0
            rows.append(0.3 * dc)
            jacs.append(0.3 * jp.copy())
            n = float(np.linalg.norm(dc))
            if n > 0.8 * max_shift:
                rows.append(np.array([5.0 * (n - 0.8 * max_shift)]))
                jacs.append(5.0 * (dc / n) @ jp[None])
            mujoco.mj_jacBody(m, d, None, jr, ik.palm_body)
            th = rotvec_of(d.xmat[ik.palm_body].reshape(3, 3) @ r0.T)
            rows.append(0.05 * th)
            jacs.append(0.05 * jr.copy())
            a = float(np.linalg.norm(th))
            if a > 0.8 * max_turn:
                rows.append(np.array([0.5 * (a - 0.8 * max_turn)]))
                jacs.append(0.5 * (th / a) @ jr[None])
            nh = len(ik.qadr)
            sel = np.zeros((nh, m.nv))
            sel[np.arange(nh), ik.dadr] = 1.0
            rows.append(0.002 * (q[ik.qadr] - qh0))
            jacs.append(0.002 * sel)
            for a_, b_ in ik.pairs:
                rows.append(np.array([0.05 * (q[ik.qadr][a_] - q[ik.qadr][b_])]))
                jacs.append(0.05 * (sel[a_] - sel[b_])[None])
            for geom, dist, point, normal, other in pairs:
                if ik.is_object[other]:
                    pad = ik.pad_of[geom]
                    want = -squeeze - 0.5 * margin if pad in used_set else -margin
                else:
                    want = ik.w.clearance
                if dist >= want:
                    continue
                mujoco.mj_jac(m, d, jp, None, point, int(m.geom_bodyid[geom]))
                rows.append(np.array([2.0 * (dist - want)]))
                jacs.append(2.0 * (normal @ jp)[None])
            jac = np.concatenate(jacs, 0)
            jac[:, ~free] = 0.0
            return np.concatenate(rows), jac

        return ik.least_squares(q0.copy(), residuals, cfg.iters, damping=1e-4, step_tol=1e-6)

    def describe(self, q: np.ndarray, q0: np.ndarray, used: list[int], targets: np.ndarray):
        """(contact points, inward normals, pad errors, penetration, shift, turn) at ``q``."""
        ik, s = self.ik, self.scale
        d = ik.data
        ik.clearances(q0)
        c0 = d.site_xpos[ik.palm_site].copy()
        r0 = d.xmat[ik.palm_body].reshape(3, 3).copy()
        pairs = ik.clearances(q)
        pts, nrm = [], []
        pen = 0.0
        tol = self.cfg.contact_tol * s
        for geom, dist, point, normal, other in pairs:
            if not ik.is_object[other]:
                continue
            if dist <= tol:
                pts.append(point)
                nrm.append(-normal)
            if ik.pad_of[geom] < 0:
                pen = max(pen, -dist)
        pads = d.site_xpos[ik.tip_sites]
        err = np.linalg.norm(pads[used] - targets[used], axis=1) / s
        shift = float(np.linalg.norm(d.site_xpos[ik.palm_site] - c0)) / s
        turn = float(
            np.degrees(np.linalg.norm(rotvec_of(d.xmat[ik.palm_body].reshape(3, 3) @ r0.T)))
        )
        return (np.reshape(pts, (-1, 3)), np.reshape(nrm, (-1, 3)), err, pen / s, shift, turn)


def table_at(
    object_pos: np.ndarray, object_rot: np.ndarray, key: int, t: int
) -> tuple[np.ndarray, np.ndarray]:
    """Pose (position, rotation) of the table of frame ``t`` in frame ``key``'s world.

    The grasp moves rigidly with the object (``O_t O_k^-1``), so a hand pose at the key frame
    meets the table of frame ``t`` where ``O_k O_t^-1`` carries that table: a point ``x`` of
    frame ``t``'s world goes to ``R_k R_t^T (x - p_t) + p_k``.
    """
    rot = object_rot[key] @ object_rot[t].T
    return object_pos[key] - rot @ object_pos[t], rot


def antipodal_point(
    centres: np.ndarray,
    outward: np.ndarray,
    p: np.ndarray,
    inward_p: np.ndarray,
    anchor: np.ndarray,
    radius: float,
    cos_cone: float,
    allowed: np.ndarray | None = None,
) -> int | None:
    """Index of the surface sample (``centres``, outward normals ``outward``) that opposes the
    contact ``p`` (inward normal ``inward_p``) best within ``radius`` of ``anchor``, or None.

    A sample q opposes p when the line from p to q lies within ``acos(cos_cone)`` of p's
    inward normal and the line from q to p within it of q's (two-contact force closure, as
    :func:`opposing`); among those the one with the largest smaller of the two cosines wins,
    less 0.1 per ``radius`` of distance from ``anchor`` (the person's contact region).
    ``allowed`` masks samples out (e.g. below the table).
    """
    diff = centres - p
    dist = np.linalg.norm(diff, axis=1)
    u = diff / np.maximum(dist, 1e-12)[:, None]
    along_p = u @ inward_p
    along_q = np.einsum("ij,ij->i", -u, -outward)
    score = np.minimum(along_p, along_q) - 0.1 * np.linalg.norm(centres - anchor, axis=1) / radius
    ok = (along_p >= cos_cone) & (along_q >= cos_cone) & (dist > 1e-9)
    ok &= np.linalg.norm(centres - anchor, axis=1) <= radius
    if allowed is not None:
        ok &= allowed
    if not ok.any():
        return None
    return int(np.flatnonzero(ok)[np.argmax(score[ok])])


def _ray_exit(
    vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, direction: np.ndarray
) -> np.ndarray | None:
    """Where the ray ``origin + t direction`` (t > 0) first leaves the mesh (Moller-Trumbore),
    or None: the far side of the object behind a contact."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    pv = np.cross(direction, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = origin - v0
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = (qv @ direction) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    leaving = np.cross(e1, e2) @ direction > 0
    size = float(np.linalg.norm(vertices.max(0) - vertices.min(0)))
    hit = ok & leaving & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6 * size)
    if not hit.any():
        return None
    return origin + float(t[hit].min()) * direction


def _antipodal_thumb(
    world: HumanMotion,
    used: list[int],
    local: np.ndarray,
    outward: np.ndarray,
    cfg: GraspConfig,
    scale: float,
    start: int,
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """``used``, pad targets and their outward normals (object frame, tips order, thumb first)
    with the thumb's target moved to the surface point that best opposes the other used
    fingers' contacts (:attr:`GraspConfig.antipodal`); unchanged when there is none.

    The search runs over the mesh's face centres within ``antipodal_radius`` of the person's
    thumb contact (or, when the person does not use the thumb, of the point where a ray from
    the other fingers' contacts along their inward normal leaves the object: a handle's far
    side), and skips points less than ``table_gap`` above the table at the window's first
    frame (``start``), where the object stands on it.
    """
    others = [i for i in used if i != 0]
    if not others:
        return used, local, outward
    p = local[others].mean(axis=0)
    d = -outward[others].mean(axis=0)
    if np.linalg.norm(d) < 1e-6:
        return used, local, outward
    d = d / np.linalg.norm(d)
    verts, faces = world.vertices, world.faces
    if 0 in used:
        anchor = local[0]
    else:
        anchor = _ray_exit(verts, faces, p, d)
        if anchor is None:
            return used, local, outward
    tri = verts[faces]
    centres = tri.mean(axis=1)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
    height = (centres @ world.object_rot[start].T + world.object_pos[start])[:, 2]
    cos_cone = float(np.cos(np.radians(cfg.closure_angle_deg)))
    best = antipodal_point(centres, nrm, p, d, anchor, cfg.antipodal_radius * scale, cos_cone,
                           height > cfg.table_gap * scale)  # fmt: skip
    if best is None:
        return used, local, outward
    local, outward = local.copy(), outward.copy()
    local[0], outward[0] = centres[best], nrm[best]
    return sorted(set(used) | {0}), local, outward


def _windows(world: HumanMotion, side: str, cfg: GraspConfig, scale: float, merge: int):
    c = world.contacts[side]
    near_any = (c.distance < cfg.touch * scale).any(axis=1)
    ref_z = world.object_pos[:, 2]
    lifted = ref_z - ref_z[0] > cfg.lifted * scale
    out = []
    for a, b in _runs(near_any, merge):
        lift = np.flatnonzero(lifted[a:b]) + a
        if lift.size == 0:
            continue
        count = (c.distance[lift] < cfg.near * scale).sum(axis=1)
        mid = 0.5 * (lift[0] + lift[-1])
        best = sorted(range(len(lift)), key=lambda i: (-count[i], abs(lift[i] - mid), lift[i]))
        out.append((a, b, int(lift[best[0]])))
    return out


def synthesize_grasps(
    motion: HumanMotion, traj: Retargeting, cfg: GraspConfig | None = None
) -> tuple[Retargeting, GraspReport]:
    """A copy of ``traj`` whose holding windows track synthesised robot grasps (module docstring).

    ``motion`` is at the sequence's scale (as passed to :func:`~hoisynth.sim.retarget.retarget`).
    """
    cfg = cfg or GraspConfig()
    scale = traj.world_scale
    world = motion.scaled(scale)
    report = GraspReport()
    if world.contacts is None:
        return traj, report
    blend = max(1, int(round(cfg.blend_s * traj.fps)))
    cos_cone = float(np.cos(np.radians(cfg.closure_angle_deg)))
    gap = cfg.closure_gap * scale
    solvers: dict[str, _GraspSolver] = {}
    for side, tr in traj.hands.items():
        if side not in world.contacts:
            continue
        robot = load_robot(traj.robot, side)
        solver = solvers[side] = _GraspSolver(robot, world, scale, cfg)
        ik = solver.ik
        finger_idx = [FINGER_ORDER.index(t.finger) for t in robot.tips]
        dist = world.contacts[side].distance[:, finger_idx]
        bend = None
        if world.finger_bend is not None and side in world.finger_bend:
            bend = world.finger_bend[side][:, finger_idx]
        for a, b, k in _windows(world, side, cfg, scale, blend):
            used = [i for i in range(len(robot.tips)) if dist[k, i] < cfg.near * scale]
            if bend is not None:
                used = [i for i in used if bend[k, i] >= cfg.min_bend]
            q0 = np.zeros(ik.model.nq)
            q0[:3], q0[3:7] = tr.root_pos[k], tr.root_quat[k]
            q0[ik.qadr] = tr.joints[k]
            g = HandGrasp(side, a, b, k, [robot.tips[i].finger for i in used], q0, np.zeros((0, 3)),
                          np.zeros((0, 3)), np.zeros(0), 0.0, 0.0, 0.0)  # fmt: skip
            report.grasps.append(g)
            if not used:
                g.reason = "no bent finger near the surface"
                continue
            c = world.contacts[side]
            local = c.point[k, [finger_idx[i] for i in range(len(robot.tips))]]
            inward = c.normal[k, [finger_idx[i] for i in range(len(robot.tips))]]
            if cfg.antipodal:
                used, local, inward = _antipodal_thumb(world, used, local, inward, cfg, scale, a)
                g.fingers = [robot.tips[i].finger for i in used]
            local = local - cfg.squeeze * scale * inward
            targets = world.object_rot[k] @ local.T
            targets = targets.T + world.object_pos[k]
            ik.set_object(world.object_pos[k], world.object_rot[k])
            for mocap, t in zip(ik.table_mocaps, (a, b - 1), strict=True):
                pos, rot = table_at(world.object_pos, world.object_rot, k, t)
                if not cfg.clear_table:
                    pos, rot = np.array([0.0, 0.0, -10.0]), np.eye(3)
                ik.data.mocap_pos[mocap], ik.data.mocap_quat[mocap] = pos, quat_of(rot)
            q = solver.solve(q0, used, targets)
            pts, nrm, err, pen, shift, turn = solver.describe(q, q0, used, targets)
            rot_k = world.object_rot[k]
            g.qpos = q
            g.contacts = (pts - world.object_pos[k]) @ rot_k
            g.normals = nrm @ rot_k
            g.pad_error, g.penetration, g.shift, g.turn_deg = err, pen, shift, turn
            if shift > cfg.max_shift * 1.05 or turn > cfg.max_turn_deg * 1.05:
                g.reason = f"wrist offset {shift * 1e3:.0f} mm / {turn:.0f} deg over the bound"
            elif len(pts) == 0:
                g.reason = "no contact at the solution"
    # opposition: own contacts, or a contact of another hand's grasp in an overlapping window
    for g in report.grasps:
        if g.reason:
            continue
        own = opposing(np.zeros(len(g.contacts)), g.contacts, g.normals, cos_cone, gap)
        if own.any():
            g.accepted = True
            continue
        for o in report.grasps:
            if o.side == g.side or o.reason or len(o.contacts) == 0:
                continue
            if o.start >= g.stop or g.start >= o.stop:
                continue
            pos = np.concatenate([g.contacts, o.contacts])
            nrm = np.concatenate([g.normals, o.normals])
            n = len(g.contacts)
            if opposing(np.zeros(len(pos)), pos, nrm, cos_cone, gap)[:n, n:].any():
                g.accepted = True
                break
        if not g.accepted:
            g.reason = "no opposing contacts"
    return _apply(world, traj, report, solvers, blend), report


def _apply(
    world: HumanMotion,
    traj: Retargeting,
    report: GraspReport,
    solvers: dict[str, _GraspSolver],
    blend: int,
) -> Retargeting:
    hands = {}
    for side, tr in traj.hands.items():
        joints, pos, quat = tr.joints.copy(), tr.root_pos.copy(), tr.root_quat.copy()
        T = len(joints)
        for g in report.grasps:
            if g.side != side or not g.accepted:
                continue
            ik = solvers[side].ik
            qg = g.qpos[ik.qadr]
            rg = np.zeros((3, 3))
            mujoco.mju_quat2Mat(rg.reshape(-1), g.qpos[3:7])
            # the grasp's root in the object frame of the key frame
            rk, pk = world.object_rot[g.key], world.object_pos[g.key]
            rel_r, rel_p = rk.T @ rg, rk.T @ (g.qpos[:3] - pk)
            for t in range(max(0, g.start - blend), min(T, g.stop + blend)):
                if t < g.start:
                    w = (t - (g.start - blend)) / blend
                elif t >= g.stop:
                    w = 1.0 - (t - g.stop + 1) / blend
                else:
                    w = 1.0
                w = float(np.clip(w, 0.0, 1.0))
                ro, po = world.object_rot[t], world.object_pos[t]
                qt = quat_of(ro @ rel_r)
                if float(qt @ quat[t]) < 0:
                    qt = -qt
                q = (1 - w) * quat[t] + w * qt
                quat[t] = q / np.linalg.norm(q)
                pos[t] = (1 - w) * pos[t] + w * (ro @ rel_p + po)
                joints[t] = (1 - w) * joints[t] + w * qg
        hands[side] = RobotTrajectory(
            robot=tr.robot,
            side=side,
            joint_names=tr.joint_names,
            joints=joints,
            root_pos=pos,
            root_quat=quat,
            tip_error=tr.tip_error,
            target_error=tr.target_error,
            penetration=tr.penetration,
            wrist_error=tr.wrist_error,
            touching=tr.touching,
        )
    return Retargeting(traj.robot, traj.world_scale, traj.fps, hands)
