"""Robot hands: the shipped MJCF models, their fingertip pads, palm frames and gains.

The model files are MuJoCo Menagerie MJCFs shipped under ``hoisynth/assets/robots/<robot>/``
(see ``SOURCE.md`` there): the Wonik Allegro V3 (BSD-2-Clause, 16 joints, four fingers) and the
Shadow Hand E3M5 (Apache-2.0, 24 joints, five fingers, a forearm with a 2-joint wrist). The shipped
XMLs have no free joint; :func:`kinematic_spec` adds one on the root body, so the first 7 entries
of a kinematic model's ``qpos`` are the root position (3) and quaternion (w, x, y, z).

Frames. For each robot and side we give, in the palm body's frame, the finger direction ``f``
(wrist to middle fingertip), the palm normal ``n`` (out of the palmar side) and the thumb-side
direction ``t``. OpenHand's and MANO's wrist frames have ``f = +x, n = +y, t = +z`` for the right
hand and ``f = -x, n = +y, t = +z`` for the left (a mirror image, so the left frame is
left-handed, as are the left robots' axes). :meth:`RobotHand.human_to_robot` is the rotation
``M`` with ``R_palm = R_wrist @ M``; both sides give a proper rotation (checked).

Scale. Allegro is about 1.6 times a human hand (knuckle to tip 0.15 m against 0.094 m), the Shadow
about human size. Retargeting and simulation therefore run in a *robot-scale world* whose lengths
are ``world_scale`` times the sequence's (object, track and keypoints scaled about the origin;
the object's mass stays that of the real-size object; every metric threshold scales too).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np

from hoisynth.errors import HoisynthError

__all__ = ["ROBOT_NAMES", "RobotHand", "kinematic_spec", "load_robot"]

#: Robots that ship with hoisynth.
ROBOT_NAMES: tuple[str, ...] = ("allegro", "shadow")

# OpenHand/MANO keypoint indices (hoisynth/hands/model_data.py KEYPOINT_NAMES).
_TIP = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}
PALM_KEYPOINTS = (0, 5, 9, 13, 17)  # wrist and the four MCPs: their mean is the palm centre


@dataclass(frozen=True)
class Fingertip:
    """A pad site on a robot fingertip and the human keypoint it follows.

    Attributes:
        finger: ``thumb``, ``index``, ``middle``, ``ring`` or ``pinky``.
        body: the robot's distal body the pad sits on.
        pos: (3,) pad position in that body's frame (metres, on the palmar surface).
        keypoint: index of the matched human keypoint (a fingertip) among the 21.
    """

    finger: str
    body: str
    pos: tuple[float, float, float]
    keypoint: int


@dataclass(frozen=True)
class RobotHand:
    """One robot hand (one side): model file and the facts retargeting and simulation need.

    Attributes:
        name: ``allegro`` or ``shadow``.
        side: ``right`` or ``left``.
        xml: path of the MJCF file.
        root_body: the body that gets the free joint (the hand's base).
        palm_body: the body whose orientation follows the human wrist.
        tips: fingertip pads, thumb first.
        palm_axes: (f, n, t) in the palm body frame (see the module docstring).
        palm_center: (3,) point of the palm body matched to the human palm centre.
        world_scale: default world scale (robot size / human size).
        finger_kv: velocity gain to set on position actuators that ship one (None: keep).
        force_limit: torque cap on finger actuators in N m (None: the model's own).
        finger_kp_scale: factor on the position gain (stiffness) of every finger actuator (not
            the wrist's); their torque caps are unchanged.
        armature: rotor inertia added to every finger joint in simulation (kg m^2). Without it
            the Allegro's stiff servos (kp 24 on links of ~1e-6 kg m^2) are unstable at 2 ms
            steps: implicit integration covers the velocity gain, not the position gain.
        table_exclude: bodies whose contacts with the table are ignored (a forearm).
        wrist_joints: names of arm-side wrist joints kept near zero by the retargeter.
        coupled: (distal, middle) joint-name pairs driven by one tendon (kept equal).
        flexion_joints: per finger, the joints a squeeze closes (positive is flexion).
        licence: licence of the model files.
    """

    name: str
    side: str
    xml: Path
    root_body: str
    palm_body: str
    tips: tuple[Fingertip, ...]
    palm_axes: tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]
    palm_center: tuple[float, float, float]
    world_scale: float
    finger_kv: float | None = None
    force_limit: float | None = None
    finger_kp_scale: float = 1.0
    armature: float = 0.0
    table_exclude: tuple[str, ...] = ()
    wrist_joints: tuple[str, ...] = ()
    coupled: tuple[tuple[str, str], ...] = ()
    flexion_joints: dict[str, tuple[str, ...]] = field(default_factory=dict)
    licence: str = ""

    @property
    def tip_keypoints(self) -> list[int]:
        """Indices of the human keypoints the pads follow, in :attr:`tips` order."""
        return [t.keypoint for t in self.tips]

    def human_to_robot(self) -> np.ndarray:
        """(3, 3) rotation M with ``R_palm = R_wrist @ M`` (human wrist frame to palm frame)."""
        human = np.eye(3) if self.side == "right" else np.diag([-1.0, 1.0, 1.0])
        robot = np.stack([np.asarray(a, float) for a in self.palm_axes], 1)
        m = human @ robot.T
        if not np.isclose(np.linalg.det(m), 1.0, atol=1e-6):
            raise HoisynthError(f"{self.name} {self.side}: palm axes do not give a rotation")
        return m


def _asset_dir(robot: str) -> Path:
    return Path(str(resources.files("hoisynth") / "assets" / "robots" / robot))


def _allegro(side: str) -> RobotHand:
    pad, thumb_pad = (0.011, 0.0, 0.026), (0.011, 0.0, 0.040)  # palmar (+x) side of the capsules
    tips = (
        Fingertip("thumb", "th_tip", thumb_pad, _TIP["thumb"]),
        Fingertip("index", "ff_tip", pad, _TIP["index"]),
        Fingertip("middle", "mf_tip", pad, _TIP["middle"]),
        Fingertip("ring", "rf_tip", pad, _TIP["ring"]),
    )
    flex = {f: (f"{p}j1", f"{p}j2", f"{p}j3") for f, p in (("index", "ff"), ("middle", "mf"))}
    flex.update(ring=("rfj1", "rfj2", "rfj3"), thumb=("thj2", "thj3"))
    return RobotHand(
        name="allegro",
        side=side,
        xml=_asset_dir("allegro") / f"{side}_hand.xml",
        root_body="palm",
        palm_body="palm",
        tips=tips,
        palm_axes=((0, 0, 1), (1, 0, 0), (0, 1, 0) if side == "right" else (0, -1, 0)),
        palm_center=(0.0, 0.0, -0.05),
        world_scale=1.6,
        finger_kv=0.3,  # shipped kv=8 against kp=24 lags by kv/kp = 0.33 s
        force_limit=1.0,  # the MJCF has none; the real hand gives ~0.7 N m
        armature=0.001,
        flexion_joints=flex,
        licence="BSD-2-Clause (SimLab; Wonik Allegro V3 via MuJoCo Menagerie)",
    )


def _shadow(side: str) -> RobotHand:
    p = "rh_" if side == "right" else "lh_"
    pad, thumb_pad = (0.0, -0.007, 0.020), (0.0, -0.0085, 0.020)  # palmar (-y) side of distals
    tips = (Fingertip("thumb", f"{p}thdistal", thumb_pad, _TIP["thumb"]),) + tuple(
        Fingertip(f, f"{p}{k}distal", pad, _TIP[f])
        for f, k in (("index", "ff"), ("middle", "mf"), ("ring", "rf"), ("pinky", "lf"))
    )
    fingers = (("index", "FF"), ("middle", "MF"), ("ring", "RF"), ("pinky", "LF"))
    flex = {f: (f"{p}{k}J3", f"{p}{k}J2", f"{p}{k}J1") for f, k in fingers}
    flex["thumb"] = (f"{p}THJ2", f"{p}THJ1")
    return RobotHand(
        name="shadow",
        side=side,
        xml=_asset_dir("shadow") / f"{side}_hand.xml",
        root_body=f"{p}forearm",
        palm_body=f"{p}palm",
        tips=tips,
        palm_axes=((0, 0, 1), (0, -1, 0), (1, 0, 0) if side == "right" else (-1, 0, 0)),
        palm_center=(0.0, 0.0, 0.04),
        world_scale=1.0,
        # Menagerie's servos (kp 0.4-1.5 N m/rad) are a soft tuning of the model, not the hand's
        # capability: at kp x1 an accepted grasp's servos use at most 45 % of their torque caps
        # while the object slips; x3 with the same caps also holds items 1 and 9 of the 20 test
        # items (docs/physics.md, session 8)
        finger_kp_scale=3.0,
        armature=0.0002,
        table_exclude=(f"{p}forearm",),
        wrist_joints=(f"{p}WRJ1", f"{p}WRJ2"),
        coupled=tuple((f"{p}{k}J1", f"{p}{k}J2") for _f, k in fingers),
        flexion_joints=flex,
        licence="Apache-2.0 (Shadow Robot Company; Shadow Hand E3M5 via MuJoCo Menagerie)",
    )


def load_robot(name: str, side: str = "right") -> RobotHand:
    """The robot hand ``name`` (``allegro`` or ``shadow``) for ``side`` (``right``/``left``)."""
    builders = {"allegro": _allegro, "shadow": _shadow}
    if name not in builders:
        raise HoisynthError(f"unknown robot {name!r}; pass --robot {' or '.join(ROBOT_NAMES)}")
    if side not in ("right", "left"):
        raise HoisynthError(f"unknown hand side {side!r}; use right or left")
    robot = builders[name](side)
    if not robot.xml.is_file():
        raise HoisynthError(f"robot model file {robot.xml} is missing; reinstall hoisynth")
    return robot


def kinematic_spec(robot: RobotHand) -> mujoco.MjSpec:
    """The robot's MJCF as an ``MjSpec`` with a free root joint, pad sites and a palm site.

    Sites: ``tip_<finger>`` on each pad and ``palm_center``. The free joint is named ``root``.
    """
    spec = mujoco.MjSpec.from_file(str(robot.xml))
    root = spec.body(robot.root_body)
    root.add_freejoint(name="root")
    for tip in robot.tips:
        spec.body(tip.body).add_site(
            name=f"tip_{tip.finger}", pos=list(tip.pos), size=[0.004, 0, 0]
        )
    spec.body(robot.palm_body).add_site(
        name="palm_center", pos=list(robot.palm_center), size=[0.004, 0, 0]
    )
    return spec
