"""The MuJoCo scene: a table, the object as a free body, and one or two robot hands.

- Table: a 2 m x 2 m box with its top at z = 0 (a large table, so a knocked object is seen as
  displaced rather than lost off an edge).
- Object: one free body. MuJoCo collides a mesh through its convex hull, which fills a mug's
  handle hole or cavity; built-in objects that are not convex therefore collide through their
  shipped convex decomposition (:mod:`hoisynth.sim.decompose`: one convex mesh geom per part,
  mass shared by part volume), other meshes through their hull. Mass: ``density`` times the *real-size* mesh volume, clipped to
  ``mass_range``; inertia from the (scaled) shape. Friction ``friction``, ``condim`` 4 (torsional).
- Hands: each robot attached under the prefix ``<side>/``; its root has a free joint welded to a
  mocap body (``<side>/target``) that follows the retargeted root pose. The weld acts between the
  hand and the world only; hand and object interact through contacts and friction alone. Hand bodies
  are gravity-compensated; the fingers' position actuators track the retargeted joints (tendon
  actuators the sum of their joints).
- Collisions: hand geoms (contype 2, conaffinity 0) collide with the object and the table
  (contype 1, conaffinity 3) but not with themselves or the other hand, as in the retargeting.
- Solver: ``implicitfast`` (the Allegro's stiff position servos with zero joint damping blow up
  under Euler within a few steps), elliptic friction cones, ``impratio`` 10, 2 ms steps, and 3
  no-slip iterations (without them soft contacts let a held object creep out of a grasp: on a
  17-sequence one-hand scan, Allegro, 1 trial, SR 18 % without, 29 % with).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from hoisynth.sim.robots import RobotHand, kinematic_spec

__all__ = ["Scene", "SceneConfig", "build_scene"]


@dataclass
class SceneConfig:
    """Physical settings (lengths in the robot-scale world's metres, except ``density``)."""

    timestep: float = 0.002
    integrator: str = "implicitfast"
    impratio: float = 10.0
    noslip_iterations: int = 3
    density: float = 400.0  # kg/m^3 of the real-size object
    mass_range: tuple[float, float] = (0.03, 0.5)
    friction: float = 2.0  # sliding friction of the object against anything (hand, table)
    table_friction: float = 0.5
    weld_solref: tuple[float, float] = (0.004, 1.0)


@dataclass
class HandHandles:
    """Indices of one hand inside the compiled scene."""

    side: str
    robot: RobotHand
    mocap: int
    root_body: int
    qpos_root: int
    geoms: np.ndarray
    qpos_joints: np.ndarray
    # actuator -> (indices into the trajectory's joint vector, coefficients)
    actuators: list[tuple[int, list[int], list[float]]] = field(default_factory=list)
    # finger -> (actuator indices closing it, contact geoms of that finger)
    fingers: dict[str, tuple[list[int], np.ndarray]] = field(default_factory=dict)


@dataclass
class Scene:
    """A compiled scene and where things are in it."""

    model: mujoco.MjModel
    object_body: int
    object_qpos: int
    object_geoms: np.ndarray
    table_geom: int
    hands: list[HandHandles]
    nominal_mass: float
    #: geom id -> 0 other, 1 object, 2 table, 3 + k hand k
    geom_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


def _object_mass(vertices: np.ndarray, faces: np.ndarray, scale: float, cfg: SceneConfig) -> float:
    import trimesh

    mesh = trimesh.Trimesh(vertices / scale, faces, process=False)
    volume = abs(float(mesh.volume)) if mesh.is_volume else float(mesh.convex_hull.volume)
    return float(np.clip(cfg.density * volume, *cfg.mass_range))


def _hull_volume(points: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    try:
        return max(float(ConvexHull(points).volume), 1e-12)
    except Exception:  # flat or degenerate part
        return 1e-12


def build_scene(
    robots: dict[str, RobotHand],
    joint_names: dict[str, list[str]],
    vertices: np.ndarray,
    faces: np.ndarray,
    world_scale: float,
    cfg: SceneConfig,
    parts: list[np.ndarray] | None = None,
) -> Scene:
    """Compile the scene for the hands in ``robots`` (side -> robot) and the scaled object mesh.

    ``joint_names`` gives, per side, the order of the trajectory's joint vector; ``parts`` are
    convex parts (scaled, object frame) to collide instead of the mesh's hull.
    """
    s = mujoco.MjSpec()
    s.option.timestep = cfg.timestep
    s.option.integrator = getattr(mujoco.mjtIntegrator, "mjINT_" + cfg.integrator.upper())
    s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    s.option.impratio = cfg.impratio
    s.option.noslip_iterations = int(cfg.noslip_iterations)
    s.worldbody.add_light(pos=[0, -0.6, 1.5], dir=[0, 0.4, -1], diffuse=[0.8, 0.8, 0.8])
    s.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[1.0, 1.0, 0.02], pos=[0, 0, -0.02],
        friction=[cfg.table_friction, 0.005, 0.0001], rgba=[0.6, 0.5, 0.4, 1],
        contype=1, conaffinity=3,
    )  # fmt: skip
    mass = _object_mass(vertices, faces, world_scale, cfg)
    body = s.worldbody.add_body(name="object")
    body.add_freejoint(name="object")
    shapes = [np.asarray(vertices, float)] if not parts else [np.asarray(p, float) for p in parts]
    weights = np.array([_hull_volume(p) for p in shapes])
    weights = weights / weights.sum()
    for k, (pts, w) in enumerate(zip(shapes, weights, strict=True)):
        name = "object" if k == 0 else f"object_part{k}"
        s.add_mesh(name=name, uservert=pts.ravel().tolist())
        body.add_geom(
            name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, mass=float(mass * w),
            friction=[cfg.friction, 0.01, 0.0001], condim=4, rgba=[0.2, 0.6, 0.9, 1],
            contype=1, conaffinity=3,
        )  # fmt: skip
    for side, robot in robots.items():
        hand = kinematic_spec(robot)
        for j in hand.joints:
            if j.type == mujoco.mjtJoint.mjJNT_HINGE:
                j.armature = max(float(j.armature), robot.armature)
        for g in hand.geoms:  # hands touch the object and table, never themselves or each other
            if g.contype or g.conaffinity:
                g.contype, g.conaffinity = 2, 0
        frame = s.worldbody.add_frame()
        frame.attach_body(hand.body(robot.root_body), f"{side}/", "")
        s.worldbody.add_body(name=f"{side}/target", mocap=True)
        eq = s.add_equality(
            name=f"{side}/weld", type=mujoco.mjtEq.mjEQ_WELD, name1=f"{side}/target",
            name2=f"{side}/{robot.root_body}", objtype=mujoco.mjtObj.mjOBJ_BODY,
        )  # fmt: skip
        eq.data[:] = 0.0
        eq.data[6] = 1.0  # relative pose: identity quaternion (else it is taken from qpos0)
        eq.data[10] = 1.0  # torque scale
        eq.solref = list(cfg.weld_solref)
        for b in robot.table_exclude:
            s.add_exclude(bodyname1=f"{side}/{b}", bodyname2="world")
    for b in s.bodies:
        if "/" in b.name and not b.name.endswith("/target"):
            b.gravcomp = 1.0
    m = s.compile()
    geom_kind = np.zeros(m.ngeom, int)
    obj_body = m.body("object").id
    geom_kind[m.geom_bodyid == obj_body] = 1
    geom_kind[m.geom("table").id] = 2
    hands = []
    for k, (side, robot) in enumerate(robots.items()):
        hands.append(_handles(m, side, robot, joint_names[side], geom_kind, 3 + k))
    return Scene(
        model=m,
        object_body=obj_body,
        object_qpos=int(m.jnt_qposadr[m.joint("object").id]),
        object_geoms=np.where(geom_kind == 1)[0],
        table_geom=int(m.geom("table").id),
        hands=hands,
        nominal_mass=mass,
        geom_kind=geom_kind,
    )


def _handles(
    m: mujoco.MjModel,
    side: str,
    robot: RobotHand,
    names: list[str],
    geom_kind: np.ndarray,
    kind: int,
) -> HandHandles:
    pre = f"{side}/"
    index = {n: i for i, n in enumerate(names)}
    bodies = [b for b in range(m.nbody) if m.body(b).name.startswith(pre)]
    bodies = [b for b in bodies if not m.body(b).name.endswith("/target")]
    hand_geoms = np.where(np.isin(m.geom_bodyid, bodies))[0]
    collide = hand_geoms[(m.geom_contype[hand_geoms] != 0) | (m.geom_conaffinity[hand_geoms] != 0)]
    geom_kind[collide] = kind
    for a in range(m.nu):
        if not m.actuator(a).name.startswith(pre):
            continue
        if robot.finger_kv is not None and m.actuator_biasprm[a, 2] != 0:
            m.actuator_biasprm[a, 2] = -robot.finger_kv
        if robot.force_limit is not None:
            m.actuator_forcelimited[a] = 1
            m.actuator_forcerange[a] = [-robot.force_limit, robot.force_limit]
        tid = int(m.actuator_trnid[a, 0])
        wrist = m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and (
            m.joint(tid).name.removeprefix(pre) in robot.wrist_joints
        )
        if robot.finger_kp_scale != 1.0 and not wrist:  # a stiffer position loop, same caps
            m.actuator_gainprm[a, 0] *= robot.finger_kp_scale
            m.actuator_biasprm[a, 1] *= robot.finger_kp_scale
    actuators = []
    joint_actuator = {}
    for a in range(m.nu):
        if not m.actuator(a).name.startswith(pre):
            continue
        tid = int(m.actuator_trnid[a, 0])
        if m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
            jn = m.joint(tid).name[len(pre) :]
            actuators.append((a, [index[jn]], [1.0]))
            joint_actuator[jn] = a
        elif m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_TENDON:
            adr, num = m.tendon_adr[tid], m.tendon_num[tid]
            jns = [m.joint(m.wrap_objid[w]).name[len(pre) :] for w in range(adr, adr + num)]
            actuators.append(
                (a, [index[j] for j in jns], [float(m.wrap_prm[w]) for w in range(adr, adr + num)])
            )
            for j in jns:
                joint_actuator[j] = a
    fingers = {}
    tip_bodies = {t.finger: t.body for t in robot.tips}
    for finger, joints in robot.flexion_joints.items():
        acts = sorted({joint_actuator[j] for j in joints if j in joint_actuator})
        geoms = np.zeros(0, int)
        if finger in tip_bodies:
            jid = [m.joint(pre + j).id for j in joints]
            fb = {int(m.jnt_bodyid[j]) for j in jid}
            fb.add(m.body(pre + tip_bodies[finger]).id)
            geoms = collide[np.isin(m.geom_bodyid[collide], list(fb))]
        fingers[finger] = (acts, geoms)
    root = m.body(pre + robot.root_body).id
    return HandHandles(
        side=side,
        robot=robot,
        mocap=int(m.body_mocapid[m.body(pre + "target").id]),
        root_body=root,
        qpos_root=int(m.jnt_qposadr[m.body_jntadr[root]]),
        geoms=collide,
        qpos_joints=np.array([m.jnt_qposadr[m.joint(pre + n).id] for n in names], int),
        actuators=actuators,
        fingers=fingers,
    )
