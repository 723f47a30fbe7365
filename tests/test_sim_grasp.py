"""hoisynth.sim.grasp: robot grasps synthesised at the holding frames (``--grasp synth``)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.sim.grasp import (
    GraspConfig,
    _antipodal_thumb,
    antipodal_point,
    opposing,
    synthesize_grasps,
)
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


def test_antipodal_point_picks_the_opposite_face_of_a_cube():
    cube = trimesh.creation.box((0.04, 0.04, 0.04))
    tri = np.asarray(cube.vertices)[np.asarray(cube.faces)]
    centres, normals = tri.mean(axis=1), np.asarray(cube.face_normals)
    p, inward = np.array([-0.02, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])  # a pad on the -x face
    cos60 = np.cos(np.radians(60))
    best = antipodal_point(centres, normals, p, inward, np.array([0.02, 0, 0]), 0.03, cos60)
    assert best is not None and normals[best] @ [1, 0, 0] > 0.99  # the +x face opposes it
    assert abs(centres[best][0] - 0.02) < 1e-9
    # the anchor's radius keeps only the +y face: its samples near the +x edge oppose within
    # 60-degree cones (cosines 0.8 and 0.6), none within 20 degrees
    side = antipodal_point(centres, normals, p, inward, np.array([0, 0.02, 0]), 0.01, cos60)
    assert side is not None and normals[side] @ [0, 1, 0] > 0.99 and centres[side][0] > 0
    cos20 = np.cos(np.radians(20))
    assert antipodal_point(centres, normals, p, inward, np.array([0, 0.02, 0]), 0.01, cos20) is None
    # the +x face masked out (e.g. below the table): within 20-degree cones none is left
    off = ~np.isclose(normals @ [1, 0, 0], 1.0)
    assert antipodal_point(centres, normals, p, inward, centres[best], 0.05, cos20) == best
    assert antipodal_point(centres, normals, p, inward, centres[best], 0.05, cos20, off) is None


def test_antipodal_thumb_opposes_a_hook_and_stays_above_the_table():
    motion, _traj, _ik, centre, radius = _sphere_case(("index", "middle"), shift=(0.07, 0, 0))
    cfg = GraspConfig(antipodal=True, antipodal_radius=0.05)
    c = motion.contacts["right"]
    local, outward = c.point[1].copy(), c.normal[1].copy()  # FINGER_ORDER == Allegro tips + pinky
    local, outward = local[:4], outward[:4]
    used, out, nrm = _antipodal_thumb(motion, [1, 2], local, outward, cfg, 1.0, 0)
    assert used == [0, 1, 2]  # the thumb the person did not use now opposes the two fingers
    mid = -outward[1:3].mean(axis=0)
    mid /= np.linalg.norm(mid)
    assert float(out[0] / radius @ mid) > 0.9  # on the far side, along their inward normal
    np.testing.assert_array_equal(out[1:], local[1:])
    # the same sphere resting on the table: the far side under the pads is below it
    low = motion.object_pos.copy()
    low[:, 2] = radius - out[0][2] - 0.001 + low[:, 2] - low[0, 2]
    motion.object_pos = low
    used2, out2, _ = _antipodal_thumb(motion, [1, 2], local, outward, cfg, 1.0, 0)
    if used2 == [0, 1, 2]:  # another opposing point above the table gap was found
        height = (motion.object_rot[0] @ out2[0] + low[0])[2]
        assert height > cfg.table_gap
    assert _antipodal_thumb(motion, [], local, outward, cfg, 1.0, 0)[0] == []  # opened hand
