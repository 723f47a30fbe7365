"""Functional checks (hoisynth.eval.functional) on hand-built motions with known answers."""

import numpy as np
import pytest
import trimesh

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.eval.functional import (
    contact_order,
    functional_metrics,
    hand_hand_depth,
    handover_direction,
    mesh_penetration_depth,
    oscillation_count,
    pass_giver,
    says_put_down,
    vertex_normals,
)
from hoisynth.hands import HandModelSet

FPS = 20.0


@pytest.fixture(scope="module")
def hand():
    return HandModelSet(None)("openhand")


def box_sequence(transl, hands, text="", grasp_frame=None, extents=(0.06, 0.06, 0.1)):
    """A box (base centre at its origin) moving by ``transl`` (T, 3), with the given hands."""
    box = trimesh.creation.box(extents=extents)
    box.apply_translation([0.0, 0.0, extents[2] / 2])
    t = len(transl)
    labels = {} if grasp_frame is None else {"grasp_frame": grasp_frame}
    return HOISequence(
        fps=FPS,
        object_name="box",
        object_transl=np.asarray(transl, np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands=hands,
        object_vertices=np.asarray(box.vertices, np.float32),
        object_faces=np.asarray(box.faces, np.int64),
        texts={"detailed": [text] if text else []},
        labels=labels,
    )


def still_hand(t, at):
    return HandTrack(np.zeros((t, 3)), np.zeros((t, 45)), np.tile(np.asarray(at, float), (t, 1)))


def test_oscillation_count_known_trajectories():
    t = np.linspace(0, 1, 41)
    lift = np.stack([0 * t, 0 * t, 0.15 * np.sin(np.pi * t)], axis=1)  # up and down once
    assert oscillation_count(lift) == 0
    twice = np.stack([0 * t, 0 * t, 0.1 * np.abs(np.sin(2 * np.pi * t))], axis=1)
    assert oscillation_count(twice) == 1
    shake = np.stack([0.03 * np.sin(2 * np.pi * 3 * t), 0 * t, 0 * t + 0.2], axis=1)
    assert oscillation_count(shake) == 3
    small = np.stack([0.005 * np.sin(2 * np.pi * 3 * t), 0 * t, 0 * t], axis=1)
    assert oscillation_count(small) == 0  # a 1 cm swing is below the 1.5 cm threshold


def test_text_readings():
    assert says_put_down("The person lifts the mug and puts it back down.")
    assert says_put_down("She picks up the apple and sets it on the table.")
    assert says_put_down("Someone moves the cup over and over", "pick_place_repeat")
    assert not says_put_down("Someone raises the cup", "lift_place")
    assert not says_put_down("He shakes the mug without putting it down.")
    assert not says_put_down("She holds the cup out to a friend.", "handover")
    assert handover_direction("passes the mug to someone on their right") == "right"
    assert handover_direction("The train gets passed along to the kid on the left.") == "left"
    assert handover_direction("offers it to someone across the table") == "front"
    assert handover_direction("passes it to their left hand") is None
    assert pass_giver("passes it from their right hand to their left hand") == "right"
    assert (
        pass_giver("Lift the clock with your left hand and pass it over to your right.") == "left"
    )
    assert pass_giver("The right hand picks up the mug and gives it to the left hand.") == "right"
    assert (
        pass_giver("He picks up the train in his left hand, gives it to his right hand") == "left"
    )
    assert pass_giver("The ring is passed from hand to hand.") is None


def test_contact_order():
    r = np.zeros(30, bool)
    le = np.zeros(30, bool)
    r[5:18] = True
    le[12:28] = True
    assert contact_order({"right": r, "left": le}) == "right->left"
    assert contact_order({"right": le, "left": r}) == "left->right"
    both = np.zeros(30, bool)
    both[6:25] = True
    assert contact_order({"right": r, "left": both}) == "together"  # starts 1 frame apart
    assert contact_order({"right": r, "left": np.zeros(30, bool)}) == "one"


def test_mesh_penetration_depth_of_two_spheres():
    a = trimesh.creation.icosphere(subdivisions=4, radius=0.03)
    va = np.asarray(a.vertices)[None]
    n = vertex_normals(va, np.asarray(a.faces))
    for gap, want in ((0.05, 0.01), (0.055, 0.005), (0.07, 0.0)):
        vb = va + np.array([gap, 0.0, 0.0])
        depth, index, _ = mesh_penetration_depth(vb, va, n)
        # the deepest point of b in a is at 2r - gap (the sphere's vertices lie on it)
        assert depth[0] == pytest.approx(want, abs=5e-4)
        assert (index[0] >= 0) == (want > 0)
    # normals point outward
    assert np.all(np.einsum("vi,vi->v", n[0], va[0]) > 0)


def test_hand_hand_depth_of_a_hand_and_its_shifted_copy(hand):
    out = hand.forward(np.zeros((1, 3)), np.zeros((1, 45)), np.zeros((1, 3)), side="right")
    v = out.vertices.detach().double().numpy()
    f = out.faces.numpy()
    far = hand_hand_depth(v, v + np.array([0.0, 0.0, 0.3]), f, f)
    assert far[0] == 0.0
    # a copy 4 mm lower: vertices of the upper side of one lie about 4 mm inside the other
    near = hand_hand_depth(v, v + np.array([0.0, 0.0, -0.004]), f, f)
    assert 0.003 < near[0] < 0.0045


def test_unsupported_motion_table_and_end_state(hand):
    t = 40
    transl = np.zeros((t, 3))
    transl[10:20, 2] = np.arange(1, 11) * 0.005  # 0.1 m/s for 10 steps, no hand near
    transl[20:, 2] = 0.05
    # the hand's lowest vertex at rest is at z = -0.0515; put it 20 mm below the table
    low = still_hand(t, [0.4, 0.0, 0.0515 - 0.02])
    seq = box_sequence(
        transl, {"right": low}, "He picks up the box and puts it back down.", grasp_frame=10
    )
    fm = functional_metrics(seq, hand).values()
    assert fm["unsupported_moving_frames"] == 10
    assert fm["unsupported_max_speed"] == pytest.approx(0.1, rel=1e-3)
    assert fm["unsupported_ok"] == 0.0
    assert fm["floating_frames"] == 29  # more than 5 mm up from frame 11 on, never touched
    assert fm["pre_contact_displacement_m"] == pytest.approx(0.05, rel=1e-3)
    assert fm["join_jump_m"] == pytest.approx(0.005, rel=1e-3)
    assert fm["table_penetration_mm"] == pytest.approx(20.0, abs=0.05)
    assert np.isnan(fm["left_table_penetration_mm"])
    assert fm["end_height_m"] == pytest.approx(0.05, abs=1e-6)
    assert fm["put_down_ok"] == 0.0
    assert np.isnan(fm["shake_ok"]) and np.isnan(fm["action_check_ok"])


def test_a_carried_object_is_supported(hand):
    t = 30
    lift = np.zeros((t, 3))
    lift[10:, 2] = np.minimum(np.arange(1, t - 9) * 0.004, 0.05)
    # a box around the whole hand: every vertex within 5 mm (inside) -> in contact
    at = np.array([0.0, 0.0, 0.06])
    track = HandTrack(np.zeros((t, 3)), np.zeros((t, 45)), at + lift)
    seq = box_sequence(
        lift + [0.078, 0.012, 0.0], {"right": track}, "lifts the box", extents=(0.26, 0.08, 0.15)
    )
    fm = functional_metrics(seq, hand)
    assert fm.contact["right"].all()
    v = fm.values()
    assert v["unsupported_moving_frames"] == 0 and v["unsupported_ok"] == 1.0
    assert v["floating_frames"] == 0 and v["pre_contact_displacement_m"] == 0.0
    assert np.isnan(v["put_down_ok"])  # "lifts" does not say it is put down


def test_action_checks(hand):
    t = 60
    s = np.linspace(0, 1, t)
    shake = np.stack([0.04 * np.sin(2 * np.pi * 4 * s), 0 * s, 0.1 + 0 * s], axis=1)
    far = {"right": still_hand(t, [0.4, 0.0, 0.1])}
    fm = functional_metrics(box_sequence(shake, far, "She shakes the box a few times."), hand)
    assert fm.action == "shake"
    assert fm.values()["shake_oscillations"] == 4 and fm.values()["shake_ok"] == 1.0
    go_left = np.stack([-0.3 * s, 0 * s, 0.1 + 0 * s], axis=1)
    text = "He hands the box to someone on his right."
    v = functional_metrics(box_sequence(go_left, far, text), hand).values()
    assert v["handover_displacement_m"] == pytest.approx(0.0, abs=1e-6)  # never went right
    assert v["handover_ok"] == 0.0 and v["action_check_ok"] == 0.0
    text = "He hands the box to someone on his left."
    v = functional_metrics(box_sequence(go_left, far, text), hand).values()
    assert v["handover_displacement_m"] == pytest.approx(0.3, rel=1e-3)
    assert v["handover_ok"] == 1.0


def test_pour_tilt(hand):
    t = 20
    orient = np.zeros((t, 3))
    orient[:, 1] = np.linspace(0, np.deg2rad(100), t)  # tilt about y up to 100 degrees
    seq = box_sequence(
        np.zeros((t, 3)) + [0, 0, 0.2],
        {"right": still_hand(t, [0.4, 0, 0.1])},
        "She tilts the box as if pouring from it.",
    )
    seq.object_orient = orient.astype(np.float32)
    v = functional_metrics(seq, hand).values()
    assert v["pour_tilt_deg"] == pytest.approx(100.0, abs=0.01)
    assert v["pour_ok"] == 1.0
