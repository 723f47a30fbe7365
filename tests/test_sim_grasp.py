"""hoisynth.sim.grasp: robot grasps synthesised at the holding frames (``--grasp synth``)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.sim.grasp import GraspConfig, opposing, synthesize_grasps
from hoisynth.sim.ik import FrameIK, IKWeights
from hoisynth.sim.motion import FINGER_ORDER, FingerContacts, HumanMotion
from hoisynth.sim.retarget import Retargeting, RobotTrajectory
from hoisynth.sim.robots import load_robot


def _sphere_case(fingers, near_mm=8.0, shift=(0.0, 0.0, 0.0), frames=3):
    """An Allegro pose and a sphere whose surface is ``near_mm`` from the pads of ``fingers``.

    The sphere sits between the two pads (``shift`` 0: they face each other across it) or
    ``shift`` to one side (both pads above one face). The "person's" skin contacts say the two
    fingers are ``near_mm`` off the surface; the object rises 2 cm per frame (frames 1.. lifted).
    """
    robot = load_robot("allegro", "right")
    ik = FrameIK(robot, None, IKWeights())
    q = np.zeros(ik.model.nq)
    q[2], q[3] = 0.3, 1.0
    q[ik.qadr] = ik.lo + 0.5 * (ik.hi - ik.lo)
    ik.clearances(q)
    tips = zip(robot.tips, ik.tip_sites, strict=True)
    pads = {t.finger: ik.data.site_xpos[s].copy() for t, s in tips}
    a, b = pads[fingers[0]], pads[fingers[1]]
    centre = 0.5 * (a + b) + np.asarray(shift)
    radius = float(np.linalg.norm(a - centre)) - near_mm * 1e-3
    sphere = trimesh.creation.icosphere(3, radius)
    rise = np.c_[np.zeros((frames, 2)), 0.02 * np.arange(frames)]
    eye = np.repeat(np.eye(3)[None], frames, 0)
    dist = np.full((frames, 5), np.inf)
    point, normal = np.zeros((frames, 5, 3)), np.zeros((frames, 5, 3))
    for f in fingers:
        k = FINGER_ORDER.index(f)
        u = (pads[f] - centre) / np.linalg.norm(pads[f] - centre)
        dist[:, k] = np.linalg.norm(pads[f] - centre) - radius
        point[:, k], normal[:, k] = radius * u, u
    motion = HumanMotion(
        fps=30.0, keypoints={"right": np.zeros((frames, 21, 3))}, wrist_rot={"right": eye},
        object_pos=centre + rise, object_rot=eye, vertices=np.asarray(sphere.vertices),
        faces=np.asarray(sphere.faces), sides=["right"],
        contacts={"right": FingerContacts(dist, point, normal)},
    )  # fmt: skip
    track = RobotTrajectory(
        "allegro", "right", ik.joint_names, np.repeat(q[None, ik.qadr], frames, 0),
        q[None, :3] + rise, np.repeat(q[None, 3:7], frames, 0), np.zeros((frames, 4)),
        np.zeros((frames, 4)), np.zeros(frames), np.zeros(frames),
    )  # fmt: skip
    return motion, Retargeting("allegro", 1.0, 30.0, {"right": track}), ik, centre, radius


def test_opposing_pairs_known_geometry():
    pos = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.0, 0.03, 0]])
    inward = np.array([[1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0]])
    ok = opposing(np.zeros(3), pos, inward, np.cos(np.radians(60)), 0.005)
    assert ok[0, 1] and ok[1, 0]  # a pinch across the object
    assert not ok[0, 2]  # side by side, both pressing +x
    assert ok[1, 2]  # 31 degrees off the line: inside a 60-degree cone
    assert not opposing(np.zeros(2), pos[:2], inward[:2], np.cos(np.radians(20)), 0.06).any()


def test_pinch_grasp_presses_both_pads_onto_the_sphere():
    motion, traj, ik, centre, radius = _sphere_case(("thumb", "index"))
    cfg = GraspConfig(blend_s=0.03)
    out, report = synthesize_grasps(motion, traj, cfg)
    (g,) = report.grasps
    assert g.accepted, g.reason
    assert g.fingers == ["thumb", "index"] and g.key == 1
    assert g.shift <= cfg.max_shift and g.turn_deg <= cfg.max_turn_deg
    q = g.qpos.copy()
    q[:3] -= motion.object_pos[g.key] - centre
    ik.clearances(q)
    pads = ik.data.site_xpos[ik.tip_sites]
    depth = np.linalg.norm(pads - centre, axis=1) - radius  # > 0 outside
    assert -cfg.squeeze - 0.0015 <= depth[0] <= 0.001, depth  # thumb pad at the surface
    assert -cfg.squeeze - 0.0015 <= depth[1] <= 0.001, depth  # index pad at the surface
    assert depth[2] > 0.01 and depth[3] > 0.01  # middle and ring left off the object
    inward = (centre - pads[:2]) / np.linalg.norm(centre - pads[:2], axis=1, keepdims=True)
    assert float(inward[0] @ inward[1]) < -0.3  # opposing normals
    tr0, tr1 = traj.hands["right"], out.hands["right"]
    unused = [i for i, n in enumerate(ik.joint_names) if n[:2] in ("mf", "rf")]
    np.testing.assert_allclose(tr1.joints[:, unused], tr0.joints[:, unused])
    assert not np.allclose(tr1.joints[1], tr0.joints[1])  # the window tracks the grasp


def test_fingers_on_one_face_and_an_opened_hand_get_no_grasp():
    motion, traj, _ik, _c, _r = _sphere_case(("index", "middle"), shift=(0.07, 0.0, 0.0))
    out, report = synthesize_grasps(motion, traj, GraspConfig(blend_s=0.03))
    assert [g.reason for g in report.grasps] == ["no opposing contacts"]
    np.testing.assert_array_equal(out.hands["right"].joints, traj.hands["right"].joints)
    flat, traj, _ik, _c, _r = _sphere_case(("thumb", "index"))
    flat.finger_bend = {"right": np.zeros((3, 5))}  # the opened hand: every finger flat
    out, report = synthesize_grasps(flat, traj, GraspConfig(blend_s=0.03))
    assert [g.reason for g in report.grasps] == ["no bent finger near the surface"]
    np.testing.assert_array_equal(out.hands["right"].joints, traj.hands["right"].joints)
    flat.finger_bend = {"right": np.full((3, 5), 0.3)}  # bent: the pinch comes back
    assert synthesize_grasps(flat, traj, GraspConfig(blend_s=0.03))[1].grasps[0].accepted
    far, traj, _ik, _c, _r = _sphere_case(("thumb", "index"), near_mm=30.0)
    out, report = synthesize_grasps(far, traj, GraspConfig(blend_s=0.03))
    assert not any(g.accepted for g in report.grasps)
    np.testing.assert_array_equal(out.hands["right"].joints, traj.hands["right"].joints)
    np.testing.assert_array_equal(out.hands["right"].root_pos, traj.hands["right"].root_pos)


@pytest.mark.parametrize("argv", [["simulate", "x.npz"], ["bench", "sim", "--data", "x"]])
def test_unknown_grasp_mode_is_one_line(argv):
    result = CliRunner().invoke(app, [*argv, "--grasp", "weld"])
    assert result.exit_code == 2
    assert "unknown grasp mode 'weld'; pass --grasp synth or replay" in result.output
