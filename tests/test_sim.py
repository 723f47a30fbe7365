"""hoisynth.sim: robot models, retargeting, MuJoCo simulation, SR/HT, negative controls, CLI."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.errors import HoisynthError
from hoisynth.sim.controls import offset_hands, open_hands
from hoisynth.sim.ik import FrameIK, IKWeights
from hoisynth.sim.motion import human_motion, load_sequence
from hoisynth.sim.retarget import Retargeting
from hoisynth.sim.robots import ROBOT_NAMES, kinematic_spec, load_robot
from hoisynth.sim.simulate import SimConfig, simulate


def _lift_place(tiny_dataset):
    """The tiny dataset's one-hand lift_place sequence (a grasp that holds in simulation)."""
    index = json.loads((tiny_dataset / "index.json").read_text())
    for r in index["sequences"]:
        if r["action"] == "lift_place" and r["active_hands"] != "both":
            return load_sequence(tiny_dataset / r["file"])
    raise AssertionError("tiny dataset has no one-hand lift_place sequence")


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_robots_load_with_proper_palm_frames(name):
    for side in ("right", "left"):
        robot = load_robot(name, side)
        assert np.isclose(np.linalg.det(robot.human_to_robot()), 1.0)
        model = kinematic_spec(robot).compile()
        assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE  # added root joint
        assert all(model.site(f"tip_{t.finger}").id >= 0 for t in robot.tips)
    assert (load_robot(name).xml.parent / "LICENSE").is_file()
    assert (load_robot(name).xml.parent / "SOURCE.md").is_file()


def test_unknown_robot_is_one_line():
    with pytest.raises(HoisynthError, match="unknown robot 'nao'; pass --robot allegro or shadow"):
        load_robot("nao")


@pytest.mark.parametrize(("name", "side"), [("allegro", "right"), ("shadow", "left")])
def test_ik_recovers_poses_made_by_the_robot(name, side):
    """Fingertip pads and palm frame from the robot's own kinematics: recovered within 2 mm."""
    robot = load_robot(name, side)
    ik = FrameIK(robot, None, IKWeights(iters_first=200))
    base = np.random.default_rng(0).uniform(0.2, 0.6, len(ik.qadr))
    errors = []
    q_prev = None
    q = None
    for k in range(4):  # a smooth motion: ~0.015 rad per frame
        truth = np.zeros(ik.model.nq)
        truth[:3] = [0.1, -0.2, 0.3]
        truth[3:7] = [np.cos(0.3 + 0.01 * k), 0.0, np.sin(0.3 + 0.01 * k), 0.0]
        truth[ik.qadr] = ik.lo + (base + 0.01 * k) * (ik.hi - ik.lo)
        for a, b in ik.pairs:  # tendon-coupled joints move together
            truth[ik.qadr[a]] = truth[ik.qadr[b]]
        ik.clearances(truth)  # forward kinematics
        tips = ik.data.site_xpos[ik.tip_sites].copy()
        palm_rot = ik.data.xmat[ik.palm_body].reshape(3, 3).copy()
        palm_pos = ik.data.site_xpos[ik.palm_site].copy()
        if q is None:
            q = ik.initial_qpos(palm_pos, palm_rot)
        q = ik.solve(q, tips, palm_rot, palm_pos, q_prev, 200 if k == 0 else ik.w.iters)
        q_prev = q
        ik.clearances(q)
        errors.append(np.linalg.norm(ik.data.site_xpos[ik.tip_sites] - tips, axis=1).max())
    assert max(errors) < 0.002, errors


def test_ground_truth_holds_and_is_deterministic(tiny_dataset, tmp_path):
    seq = _lift_place(tiny_dataset)
    motion = human_motion(seq)
    config = SimConfig(trials=2, seed=5)
    first = simulate(motion, "allegro", config)
    second = simulate(motion, "allegro", config)
    assert first.sides == [seq.labels["active_hands"]]
    assert first.metrics.sr == 1.0 and first.metrics.sr_lift == 1.0
    assert first.metrics.ht_success_s > 1.0 and first.metrics.ht_share > 0.8
    assert first.trials[1].mass_scale != 1.0  # trial 1 is randomised, trial 0 nominal
    assert first.trials[0].mass_scale == 1.0
    assert first.retarget["target_error_mm_mean"] < 5.0
    assert first.as_dict()["trials"] == second.as_dict()["trials"]
    for a, b in zip(first.records, second.records, strict=True):
        np.testing.assert_array_equal(a.com, b.com)


def test_negative_controls_fail(tiny_dataset):
    seq = _lift_place(tiny_dataset)
    sides = human_motion(seq).sides
    config = SimConfig(trials=1)
    away = simulate(
        human_motion(offset_hands(seq, (0.0, 0.0, 0.10)), sides=sides), "allegro", config
    )
    opened = simulate(human_motion(open_hands(seq), sides=sides), "allegro", config)
    for result in (away, opened):
        assert result.sides == sides  # the hands were simulated, not dropped
        assert result.metrics.sr == 0.0 and result.metrics.sr_lift == 0.0
        assert result.metrics.ht_share < 0.1


def test_retarget_cli_writes_trajectory_and_refuses_bad_input(tiny_dataset, tmp_path):
    seq_path = tmp_path / "seq.npz"
    _lift_place(tiny_dataset).slice(30, 50).save(seq_path)
    out = tmp_path / "traj.npz"
    runner = CliRunner()
    ok = runner.invoke(app, ["retarget", str(seq_path), "--robot", "shadow", "-o", str(out)])
    assert ok.exit_code == 0, ok.output
    traj = Retargeting.load(out)
    hand = next(iter(traj.hands.values()))
    assert traj.robot == "shadow" and hand.joints.shape == (20, len(hand.joint_names))
    assert hand.joint_names[0].endswith("WRJ2") and hand.tip_error.shape == (20, 5)

    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    cases = [
        (["retarget", str(tmp_path / "none.npz"), "-o", str(out)], "no such sequence file"),
        (["retarget", str(seq_path), "--robot", "nao", "-o", str(out)], "unknown robot 'nao'"),
        (["retarget", str(bad), "-o", str(tmp_path / "t2.npz")], "HOISequence"),
        (["simulate", str(seq_path), "--trials", "0"], "--trials 0"),
        (["simulate", str(seq_path), "--render", str(tmp_path / "a.mp4")], "only .gif"),
    ]
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and message in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "t2.npz").exists()
    with pytest.raises(HoisynthError, match="not a retargeting file"):
        Retargeting.load(bad)


def _ramp_lag(
    robot_name: str, joint: str, feedforward: bool, kp_scale: float | None = None
) -> float:
    """Largest tracking error (rad) of ``joint`` while it closes 1.2 rad in 0.5 s, hand in the air
    (``kp_scale``: the robot's finger stiffness factor instead of its default)."""
    import dataclasses

    from hoisynth.sim.retarget import RobotTrajectory
    from hoisynth.sim.rollout import ControlConfig, run_trial
    from hoisynth.sim.scene import SceneConfig, build_scene

    robot = load_robot(robot_name, "right")
    if kp_scale is not None:
        robot = dataclasses.replace(robot, finger_kp_scale=kp_scale)
    names = FrameIK(robot, None, IKWeights()).joint_names
    box = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.0, 0.04)])
    scene = build_scene({"right": robot}, {"right": names}, box, np.zeros((0, 3), int), 1.0,
                        SceneConfig())  # fmt: skip
    T = 16
    joints = np.zeros((T, len(names)))
    k = names.index(joint)
    joints[:, k] = 1.2 * np.clip((np.arange(T) - 2) / 10.0, 0.0, 1.0)
    zeros = np.zeros((T, len(robot.tips)))
    track = RobotTrajectory(robot_name, "right", names, joints, np.tile([0.3, 0.3, 0.5], (T, 1)),
                            np.tile([1.0, 0, 0, 0], (T, 1)), zeros, zeros, np.zeros(T),
                            np.zeros(T), zeros.astype(bool))  # fmt: skip
    traj = Retargeting(robot_name, 1.0, 20.0, {"right": track})
    got = []
    qadr = scene.hands[0].qpos_joints[k]
    run_trial(scene, traj, np.zeros(3), np.eye(3), T, 0, 0,
              ControlConfig(feedforward=feedforward),
              on_frame=lambda t, d: got.append(d.qpos[qadr]))  # fmt: skip
    return float(np.abs(np.array(got) - joints[:, k]).max())


def test_feedforward_removes_the_shadow_servo_lag():
    """The Shadow's MJCF servos (kp 1, damping 0.05) trail a closing finger; the feed-forward
    of (kv + damping) / kp times the target velocity brings them onto it (measured at the MJCF's
    gains: the shipped ``finger_kp_scale`` 3 trails a third as much)."""
    lag = _ramp_lag("shadow", "rh_FFJ3", feedforward=False, kp_scale=1.0)
    fed = _ramp_lag("shadow", "rh_FFJ3", feedforward=True, kp_scale=1.0)
    assert lag > 0.08, lag
    assert fed < 0.5 * lag, (fed, lag)


def test_shadow_finger_servos_are_stiffer_with_the_same_torque_caps():
    """Finger actuators: kp 3 x the MJCF's (Menagerie's soft tuning), force caps unchanged; the
    wrist's and the Allegro's gains untouched."""
    from hoisynth.sim.scene import SceneConfig, build_scene

    box = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.0, 0.04)])
    for name, factor in (("shadow", 3.0), ("allegro", 1.0)):
        robot = load_robot(name, "right")
        names = FrameIK(robot, None, IKWeights()).joint_names
        m = build_scene({"right": robot}, {"right": names}, box, np.zeros((0, 3), int), 1.0,
                        SceneConfig()).model  # fmt: skip
        ref = kinematic_spec(robot).compile()  # the MJCF as shipped (plus a free joint)
        for a in range(ref.nu):
            got = m.actuator("right/" + ref.actuator(a).name).id
            wrist = "WRJ" in ref.actuator(a).name
            want = ref.actuator_gainprm[a, 0] * (1.0 if wrist else factor)
            assert m.actuator_gainprm[got, 0] == pytest.approx(want), ref.actuator(a).name
            assert m.actuator_biasprm[got, 1] == pytest.approx(-want), ref.actuator(a).name
            if name == "shadow":
                np.testing.assert_allclose(m.actuator_forcerange[got], ref.actuator_forcerange[a])


def test_squeeze_needs_contacts_that_press_against_each_other():
    """The grasp controller's closure check: two pads on opposite faces of a 4 cm box squeeze it,
    pads side by side on one face (an opened hand laid on it) do not; one pad of each hand on
    opposite faces is a two-hand squeeze, on the same face it is not."""
    from hoisynth.sim.rollout import _closing_pairs

    cos60 = float(np.cos(np.radians(60.0)))
    left, right = np.array([-0.02, 0.0, 0.02]), np.array([0.02, 0.0, 0.02])
    into_from_left, into_from_right = np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])
    pinch = _closing_pairs(np.array([0, 0]), np.stack([left, right]),
                           np.stack([into_from_left, into_from_right]), 2, cos60, 0.005)  # fmt: skip
    assert pinch.tolist() == [True, False, False]
    flat = _closing_pairs(np.array([0, 0, 0]), left + np.array([[0, -0.01, 0], [0, 0.01, 0],
                          [0, 0, 0.01]]), np.tile(into_from_left, (3, 1)), 2, cos60, 0.005)  # fmt: skip
    assert not flat.any()
    two = _closing_pairs(np.array([0, 1]), np.stack([left, right]),
                         np.stack([into_from_left, into_from_right]), 2, cos60, 0.005)  # fmt: skip
    assert two.tolist() == [False, False, True]
    # a pinch on a pyramid's faces tilted 30 degrees from vertical still closes within 60
    tilt = np.radians(30.0)
    n1, n2 = np.array([np.cos(tilt), 0, -np.sin(tilt)]), np.array([-np.cos(tilt), 0, -np.sin(tilt)])
    assert _closing_pairs(np.array([0, 0]), np.stack([left, right]), np.stack([n1, n2]), 1,
                          cos60, 0.005)[0]  # fmt: skip
    # ... and a contact pair closer than the gap (one pad touching twice) is not a grasp
    assert not _closing_pairs(np.array([0, 0]), np.stack([left, left + 0.001]),
                              np.stack([into_from_left, into_from_right]), 1, cos60, 0.005)[0]  # fmt: skip


def test_squeeze_presses_with_the_joints_proximal_to_the_contact():
    """Which link of a finger each actuator moves first (the proximal squeeze presses a contact on
    link k with the actuators of links <= k): the Allegro index's three flexion servos move links
    0, 1, 2; the Shadow index's J3 servo link 0 and its J1+J2 tendon servo link 1 (from J2 on)."""
    from hoisynth.sim.rollout import _act_link
    from hoisynth.sim.scene import SceneConfig, build_scene

    box = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (0.0, 0.04)])
    for name, expected in (("allegro", [0, 1, 2]), ("shadow", [0, 1])):
        robot = load_robot(name, "right")
        names = FrameIK(robot, None, IKWeights()).joint_names
        scene = build_scene({"right": robot}, {"right": names}, box, np.zeros((0, 3), int), 1.0,
                            SceneConfig())  # fmt: skip
        m, hand = scene.model, scene.hands[0]
        chain = [int(m.jnt_bodyid[m.joint("right/" + j).id]) for j in robot.flexion_joints["index"]]
        acts, _geoms = hand.fingers["index"]
        assert sorted(_act_link(m, a, chain) for a in acts) == expected, name


def test_grasp_plan_retries_another_contact_set(tiny_dataset, monkeypatch):
    import hoisynth.sim.simulate as simulate_module
    from hoisynth.sim.retarget import retarget
    from hoisynth.sim.simulate import plan_grasps

    motion = human_motion(_lift_place(tiny_dataset))
    traj = retarget(motion, "allegro")
    calls = []
    real = simulate_module.run_trial

    def counted(*args, **kwargs):
        calls.append(kwargs.get("factors"))
        return real(*args, **kwargs)

    monkeypatch.setattr(simulate_module, "run_trial", counted)
    # a first contact set that uses no finger (none bends 10 rad) is refused, so the plan goes
    # on to the person's contact points, which hold in the planning rollout
    variants = ({"min_bend": 10.0}, {}, {"antipodal": True})
    monkeypatch.setattr(simulate_module, "GRASP_VARIANTS", variants)
    _out, report, v = plan_grasps(motion, traj, SimConfig(grasp_retries=2))
    assert v == 1 and any(g.accepted for g in report.grasps)
    assert calls == [(0.9, 1.1)]  # one planning rollout, less friction, more mass; success stops
    # no retries: the first contact set, refused or not, without a rollout
    calls.clear()
    assert plan_grasps(motion, traj, SimConfig(grasp_retries=0))[2] == 0 and not calls
    # a planning rollout nothing can pass (the object 100 times heavier): every accepted contact
    # set is rolled out once, and the first is kept (a robot contact set only where it held)
    variants = ({"min_bend": 10.0}, {}, {"squeeze": 0.004})  # the person's set, 4 mm deep
    monkeypatch.setattr(simulate_module, "GRASP_VARIANTS", variants)
    _out, _report, v = plan_grasps(motion, traj, SimConfig(grasp_retries=2, plan_factors=(1, 100)))
    assert calls == [(1, 100)] * 2 and v == 0
