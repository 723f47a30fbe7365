"""Per-frame inverse kinematics of one robot hand on MuJoCo's own kinematics.

The model is the robot (free root joint, see :func:`~hoisynth.sim.robots.kinematic_spec`) plus,
for collision clearance, the object as a mocap body and the table as a box with its top at z = 0.
Hand collision geoms collide only with those two (contype 1 / conaffinity 0 on the hand,
contype 0 / conaffinity 1 on object and table), and their margin makes MuJoCo report pairs up
to ``probe`` apart, so ``mj_collision`` gives signed distances and normals at once.

Each frame solves a damped least-squares (Levenberg-Marquardt) problem over the whole ``qpos``
(6-DoF root + hinges), warm-started from the previous frame. Residuals:

- ``w_tip * (p_pad - target)`` per fingertip pad;
- ``w_rot * log(R_palm R_target^T)`` palm orientation against the human wrist (mapped by M);
- ``w_palm * (p_palm_center - human palm centre)`` (weak);
- ``w_rest * (q - q_rest)`` (weak; strong on an arm-side wrist) and ``w_smooth * (q - q_prev)``;
- ``w_couple * (q_distal - q_middle)`` on tendon-coupled joints;
- ``w_clear * (dist - clearance)`` for every hand geom closer than its clearance to the object or
  the table (a pad whose finger touches the object in the human motion may sink ``sink[k]``
  into it, for the contact-aware targets; set :attr:`FrameIK.sink` per frame).

Joint ranges are hard: hinges are clamped after every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hoisynth.sim.robots import RobotHand, kinematic_spec

__all__ = ["FrameIK", "IKWeights", "quat_of", "rotvec_of"]


@dataclass
class IKWeights:
    """Weights and solver settings (lengths in the robot-scale world's metres)."""

    tip: float = 1.0
    rot: float = 0.15
    palm: float = 0.15
    rest: float = 0.005
    smooth: float = 0.02
    couple: float = 0.05
    clear: float = 2.0
    clearance: float = 0.002
    probe: float = 0.02
    damping: float = 1e-4
    iters_first: int = 150
    iters: int = 12
    step_tol: float = 1e-5


def rotvec_of(rot: np.ndarray) -> np.ndarray:
    """(3,) rotation vector of a (3, 3) rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot).reshape(-1))
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def quat_of(rot: np.ndarray) -> np.ndarray:
    """(4,) quaternion (w, x, y, z) of a (3, 3) rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot).reshape(-1))
    return q


class FrameIK:
    """IK model and solver for one robot hand (one side)."""

    def __init__(
        self,
        robot: RobotHand,
        vertices: np.ndarray | None,
        weights: IKWeights,
        parts: list[np.ndarray] | None = None,
        moving_tables: int = 0,
    ):
        self.robot, self.w = robot, weights
        spec = kinematic_spec(robot)
        for g in spec.geoms:
            if g.contype or g.conaffinity:
                g.contype, g.conaffinity = 1, 0
        excluded = set(robot.table_exclude)
        self.with_object = vertices is not None
        if self.with_object:
            body = spec.worldbody.add_body(name="ik_object", mocap=True)
            shapes = [vertices] if not parts else parts
            for k, pts in enumerate(shapes):
                name = "ik_object" if k == 0 else f"ik_object{k}"
                spec.add_mesh(name=name, uservert=np.asarray(pts, float).ravel().tolist())
                body.add_geom(
                    name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name,
                    contype=0, conaffinity=1, margin=weights.probe, group=5,
                )  # fmt: skip
            spec.worldbody.add_geom(
                name="ik_table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[2, 2, 0.05],
                pos=[0, 0, -0.05], contype=0, conaffinity=1, margin=weights.probe, group=5,
            )  # fmt: skip
            for b in excluded:
                spec.add_exclude(bodyname1=b, bodyname2="world")
            for k in range(moving_tables):  # the table as seen from another frame (grasp.py)
                body = spec.worldbody.add_body(name=f"ik_table{k}", mocap=True, pos=[0, 0, -10])
                body.add_geom(
                    name=f"ik_table{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[2, 2, 0.05],
                    pos=[0, 0, -0.05], contype=0, conaffinity=1, margin=weights.probe, group=5,
                )  # fmt: skip
                for b in excluded:
                    spec.add_exclude(bodyname1=b, bodyname2=f"ik_table{k}")
        m = self.model = spec.compile()
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
        self.data = mujoco.MjData(m)
        self.tip_sites = [m.site(f"tip_{t.finger}").id for t in robot.tips]
        self.palm_site = m.site("palm_center").id
        self.palm_body = m.body(robot.palm_body).id
        hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
        self.joint_names = [m.joint(j).name for j in hinges]
        self.qadr = np.array([m.jnt_qposadr[j] for j in hinges])
        self.dadr = np.array([m.jnt_dofadr[j] for j in hinges])
        self.lo, self.hi = m.jnt_range[hinges, 0].copy(), m.jnt_range[hinges, 1].copy()
        rest = np.clip(0.2, self.lo, self.hi)
        wrist = np.isin(self.joint_names, robot.wrist_joints)
        self.q_rest = np.where(wrist, np.clip(0.0, self.lo, self.hi), rest)
        self.rest_w = np.where(wrist, 20.0, 1.0)
        idx = {n: i for i, n in enumerate(self.joint_names)}
        self.pairs = [(idx[a], idx[b]) for a, b in robot.coupled]
        if self.with_object:
            self.mocap = int(m.body_mocapid[m.body("ik_object").id])
            self.object_geom = m.geom("ik_object").id
            self.table_geom = m.geom("ik_table").id
            self.table_mocaps = [int(m.body_mocapid[m.body(f"ik_table{k}").id])
                                 for k in range(moving_tables)]  # fmt: skip
            self.is_env = np.zeros(m.ngeom, bool)
            self.is_env[[self.table_geom] + [m.geom(f"ik_table{k}").id
                                             for k in range(moving_tables)]] = True  # fmt: skip
            self.is_object = m.geom_bodyid == m.body("ik_object").id
            tip_of_body = {m.body(t.body).id: k for k, t in enumerate(robot.tips)}
            self.pad_of = np.array([tip_of_body.get(int(m.geom_bodyid[g]), -1)
                                    for g in range(m.ngeom)])  # fmt: skip
        self.sink = np.zeros(len(robot.tips))  # per pad, how deep it may sink this frame
        self.m_rot = robot.human_to_robot()

    # ---------------------------------------------------------------- state helpers
    def initial_qpos(self, palm_pos: np.ndarray, palm_rot: np.ndarray) -> np.ndarray:
        """(nq,) a start: hinges at rest, root placed so the palm centre and frame match."""
        m, d = self.model, self.data
        q = np.zeros(m.nq)
        q[3] = 1.0
        q[self.qadr] = self.q_rest
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        r_root = d.xmat[m.body(self.robot.root_body).id].reshape(3, 3)
        r_palm = d.xmat[self.palm_body].reshape(3, 3)
        # root rotation giving the palm its target frame (root is at identity here)
        r_new = palm_rot @ r_palm.T @ r_root
        c_local = d.site_xpos[self.palm_site].copy()  # palm centre with the root at the origin
        q[3:7] = quat_of(r_new)
        q[:3] = palm_pos - r_new @ c_local
        return q

    def set_object(self, pos: np.ndarray, rot: np.ndarray) -> None:
        if self.with_object:
            self.data.mocap_pos[self.mocap] = pos
            self.data.mocap_quat[self.mocap] = quat_of(rot)

    def clearances(self, q: np.ndarray) -> list[tuple[int, float, np.ndarray, np.ndarray, int]]:
        """Hand geom pairs within the probe: (hand geom, dist, point, normal away, other)."""
        m, d = self.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        if not self.with_object:
            return []
        mujoco.mj_collision(m, d)
        out = []
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            n = np.asarray(c.frame[:3])  # from geom1 to geom2
            if self.is_env[g1] or self.is_object[g1]:
                out.append((g2, float(c.dist), np.asarray(c.pos), n, g1))
            else:
                out.append((g1, float(c.dist), np.asarray(c.pos), -n, g2))
        return out

    # ---------------------------------------------------------------- residuals
    def _residuals(self, q, tips, palm_rot, palm_pos, q_prev):
        m, d, w = self.model, self.data, self.w
        pairs = self.clearances(q)
        rows, jacs = [], []
        jp = np.zeros((3, m.nv))
        for k, sid in enumerate(self.tip_sites):
            mujoco.mj_jacSite(m, d, jp, None, sid)
            rows.append(w.tip * (d.site_xpos[sid] - tips[k]))
            jacs.append(w.tip * jp.copy())
        jr = np.zeros((3, m.nv))
        mujoco.mj_jacBody(m, d, None, jr, self.palm_body)
        rows.append(w.rot * rotvec_of(d.xmat[self.palm_body].reshape(3, 3) @ palm_rot.T))
        jacs.append(w.rot * jr)
        mujoco.mj_jacSite(m, d, jp, None, self.palm_site)
        rows.append(w.palm * (d.site_xpos[self.palm_site] - palm_pos))
        jacs.append(w.palm * jp.copy())
        nh = len(self.qadr)
        sel = np.zeros((nh, m.nv))
        sel[np.arange(nh), self.dadr] = 1.0
        qh = q[self.qadr]
        rows.append(w.rest * self.rest_w * (qh - self.q_rest))
        jacs.append(w.rest * self.rest_w[:, None] * sel)
        if q_prev is not None:
            rows.append(w.smooth * (qh - q_prev[self.qadr]))
            jacs.append(w.smooth * sel)
        for a, b in self.pairs:
            rows.append(np.array([w.couple * (qh[a] - qh[b])]))
            jacs.append(w.couple * (sel[a] - sel[b])[None])
        for geom, dist, point, normal, other in pairs:
            want = w.clearance
            if self.is_object[other] and self.pad_of[geom] >= 0:
                want = min(want, -self.sink[self.pad_of[geom]])
            if dist >= want:
                continue
            mujoco.mj_jac(m, d, jp, None, point, int(m.geom_bodyid[geom]))
            # moving the hand point along `normal` (away from the other geom) grows dist
            rows.append(np.array([w.clear * (dist - want)]))
            jacs.append(w.clear * (normal @ jp)[None])
        return np.concatenate(rows), np.concatenate(jacs, 0)

    def solve(self, q, tips, palm_rot, palm_pos, q_prev, iters):
        """One frame: returns the new (nq,) qpos. Shapes: tips (K, 3), palm_rot (3, 3)."""
        return self.least_squares(
            q,
            lambda x: self._residuals(x, tips, palm_rot, palm_pos, q_prev),
            iters,
            self.w.damping,
            self.w.step_tol,
        )

    def least_squares(self, q, residuals, iters: int, damping: float, step_tol: float):
        """Levenberg-Marquardt on ``residuals(q) -> (e, J)`` (J: (R, nv)), stepping on the
        model's configuration manifold and clipping the hand joints to their ranges; returns
        the best (nq,) qpos found."""
        m = self.model
        lam = damping
        e, jac = residuals(q)
        cost = float(e @ e)
        eye = np.eye(m.nv)
        for _ in range(iters):
            dq = -np.linalg.solve(jac.T @ jac + lam * eye, jac.T @ e)
            qn = q.copy()
            mujoco.mj_integratePos(m, qn, dq, 1.0)
            qn[self.qadr] = np.clip(qn[self.qadr], self.lo, self.hi)
            en, jn = residuals(qn)
            cn = float(en @ en)
            if cn < cost:
                q, e, jac, cost = qn, en, jn, cn
                lam = max(lam * 0.3, 1e-7)
                if np.linalg.norm(dq) < step_tol:
                    break
            else:
                lam *= 10.0
                if lam > 1e3:
                    break
        return q
