"""Motion, controllability and report metrics against closed-form answers.

Tolerances: derivatives of polynomials are exact up to floating point (1e-6 relative); diversity
values are compared with brute-force pairwise loops to 1e-9; the report's intervals with
``scipy.stats.t.interval`` to 1e-12.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
import trimesh
from scipy import stats
from scipy.spatial.transform import Rotation

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import EvaluationError
from hoisynth.eval import controllability as C
from hoisynth.eval import motion as M
from hoisynth.eval import report as R
from hoisynth.hands.openhand import OpenHand

FPS = 30.0


def traj(
    joints: dict[str, np.ndarray],
    fps: float = FPS,
    obj_t: np.ndarray | None = None,
    obj_r: np.ndarray | None = None,
    grasp: int | None = None,
    orient: dict[str, np.ndarray] | None = None,
    pose: dict[str, np.ndarray] | None = None,
) -> M.MotionTrajectories:
    t = next(iter(joints.values())).shape[0]
    return M.MotionTrajectories(
        fps=fps,
        joints=joints,
        global_orient=orient or {s: np.zeros((t, 3)) for s in joints},
        hand_pose=pose or {s: np.zeros((t, 45)) for s in joints},
        object_transl=np.zeros((t, 3)) if obj_t is None else obj_t,
        object_orient=np.zeros((t, 3)) if obj_r is None else obj_r,
        grasp_frame=grasp,
    )


def random_joints(rng: np.random.Generator, t: int = 20, sides=("right", "left")):
    return {s: rng.normal(0.0, 0.1, (t, 21, 3)) for s in sides}


# ------------------------------------------------------------------------------- smoothness


def test_jerk_of_cubic_trajectory():
    t = np.arange(40) / FPS
    a, b = np.array([2.0, -0.5, 1.0]), np.array([-1.0, 0.3, 0.0])
    p = a * t[:, None] ** 3 + b * t[:, None] ** 2 + 0.5 * t[:, None]
    jerk = M.third_derivative(p, FPS)
    np.testing.assert_allclose(jerk[3:-3], np.tile(6 * a, (34, 1)), rtol=1e-6)
    # Angle growing as a cubic about a fixed axis, stored wrapped to |angle| <= pi.
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    angle = 9.0 * t**3 + 0.5 * t  # passes pi, so the stored axis-angle flips
    stored = Rotation.from_rotvec(axis * angle[:, None]).as_rotvec()
    assert np.abs(np.diff(stored, axis=0)).max() > 1.0  # there is a wrap to undo
    jp, ja = M.object_jerk(p, stored, FPS, trim_edges=True)
    assert jp == pytest.approx(np.linalg.norm(6 * a), rel=1e-6)
    assert ja == pytest.approx(6 * 9.0, rel=1e-6)
    # Default: FlowHOI's literal mean over all frames, edges included.
    jp_all, _ = M.object_jerk(p, stored, FPS)
    assert jp_all == pytest.approx(np.linalg.norm(jerk, axis=1).mean())


def test_continuous_axis_angle_keeps_rotations():
    rng = np.random.default_rng(0)
    aa = Rotation.random(30, random_state=1).as_rotvec()
    cont = M.continuous_axis_angle(aa)
    np.testing.assert_allclose(
        Rotation.from_rotvec(cont).as_matrix(), Rotation.from_rotvec(aa).as_matrix(), atol=1e-9
    )
    smooth = np.cumsum(rng.normal(0, 0.2, (50, 3)), axis=0)
    wrapped = Rotation.from_rotvec(smooth).as_rotvec()
    np.testing.assert_allclose(M.continuous_axis_angle(wrapped), smooth, atol=1e-9)


def test_accelerations_of_quadratic_motion():
    t = np.arange(25) / FPS
    acc = np.array([0.4, -1.2, 0.2])
    wrist = 0.5 * acc * t[:, None] ** 2 + [0.1, 0.2, 0.3]
    offsets = np.random.default_rng(0).normal(0, 0.05, (20, 3))
    joints = np.concatenate([wrist[:, None], wrist[:, None] + offsets[None]], axis=1)
    omega_dot = np.array([0.3, 0.0, -0.6])  # small angles: no wrap
    orient = 0.5 * omega_dot * t[:, None] ** 2
    fingers = np.tile(np.linspace(-0.5, 0.5, 45), (25, 1)) * (1 + t[:, None] ** 2)
    tr = traj({"right": joints}, orient={"right": orient}, pose={"right": fingers})
    out = M.hand_accelerations(tr)
    assert out["acc_g_pos"] == pytest.approx(np.abs(acc).mean(), rel=1e-6)
    assert out["acc_l_pos"] == pytest.approx(0.0, abs=1e-9)  # fingers rigid w.r.t. the wrist
    assert out["acc_g_rot"] == pytest.approx(np.abs(omega_dot).mean(), rel=1e-6)
    assert out["acc_l_rot"] == pytest.approx(2 * np.abs(np.linspace(-0.5, 0.5, 45)).mean())


def test_transition_velocity_of_constant_speed_wrist():
    t = np.arange(30) / FPS
    v = {"right": np.array([0.3, 0.0, 0.4]), "left": np.array([0.0, -0.2, 0.0])}
    joints = {s: np.repeat((vv * t[:, None])[:, None], 21, axis=1) for s, vv in v.items()}
    tr = traj(joints, grasp=12)
    assert M.transition_wrist_velocity(tr) == pytest.approx((0.5 + 0.2) / 2)
    assert M.transition_wrist_velocity(tr, sides=["right"]) == pytest.approx(0.5)
    assert M.transition_wrist_velocity(tr, frame=29, sides=["left"]) == pytest.approx(0.2)
    with pytest.raises(EvaluationError):
        M.transition_wrist_velocity(traj(joints))  # no grasp frame


# ------------------------------------------------------------------------------- diversity


def test_sample_diversity_closed_forms():
    rng = np.random.default_rng(0)
    base = random_joints(rng, t=16)
    same = [traj(base) for _ in range(4)]
    assert M.sample_diversity(same, "flowhoi") == pytest.approx(0.0, abs=1e-12)
    assert M.sample_diversity(same, "diffh2o") == pytest.approx(0.0, abs=1e-12)
    s = np.array([0.03, -0.04, 0.0])  # |s| = 5 cm
    shifted = [traj({k: v + s for k, v in base.items()}), traj(base)]
    assert M.sample_diversity(shifted, "diffh2o") == pytest.approx(0.05)
    # FlowHOI: ||h_i - h_j|| / T' = |s| sqrt(T' * 2J) / T'.
    assert M.sample_diversity(shifted, "flowhoi") == pytest.approx(0.05 * math.sqrt(42 / 16))
    three = [traj({k: v + i * s for k, v in base.items()}) for i in range(3)]
    assert M.sample_diversity(three, "diffh2o") == pytest.approx(0.05 * 4 / 3)


def test_diversity_matches_brute_force_pairs():
    rng = np.random.default_rng(1)
    samples = [traj(random_joints(rng, t=12 + i)) for i in range(6)]
    for variant in ("flowhoi", "diffh2o"):
        feats = M.diversity_features(samples, variant)
        assert feats.shape[1] == 12  # common length
        pairs = [
            M.trajectory_distance(feats[i], feats[j], variant)
            for i in range(6)
            for j in range(i + 1, 6)
        ]
        assert M.overall_diversity(samples, variant) == pytest.approx(np.mean(pairs), rel=1e-9)
    one_hand = [traj(random_joints(rng, t=10, sides=("right",))), samples[0]]
    assert M.diversity_features(one_hand).shape == (2, 10, 21, 3)  # shared hand only
    with pytest.raises(EvaluationError):
        M.sample_diversity(samples[:1])


# ------------------------------------------------------------------------------- guidance


def test_grasp_error_handedness_and_fde():
    rng = np.random.default_rng(2)
    ref = random_joints(rng, t=10)
    off = np.array([0.0, 0.06, 0.08])  # 10 cm
    gen = {"right": ref["right"] + off, "left": ref["left"].copy()}
    obj_ref = np.zeros((10, 3))
    obj_gen = obj_ref.copy()
    obj_gen[-1] = [0.03, 0.04, 0.0]
    rot_gen = np.zeros((10, 3))
    rot_gen[-1] = [0.0, 0.0, math.radians(30)]
    tr_ref = traj(ref, grasp=4)
    tr_gen = traj(gen, obj_t=obj_gen, obj_r=rot_gen)
    m = M.reference_motion_metrics(tr_gen, tr_ref, "right", "right", {"right": True})
    assert m.ge_m == pytest.approx(0.1) and m.ge_sides == ("right",)
    assert m.ha == 1.0
    assert m.fde_m == pytest.approx(0.05) and m.fde_rot_rad == pytest.approx(math.radians(30))
    both = M.reference_motion_metrics(tr_gen, tr_ref, "both", "right", hands="all")
    assert both.ge_m == pytest.approx(0.05) and both.ha == 0.0
    at4 = M.grasp_error({"right": gen["right"][4]}, {"right": ref["right"][4]}, ["right"])
    assert at4 == pytest.approx(0.1)
    hands = ["right", "left", "both", None]
    assert M.handedness_accuracy(hands, ["right", "right", "both", "left"]) == 0.5


def test_active_hands_from_contact_flags():
    frames = np.arange(0, 20, 2)
    right = np.zeros(10, bool)
    right[6:] = True  # in contact from frame 12 on
    left = np.zeros(10, bool)
    left[9] = True
    flags = {"right": right, "left": left}
    assert M.active_hands(flags, frames) == "both"  # left: 1 of 10 frames = 10%
    assert M.active_hands(flags, frames, min_fraction=0.2) == "right"
    assert M.active_hands(flags, frames, start=12, min_fraction=0.3) == "right"
    assert M.active_hands({"right": np.zeros(10, bool)}, frames) is None


# ------------------------------------------------------------------------------- text control


def test_text_controllability_counts():
    items = [
        ("The person picks up the mug with their right hand.", "right"),
        ("Using the right hand, lift the cup.", "left"),
        ("Pick up the bowl with the left hand.", "left"),
        ("Grab the box with both hands and lift it.", "both"),
        ("Grab the box with both hands and lift it.", "right"),
        ("Lift the apple.", "right"),  # names no hand: skipped
    ]
    res = C.text_controllability(items)
    assert res.right == 0.5 and res.left == 1.0 and res.both == 0.5
    assert res.total == pytest.approx(3 / 5)
    assert res.counts == {"right": 2, "left": 1, "both": 2, "skipped": 1}
    assert math.isnan(C.text_controllability([("Lift it.", None)]).total)
    with pytest.raises(EvaluationError):
        C.text_controllability([("with the right hand", "middle")])


# ------------------------------------------------------------------------------- report


def test_summarize_matches_student_t():
    x = np.array([1.0, 2.5, 2.0, 4.0, np.nan, 3.5])
    s = R.summarize(x)
    finite = x[np.isfinite(x)]
    lo, hi = stats.t.interval(0.95, len(finite) - 1, loc=finite.mean(), scale=stats.sem(finite))
    assert s.n == 5 and s.mean == pytest.approx(finite.mean())
    assert s.low == pytest.approx(lo, abs=1e-12) and s.high == pytest.approx(hi, abs=1e-12)
    one = R.summarize([2.0])
    assert one.n == 1 and one.mean == 2.0 and math.isnan(one.low)
    assert R.summarize([]).n == 0


def _tiny_sequence(shift: float, hand: OpenHand, t: int = 10, prompt: str | None = None):
    mug = trimesh.creation.box((0.06, 0.06, 0.1)).apply_translation([0, 0, 0.05])
    g = torch.Generator().manual_seed(0)
    pose = (torch.randn(t, 45, generator=g) * 0.1).numpy()
    orient = np.tile([math.pi / 2, 0.0, 0.0], (t, 1))
    transl = np.zeros((t, 3))
    transl[:, 0] = np.linspace(-0.25, -0.06, t) + shift  # the right hand reaches the box
    transl[:, 2] = 0.05
    obj_t = np.zeros((t, 3))
    obj_t[6:, 2] = np.linspace(0.0, 0.05, t - 6)
    return HOISequence(
        fps=FPS,
        object_name="box",
        object_transl=obj_t.astype(np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands={"right": HandTrack(orient, pose, transl), "left": HandTrack.absent(t)},
        hand_model="openhand",
        object_vertices=np.asarray(mug.vertices, np.float32),
        object_faces=np.asarray(mug.faces),
        texts={"detailed": [prompt]} if prompt else {},
        labels={"grasp_frame": 5},
    )


def test_report_end_to_end(tmp_path):
    hand = OpenHand(flat_hand_mean=True)
    cfg = R.EvalConfig(physical=R.PhysicalConfig(pitch_m=0.005))
    ref_dir, gen_dir = tmp_path / "ref", tmp_path / "gen"
    _tiny_sequence(0.0, hand).save(ref_dir / "item0.npz")
    text = "The person lifts the box with their right hand."
    for k, shift in enumerate((0.0, 0.01)):
        _tiny_sequence(shift, hand, prompt=text).save(gen_dir / f"item0_sample{k}.npz")
    report = R.evaluate_folder(gen_dir, ref_dir, hand_model=hand, config=cfg)
    assert list(report.rows) == ["reference", "generated"]
    gen = report.rows["generated"]
    assert gen["iv_cm3"].n == 2 and gen["cr"].mean > 0
    assert gen["ha"].mean == 1.0 and gen["ha"].n == 2
    assert gen["fde"].mean == pytest.approx(0.0, abs=1e-6)
    # The two samples differ by a 1 cm shift of the right hand: GE is 0 and 1 cm.
    assert gen["ge"].mean == pytest.approx(0.005, abs=1e-5)
    assert gen["sd"].n == 1  # one condition with two samples
    assert gen["sd"].mean == pytest.approx(0.01 * math.sqrt(21 / 10), rel=1e-4)
    assert gen["hand_right"].mean == 1.0 and gen["hand_total"].n == 2
    paths = report.save(tmp_path / "out" / "report.md")
    assert [p.suffix for p in paths] == [".md", ".csv", ".json"]
    md = paths[0].read_text()
    assert md.startswith("| Method | IV [cm^3] ↓") and "| reference |" in md
    data = json.loads(paths[2].read_text())
    assert data["rows"]["generated"]["ha"]["mean"] == 1.0
    assert data["per_sequence"]["generated"][0]["reference"] == "item0"
    rows = paths[1].read_text().splitlines()
    assert rows[0] == "row,metric,unit,mean,ci_low,ci_high,std,n"
    with pytest.raises(EvaluationError):
        R.evaluate_folder(tmp_path / "missing")


def test_interaction_start_falls_back_to_diffh2o_boundary():
    from hoisynth.data.boundary import object_speeds
    from hoisynth.eval.physical import physical_metrics

    hand = OpenHand(flat_hand_mean=True)
    seq = _tiny_sequence(0.0, hand, t=12)
    seq.labels = {}
    seq.object_transl[7:] = np.linspace(0.0, 0.03, 5)[:, None] * [1.0, 0.0, 1.0]
    phys = physical_metrics(seq, hand)
    assert phys.interaction_start_source == "diffh2o_boundary"
    f = phys.interaction_start
    lateral, vertical = object_speeds(seq.object_transl, seq.fps)
    counts = phys.hands["right"].contact_vertices
    ok = (lateral > 0.01) & (vertical > 0.01) & (counts >= 7)
    assert ok[f] and not ok[:f].any()
    seq.object_transl[:] = 0.0  # nothing moves: the whole motion is the interaction
    assert physical_metrics(seq, hand).interaction_start_source == "start"
