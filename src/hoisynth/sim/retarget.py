"""Retarget a ``HOISequence``'s hands to a robot hand: joint trajectories plus diagnostics.

Pipeline per simulated hand (see :mod:`hoisynth.sim.ik` for the per-frame solver):

1. the motion is scaled into the robot-scale world (``world_scale``, default the robot's: Allegro
   1.6, Shadow 1.0);
2. fingertip targets are made contact-aware (:mod:`hoisynth.sim.targets`);
3. each frame is solved by damped least squares, warm-started from the previous one.

The output :class:`Retargeting` holds, per side, a :class:`RobotTrajectory`. File format
(``hoisynth retarget ... -o traj.npz``, written atomically, plain arrays): ``robot``,
``world_scale``, ``fps``, ``sides`` (JSON list) and per side ``<side>_joint_names`` (J,) str,
``<side>_joints`` (T, J), ``<side>_root_pos`` (T, 3), ``<side>_root_quat`` (T, 4) (w, x, y, z),
``<side>_tip_error`` (T, K), ``<side>_target_error`` (T, K), ``<side>_penetration`` (T,),
``<side>_wrist_error`` (T,), ``<side>_touching`` (T, K) bool. Lengths are robot-scale-world metres except the errors, which are
divided by ``world_scale`` back to the sequence's metres.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoisynth._io import atomic_save_npz
from hoisynth.errors import HoisynthError
from hoisynth.sim.ik import FrameIK, IKWeights, rotvec_of
from hoisynth.sim.motion import HumanMotion
from hoisynth.sim.robots import PALM_KEYPOINTS, RobotHand, load_robot
from hoisynth.sim.targets import contact_targets

__all__ = ["RetargetConfig", "Retargeting", "RobotTrajectory", "retarget", "retarget_hand"]


@dataclass
class RetargetConfig:
    """Retargeting settings. Lengths are in the sequence's metres (scaled with the world).

    Attributes:
        world_scale: robot-scale world factor (None: the robot's default).
        grip: inward push of contact-aware pad targets (None disables contact-aware targets
            altogether). Default 0: the pads aim at the surface and the simulator's grasp
            controller squeezes; a target inside the object makes the first finger to arrive
            strike it (11 N on a 30 g pyramid in a measured case) before the thumb opposes.
        near: a human finger whose distal-segment skin is closer than this to the surface
            touches it (see :mod:`hoisynth.sim.targets`).
        collide: clearance terms against the object and table.
        weights: solver weights (:class:`~hoisynth.sim.ik.IKWeights`).
    """

    world_scale: float | None = None
    grip: float | None = 0.0
    near: float = 0.01
    collide: bool = True
    weights: IKWeights = field(default_factory=IKWeights)


@dataclass
class RobotTrajectory:
    """One robot hand's retargeted motion (T frames, J hinge joints, K fingertip pads).

    Attributes:
        robot, side: which hand.
        joint_names: J hinge joint names in the model's order.
        joints: (T, J) joint angles (radians), inside the joint ranges.
        root_pos: (T, 3) root body position, robot-scale world metres.
        root_quat: (T, 4) root body orientation (w, x, y, z).
        tip_error: (T, K) pad distance to the human fingertip (sequence metres).
        target_error: (T, K) pad distance to its contact-aware target (sequence metres).
        penetration: (T,) deepest hand geom inside the object or table beyond what is allowed
            (pads may sink ``grip``), sequence metres, >= 0.
        wrist_error: (T,) palm orientation error against the mapped human wrist (radians).
        touching: (T, K) the human finger matched to pad k touches the object (its target is
            on the surface); the simulator's grasp controller closes such fingers to contact.
    """

    robot: str
    side: str
    joint_names: list[str]
    joints: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray
    tip_error: np.ndarray
    target_error: np.ndarray
    penetration: np.ndarray
    wrist_error: np.ndarray
    touching: np.ndarray | None = None

    def qpos(self) -> np.ndarray:
        """(T, 7 + J) kinematic-model qpos: root position, root quaternion, joints."""
        return np.concatenate([self.root_pos, self.root_quat, self.joints], axis=1)


@dataclass
class Retargeting:
    """All simulated hands of one sequence."""

    robot: str
    world_scale: float
    fps: float
    hands: dict[str, RobotTrajectory]

    def summary(self) -> dict[str, float]:
        """Mean/p95 fingertip error (mm), max penetration (mm), mean wrist error (degrees)."""
        if not self.hands:
            return {}
        tip = np.concatenate([h.tip_error.ravel() for h in self.hands.values()])
        tgt = np.concatenate([h.target_error.ravel() for h in self.hands.values()])
        pen = np.concatenate([h.penetration for h in self.hands.values()])
        rot = np.concatenate([h.wrist_error for h in self.hands.values()])
        return {
            "tip_error_mm_mean": float(tip.mean() * 1e3),
            "tip_error_mm_p95": float(np.percentile(tip, 95) * 1e3),
            "target_error_mm_mean": float(tgt.mean() * 1e3),
            "penetration_mm_max": float(pen.max() * 1e3),
            "wrist_error_deg_mean": float(np.degrees(rot.mean())),
        }

    def save(self, path: str | Path) -> None:
        arrays: dict[str, np.ndarray] = {
            "robot": np.array(self.robot),
            "world_scale": np.array(self.world_scale),
            "fps": np.array(self.fps),
            "sides": np.array(json.dumps(list(self.hands))),
        }
        for side, h in self.hands.items():
            arrays[f"{side}_joint_names"] = np.array(h.joint_names)
            for key in ("joints", "root_pos", "root_quat", "tip_error", "target_error",
                        "penetration", "wrist_error"):  # fmt: skip
                arrays[f"{side}_{key}"] = np.asarray(getattr(h, key))
            if h.touching is not None:
                arrays[f"{side}_touching"] = np.asarray(h.touching, bool)
        atomic_save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Retargeting:
        p = Path(path)
        if not p.is_file():
            raise HoisynthError(f"{p}: no such retargeting file; write one with hoisynth retarget")
        try:
            with np.load(p, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            sides = json.loads(str(data["sides"]))
            hands = {
                s: RobotTrajectory(
                    robot=str(data["robot"]),
                    side=s,
                    joint_names=[str(n) for n in data[f"{s}_joint_names"]],
                    **{
                        k: data[f"{s}_{k}"]
                        for k in (
                            "joints",
                            "root_pos",
                            "root_quat",
                            "tip_error",
                            "target_error",
                            "penetration",
                            "wrist_error",
                        )
                    },
                    touching=data.get(f"{s}_touching"),
                )  # fmt: skip
                for s in sides
            }
            return cls(str(data["robot"]), float(data["world_scale"]), float(data["fps"]), hands)
        except (KeyError, ValueError, OSError) as e:
            raise HoisynthError(
                f"{p}: not a retargeting file ({e}); write one with hoisynth retarget"
            ) from None


def retarget_hand(
    robot: RobotHand, motion: HumanMotion, side: str, config: RetargetConfig, scale: float
) -> RobotTrajectory:
    """Retarget one hand of an already world-scaled ``motion`` (``scale`` only for units)."""
    w = IKWeights(**vars(config.weights))
    w.clearance *= scale
    ik = FrameIK(robot, motion.vertices if config.collide else None, w, motion.parts)
    kp = motion.keypoints[side]
    T = kp.shape[0]
    if config.grip is None:
        targets = kp[:, robot.tip_keypoints]
        sink = np.zeros(targets.shape[:2])
        touching = np.zeros(targets.shape[:2], bool)
    else:
        targets, touching = contact_targets(
            motion, side, robot.tip_keypoints, config.grip * scale, config.near * scale
        )
        sink = touching * (config.grip + 0.002) * scale
    palm_rot = motion.wrist_rot[side] @ ik.m_rot
    palm_pos = kp[:, list(PALM_KEYPOINTS)].mean(axis=1)
    qs = np.zeros((T, ik.model.nq))
    q = ik.initial_qpos(palm_pos[0], palm_rot[0])
    prev = None
    for t in range(T):
        ik.set_object(motion.object_pos[t], motion.object_rot[t])
        ik.sink = sink[t]
        iters = w.iters_first if t == 0 else w.iters
        q = ik.solve(q, targets[t], palm_rot[t], palm_pos[t], prev, iters)
        qs[t] = prev = q
    tip_err = np.zeros((T, len(robot.tips)))
    tgt_err = np.zeros_like(tip_err)
    pen = np.zeros(T)
    rot_err = np.zeros(T)
    d = ik.data
    for t in range(T):
        ik.set_object(motion.object_pos[t], motion.object_rot[t])
        pairs = ik.clearances(qs[t])
        pads = d.site_xpos[ik.tip_sites]
        tip_err[t] = np.linalg.norm(pads - kp[t, robot.tip_keypoints], axis=1)
        tgt_err[t] = np.linalg.norm(pads - targets[t], axis=1)
        rot_err[t] = np.linalg.norm(rotvec_of(d.xmat[ik.palm_body].reshape(3, 3) @ palm_rot[t].T))
        worst = 0.0
        for geom, dist, _p, _n, other in pairs:
            pad = ik.pad_of[geom]
            allow = sink[t, pad] if (ik.is_object[other] and pad >= 0) else 0.0
            worst = max(worst, -(dist + allow))
        pen[t] = worst
    return RobotTrajectory(
        robot=robot.name,
        side=side,
        joint_names=list(ik.joint_names),
        joints=qs[:, ik.qadr],
        root_pos=qs[:, :3],
        root_quat=qs[:, 3:7],
        tip_error=tip_err / scale,
        target_error=tgt_err / scale,
        penetration=pen / scale,
        wrist_error=rot_err,
        touching=np.asarray(touching, bool),
    )


def retarget(motion: HumanMotion, robot: str, config: RetargetConfig | None = None) -> Retargeting:
    """Retarget every simulated hand of ``motion`` (sequence scale) to ``robot``."""
    config = config or RetargetConfig()
    robots = {s: load_robot(robot, s) for s in motion.sides}
    scale = config.world_scale or load_robot(robot, "right").world_scale
    world = motion.scaled(scale)
    hands = {s: retarget_hand(robots[s], world, s, config, scale) for s in motion.sides}
    return Retargeting(robot=robot, world_scale=scale, fps=motion.fps, hands=hands)
