"""One simulated trial: the hands follow the retargeted motion, the object does what physics says.

Per frame interval (1 / fps), the physics runs in chunks of ``control_every`` steps; before each
chunk the mocap targets (root poses) and the finger position targets are interpolated between the
two frames, and the grasp controller updates:

- squeeze: while a finger touches the object, or the human finger it follows touches it in the
  reference (its retargeted target is on the surface, so it should be in contact: it closes until
  it is), its closing joints' targets get an extra offset that grows at ``squeeze_rate`` (rad/s)
  up to ``squeeze_max``; otherwise it relaxes at the same rate. This is the only feedback; it acts
  through the finger actuators like any controller would. A hand squeezes only while two of
  its contacts press the object against each other (``closure``, :func:`_closing_pairs`: the
  line between the two contacts lies within ``closure_angle_deg`` of both inward contact
  normals, i.e. two-contact force closure): a single finger pressing pushes a light object away
  before the others arrive, and the fingers of an opened hand lying side by side on one face
  would otherwise be curled around the object by the squeeze itself (the Allegro's opened-hand
  control lifted 2 of 5 objects). With ``pair_grasp``, a contact of each of two hands that press
  against each other lets both squeeze (a two-hand hold of a large object, where often one
  finger per hand reaches it). ``closure`` off: the previous rule, at least ``min_fingers``
  fingers of the hand touch, or both hands touch (``pair_grasp``).
  With ``proximal_squeeze``, a finger that touches the object adds the offset only to the
  joints proximal to its most distal touching link (those that press that contact); the joints
  beyond it would only curl free links around the object (an opened hand's flat finger touching
  with its base). A finger not touching yet (closing to its reference contact) closes all.

- velocity feed-forward (``feedforward``): each position servo is commanded the interpolated
  target plus its lead (kv + joint damping) / kp times the target's velocity, which removes the
  servo's steady tracking lag (:func:`_leads`; the Shadow's weak servos otherwise trail a
  grasp's closing by 0.2 rad, so its thumb never reached the object).

Frame t is recorded after the targets have moved from frame t - 1 to frame t (frame 0 after the
settle), aligned with the reference's frame t.

Domain randomisation per trial: trial 0 is nominal; trial k > 0 scales the object's sliding
friction and mass (and inertia) by factors drawn uniformly from ``1 +- randomise`` with
``numpy.random.default_rng([seed, k])``. Single-threaded MuJoCo with the same inputs is bit-exact,
so the same seed gives the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from hoisynth.sim.ik import quat_of
from hoisynth.sim.retarget import Retargeting
from hoisynth.sim.scene import HandHandles, Scene

__all__ = ["ControlConfig", "TrialRecord", "run_trial", "trial_factors"]


@dataclass
class ControlConfig:
    """Controller and trial settings."""

    control_every: int = 5
    settle_s: float = 0.3
    squeeze_rate: float = 2.0
    squeeze_max: float = 0.6
    randomise: float = 0.2
    close_to_contact: bool = True
    min_fingers: int = 2
    feedforward: bool = True
    pair_grasp: bool = True
    closure: bool = True
    closure_angle_deg: float = 60.0  # friction 2 gives a cone of atan(2) = 63 degrees
    closure_gap: float = 0.005  # sequence metres between the two contacts, at least
    proximal_squeeze: bool = True


@dataclass
class TrialRecord:
    """Per-frame results of one trial (T frames, H simulated hands).

    Attributes:
        com: (T, 3) object centre of mass (robot-scale world metres).
        quat: (T, 4) object orientation.
        hand_contact: (T, H) hand k touches the object.
        table_contact: (T,) the object touches the table.
        fingers_in_contact: (T,) number of fingers (all hands) touching the object.
        unstable: the simulation diverged (MuJoCo's bad-acceleration warning, after which it
            resets the state); frames after it repeat the last good one.
        friction_scale, mass_scale: this trial's randomisation factors.
    """

    com: np.ndarray
    quat: np.ndarray
    hand_contact: np.ndarray
    table_contact: np.ndarray
    fingers_in_contact: np.ndarray
    unstable: bool
    friction_scale: float
    mass_scale: float


def trial_factors(seed: int, trial: int, spread: float) -> tuple[float, float]:
    """(friction scale, mass scale) of a trial: (1, 1) for trial 0, else uniform in 1 +- spread."""
    if trial == 0 or spread == 0:
        return 1.0, 1.0
    rng = np.random.default_rng([seed, trial])
    f, m = rng.uniform(1 - spread, 1 + spread, size=2)
    return float(f), float(m)


def _nlerp(q0: np.ndarray, q1: np.ndarray, a: float) -> np.ndarray:
    if float(q0 @ q1) < 0:
        q1 = -q1
    q = (1 - a) * q0 + a * q1
    return q / np.linalg.norm(q)


def run_trial(
    scene: Scene,
    traj: Retargeting,
    object_pos0: np.ndarray,
    object_rot0: np.ndarray,
    num_frames: int,
    seed: int,
    trial: int,
    ctl: ControlConfig,
    on_frame: Callable[[int, mujoco.MjData], None] | None = None,
    factors: tuple[float, float] | None = None,
) -> TrialRecord:
    """Simulate one trial of ``traj`` (robot-scale world) and record it frame by frame.

    ``on_frame(t, data)`` is called after each recorded frame (e.g. to render it). ``factors``
    (friction scale, mass scale) replaces the trial's randomisation (the grasp plan's check).
    """
    m = scene.model
    fscale, mscale = trial_factors(seed, trial, ctl.randomise) if factors is None else factors
    nominal = (m.geom_friction[scene.object_geoms, 0].copy(), m.body_mass[scene.object_body],
               m.body_inertia[scene.object_body].copy())  # fmt: skip
    m.geom_friction[scene.object_geoms, 0] = nominal[0] * fscale
    m.body_mass[scene.object_body] = nominal[1] * mscale
    m.body_inertia[scene.object_body] = nominal[2] * mscale
    try:
        return _run(
            scene, traj, object_pos0, object_rot0, num_frames, ctl, fscale, mscale, on_frame
        )
    finally:
        m.geom_friction[scene.object_geoms, 0] = nominal[0]
        m.body_mass[scene.object_body] = nominal[1]
        m.body_inertia[scene.object_body] = nominal[2]


def _leads(m: mujoco.MjModel, hand: HandHandles) -> np.ndarray:
    """Per actuator of ``hand``, the velocity feed-forward time (s) of its position servo.

    A position servo with gain kp, velocity gain kv and joint damping b tracks a target moving at
    v with a steady lag of (kv + b) v / kp; commanding target + (kv + b) / kp * v removes it
    (the Shadow's servos, kp 0.4-1.5 with b 0.05, lag 0.2 rad on a grasp's closing otherwise).
    """
    out = np.zeros(len(hand.actuators))
    for k, (act, _idx, _coef) in enumerate(hand.actuators):
        kp = float(m.actuator_gainprm[act, 0])
        kv = -float(m.actuator_biasprm[act, 2])
        tid = int(m.actuator_trnid[act, 0])
        if m.actuator_trntype[act] == mujoco.mjtTrn.mjTRN_JOINT:
            b = float(m.dof_damping[m.jnt_dofadr[tid]])
        else:  # tendon: its joints' mean damping
            adr, num = m.tendon_adr[tid], m.tendon_num[tid]
            b = float(np.mean([m.dof_damping[m.jnt_dofadr[m.wrap_objid[w]]]
                               for w in range(adr, adr + num)]))  # fmt: skip
        out[k] = (kv + b) / kp if kp > 0 else 0.0
    return out


def _closing_pairs(
    who: np.ndarray, pos: np.ndarray, nrm: np.ndarray, H: int, cos_cone: float, gap: float
) -> np.ndarray:
    """(H + 1,) bool: hand k has two contacts that squeeze the object between them; entry H:
    two hands do (one contact of each).

    Contacts i and j (positions ``pos``, unit normals ``nrm`` pointing into the object) squeeze
    the object between them when the line from one to the other lies within ``acos(cos_cone)``
    of both inward normals (two-contact force closure with friction cones of that half-angle)
    and they are more than ``gap`` apart. Contacts side by side on one face (a flat hand laid on
    the object) fail: the line between them is tangent to the surface.
    """
    out = np.zeros(H + 1, bool)
    n = len(who)
    if n < 2:
        return out
    diff = pos[None, :, :] - pos[:, None, :]  # i -> j
    dist = np.linalg.norm(diff, axis=2)
    u = diff / np.maximum(dist, 1e-12)[..., None]
    along_i = np.einsum("ik,ijk->ij", nrm, u)  # inward normal at i towards j
    ok = (along_i >= cos_cone) & (along_i.T >= cos_cone) & (dist > gap)
    same = who[:, None] == who[None, :]
    for k in range(H):
        mine = who == k
        out[k] = bool(ok[np.ix_(mine, mine)].any())
    out[H] = bool((ok & ~same).any())
    return out


def _act_link(m: mujoco.MjModel, act: int, chain: list[int]) -> int:
    """Most proximal link of ``chain`` (bodies of a finger's flexion joints) ``act`` moves."""
    tid = int(m.actuator_trnid[act, 0])
    if m.actuator_trntype[act] == mujoco.mjtTrn.mjTRN_JOINT:
        b = int(m.jnt_bodyid[tid])
        return chain.index(b) if b in chain else 0
    adr, num = m.tendon_adr[tid], m.tendon_num[tid]
    links = [chain.index(b) for w in range(adr, adr + num)
             if (b := int(m.jnt_bodyid[m.wrap_objid[w]])) in chain]  # fmt: skip
    return min(links) if links else 0


def _run(
    scene: Scene,
    traj: Retargeting,
    object_pos0: np.ndarray,
    object_rot0: np.ndarray,
    T: int,
    ctl: ControlConfig,
    fscale: float,
    mscale: float,
    on_frame: Callable[[int, mujoco.MjData], None] | None,
) -> TrialRecord:
    m = scene.model
    d = mujoco.MjData(m)
    H = len(scene.hands)
    tracks = [traj.hands[h.side] for h in scene.hands]
    qp = scene.object_qpos
    d.qpos[qp : qp + 3] = object_pos0
    d.qpos[qp + 3 : qp + 7] = quat_of(object_rot0)
    for h, tr in zip(scene.hands, tracks, strict=True):
        d.qpos[h.qpos_root : h.qpos_root + 3] = tr.root_pos[0]
        d.qpos[h.qpos_root + 3 : h.qpos_root + 7] = tr.root_quat[0]
        d.qpos[h.qpos_joints] = tr.joints[0]
        d.mocap_pos[h.mocap] = tr.root_pos[0]
        d.mocap_quat[h.mocap] = tr.root_quat[0]
    # finger lookup: geom -> (hand, finger slot)
    finger_of = np.full(m.ngeom, -1)
    link_of = np.full(m.ngeom, -1)
    act_link: list[np.ndarray] = []
    slots: list[tuple[int, list[int]]] = []
    ref_touch = []  # per slot: (T,) the reference finger touches, or None
    for k, (h, tr) in enumerate(zip(scene.hands, tracks, strict=True)):
        tip_index = {tip.finger: j for j, tip in enumerate(h.robot.tips)}
        for finger, (acts, geoms) in h.fingers.items():
            finger_of[geoms] = len(slots)
            slots.append((k, acts))
            pre = f"{h.side}/"
            chain = [int(m.jnt_bodyid[m.joint(pre + j).id]) for j in h.robot.flexion_joints[finger]]
            link_of[geoms] = [chain.index(b) if b in chain else len(chain) - 1
                              for b in m.geom_bodyid[geoms]]  # fmt: skip
            act_link.append(np.array([_act_link(m, a, chain) for a in acts], int))
            j = tip_index.get(finger)
            ok = tr.touching is not None and j is not None and ctl.close_to_contact
            ref_touch.append(np.asarray(tr.touching[:, j], bool) if ok else np.zeros(T, bool))
    ref_touch = np.stack(ref_touch, 1) if ref_touch else np.zeros((T, 0), bool)
    squeeze = np.zeros(len(slots))
    depth = np.full(len(slots), -1)  # per finger: most distal link touching the object, or -1
    slot_hand = np.array([k for k, _a in slots], int)
    leads = [_leads(m, h) if ctl.feedforward else np.zeros(len(h.actuators)) for h in scene.hands]

    def set_targets(t0: int, t1: int, a: float) -> None:
        for h, tr, lead in zip(scene.hands, tracks, leads, strict=True):
            d.mocap_pos[h.mocap] = (1 - a) * tr.root_pos[t0] + a * tr.root_pos[t1]
            d.mocap_quat[h.mocap] = _nlerp(tr.root_quat[t0], tr.root_quat[t1], a)
            q = (1 - a) * tr.joints[t0] + a * tr.joints[t1]
            qd = (tr.joints[t1] - tr.joints[t0]) * traj.fps
            for (act, idx, coef), ld in zip(h.actuators, lead, strict=True):
                d.ctrl[act] = float(np.dot(q[idx] + ld * qd[idx], coef))
        for s, (_k, acts) in enumerate(slots):
            if squeeze[s]:
                if ctl.proximal_squeeze and depth[s] >= 0:
                    # press a touching finger with the joints proximal to its contact only:
                    # the joints beyond it would curl free links around the object
                    for a, link in zip(acts, act_link[s], strict=True):
                        if link <= depth[s]:
                            d.ctrl[a] += squeeze[s]
                else:
                    d.ctrl[acts] += squeeze[s]
        lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
        np.clip(d.ctrl, lo, hi, out=d.ctrl)

    cos_cone = float(np.cos(np.radians(ctl.closure_angle_deg)))
    gap = ctl.closure_gap * traj.world_scale

    def contacts() -> tuple[np.ndarray, bool, np.ndarray, np.ndarray]:
        pairs = d.contact.geom[: d.ncon]
        kinds = scene.geom_kind[pairs] if d.ncon else np.zeros((0, 2), int)
        obj = (kinds == 1).any(axis=1)
        other = np.where(kinds[:, 0] == 1, pairs[:, 1], pairs[:, 0])
        okind = scene.geom_kind[other]
        hand = np.zeros(H, bool)
        for k in range(H):
            hand[k] = bool((obj & (okind == 3 + k)).any())
        table = bool((obj & (okind == 2)).any())
        touching = np.zeros(len(slots), bool)
        f = finger_of[other[obj]]
        touching[f[f >= 0]] = True
        depth[:] = -1
        og = other[obj]
        np.maximum.at(depth, f[f >= 0], link_of[og[f >= 0]])
        # hand-object contacts: which hand, where, and the normal pointing into the object
        sel = obj & (okind >= 3)
        who = okind[sel] - 3
        pos = d.contact.pos[: d.ncon][sel]
        nrm = d.contact.frame[: d.ncon, :3][sel] * np.where(kinds[sel, 1] == 1, 1.0, -1.0)[:, None]
        return hand, table, touching, _closing_pairs(who, pos, nrm, H, cos_cone, gap)

    mujoco.mj_forward(m, d)
    set_targets(0, 0, 1.0)
    settle = int(round(ctl.settle_s / m.opt.timestep))
    mujoco.mj_step(m, d, nstep=max(settle, 1))
    sub = max(1, int(round(1.0 / (traj.fps * m.opt.timestep))))
    chunk = max(1, min(ctl.control_every, sub))
    n_chunks = max(1, sub // chunk)
    dt_chunk = chunk * m.opt.timestep
    com = np.zeros((T, 3))
    quat = np.zeros((T, 4))
    hand_c = np.zeros((T, H), bool)
    table_c = np.zeros(T, bool)
    n_fing = np.zeros(T, int)
    unstable = False
    for t in range(T):
        # frame t is recorded once the targets have moved from frame t - 1 to frame t (frame 0:
        # the settled start), so the record is aligned with the reference's frame t
        t0 = max(t - 1, 0)
        for c in range(n_chunks if (t > 0 and not unstable) else 0):
            set_targets(t0, t, (c + 1) / n_chunks)
            mujoco.mj_step(m, d, nstep=chunk)
            hand, table, touching, closing = contacts()
            step = ctl.squeeze_rate * dt_chunk
            if ctl.closure:
                # a hand squeezes only while two of its contacts (or, two hands, one of each)
                # press the object against each other: a finger pressing alone, or fingers
                # lying side by side on one face (an opened hand), push it away instead
                formed = closing[:H].copy()
                if ctl.pair_grasp and H > 1 and closing[H]:
                    formed[:] = True
            else:
                # a hand squeezes only once two of its fingers touch: one finger pressing alone
                # pushes a light object away before the others arrive
                count = np.bincount(slot_hand[touching], minlength=H)
                formed = count >= ctl.min_fingers
                if ctl.pair_grasp and H > 1 and (count > 0).all():
                    formed |= count > 0  # the object between two hands: each opposes the other
            grow = (touching | ref_touch[t]) & formed[slot_hand]
            squeeze[:] = np.where(
                grow, np.minimum(squeeze + step, ctl.squeeze_max), np.maximum(squeeze - step, 0)
            )
            if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number or not np.isfinite(d.qpos).all():
                unstable = True
                break
        if unstable:
            com[t:], quat[t:] = com[max(t - 1, 0)], quat[max(t - 1, 0)]
            break
        hand, table, touching, _closing = contacts()
        com[t] = d.xipos[scene.object_body]
        quat[t] = d.qpos[qp + 3 : qp + 7]
        hand_c[t], table_c[t], n_fing[t] = hand, table, int(touching.sum())
        if on_frame is not None:
            on_frame(t, d)
    return TrialRecord(com, quat, hand_c, table_c, n_fing, unstable, fscale, mscale)
