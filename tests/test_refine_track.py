"""Contact-consistent post-processing (hoisynth.refine_track) on hand-built motions."""

import numpy as np
import pytest
import trimesh

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.eval.functional import functional_metrics, hand_hand_depth
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands import HandModelSet
from hoisynth.refine_track import (
    TrackConfig,
    consistent_track,
    hold_runs,
    lift_above_table,
    separate_hands,
)

FPS = 20.0
# A box around the whole flat OpenHand posed at transl (0, 0, 0.06): every hand vertex is within
# 5 mm of it (inside), so the hand holds it.
EXTENTS = (0.26, 0.08, 0.15)
BOX_AT = np.array([0.078, 0.012, 0.0])
HAND_AT = np.array([0.0, 0.0, 0.06])


@pytest.fixture(scope="module")
def hand():
    return HandModelSet(None)("openhand")


@pytest.fixture(scope="module")
def box():
    tm = trimesh.creation.box(extents=EXTENTS)
    tm.apply_translation([0.0, 0.0, EXTENTS[2] / 2])
    return ObjectMesh(np.asarray(tm.vertices), np.asarray(tm.faces), name="box")


def sequence(mesh, obj_transl, hands, text="", grasp_frame=0):
    t = len(obj_transl)
    return HOISequence(
        fps=FPS,
        object_name="box",
        object_transl=np.asarray(obj_transl, np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands=hands,
        object_vertices=mesh.vertices.astype(np.float32),
        object_faces=mesh.faces.astype(np.int64),
        texts={"detailed": [text] if text else []},
        labels={"grasp_frame": grasp_frame},
    )


def track(transl):
    t = len(transl)
    return HandTrack(np.zeros((t, 3)), np.zeros((t, 45)), np.asarray(transl, float))


def test_hold_runs_fill_and_drop():
    m = np.zeros(30, bool)
    m[2:4] = True  # 2 frames: dropped
    m[10:15] = True
    m[18:25] = True  # gap of 3 frames to the run before: filled
    out = hold_runs(m, fill_gap=3, min_len=4)
    want = np.zeros(30, bool)
    want[10:25] = True
    assert np.array_equal(out, want)


def test_object_without_a_hand_stays_still(hand, box):
    t = 30
    raw = np.tile(BOX_AT, (t, 1))
    raw[10:, 2] = np.linspace(0.0, 0.2, t - 10)  # the raw object flies off by itself
    far = track(np.tile([0.6, 0.0, 0.06], (t, 1)))
    out = consistent_track(sequence(box, raw, {"right": far}), box, hand, 5)
    assert np.allclose(out.object_transl, BOX_AT, atol=1e-6)
    assert out.metadata["contact_track"]["holds"] == {"right": []}
    fm = functional_metrics(out, hand).values()
    assert fm["unsupported_ok"] == 1.0 and fm["floating_frames"] == 0


def test_held_object_is_carried_rigidly_and_put_down(hand, box):
    t = 50
    up = np.zeros((t, 3))
    up[10:30, 2] = np.linspace(0.0, 0.1, 20)  # the raw object goes up 10 cm ...
    up[30:, 2] = 0.1  # ... and stays there
    up[30:, 0] = np.linspace(0.0, 0.05, t - 30)  # moving sideways
    # the raw hand does not follow the object's rise (the model's two tracks disagree)
    still = track(np.tile(HAND_AT, (t, 1)))
    seq = sequence(box, BOX_AT + up, {"right": still}, "She lifts the box and puts it down.", 5)
    out = consistent_track(
        seq, box, hand, 5, seq.texts["detailed"][0], config=TrackConfig(pull=False)
    )
    holds = out.metadata["contact_track"]["holds"]["right"]
    assert holds and holds[0][0] == 0
    # carried rigidly: the hand's wrist keeps its offset to the object on every held frame
    rel = out.hands["right"].transl - out.object_transl
    assert np.abs(rel - rel[0]).max() < 1e-5
    np.testing.assert_allclose(out.hands["right"].global_orient, 0.0, atol=1e-6)
    # it rose with the raw object and was lowered to the table by the last frame
    z = out.object_transl[:, 2]
    assert z.max() == pytest.approx(0.1, abs=3e-3)  # the start is eased in (a mm or two less)
    assert z[-1] == pytest.approx(0.0, abs=1e-4)
    assert np.abs(np.diff(out.object_transl, axis=0)).max() <= 0.01  # no jump
    fm = functional_metrics(out, hand).values()
    assert fm["unsupported_ok"] == 1.0 and fm["put_down_ok"] == 1.0


def test_jump_at_the_join_is_removed(hand, box):
    t = 40
    raw = np.tile(BOX_AT, (t, 1))
    raw[10:, 2] = 0.08 + np.linspace(0.0, 0.05, t - 10)  # 8 cm up in one frame, then rising
    still = track(np.tile(HAND_AT, (t, 1)))
    seq = sequence(box, raw, {"right": still}, grasp_frame=9)
    before = functional_metrics(seq, hand).values()["join_jump_m"]
    out = consistent_track(seq, box, hand, 9, config=TrackConfig(pull=False))
    after = functional_metrics(out, hand).values()
    assert before == pytest.approx(0.08, abs=1e-3)
    assert after["join_jump_m"] <= 0.005
    assert after["max_object_step_m"] <= 0.01
    assert out.object_transl[-1, 2] > 0.02  # the rise after the jump is kept


def test_idle_hand_is_lifted_out_of_the_table(hand, box):
    t = 20
    sink = np.tile([0.5, 0.0, 0.0515 - 0.03], (t, 1))  # lowest vertex 30 mm under the table
    sink[:, 2] += 0.01 * np.sin(np.linspace(0, np.pi, t))
    seq = sequence(box, np.tile(BOX_AT, (t, 1)), {"right": track(sink)})
    assert functional_metrics(seq, hand).values()["table_penetration_mm"] > 19.0
    out = lift_above_table(seq, hand)
    fm = functional_metrics(out, hand).values()
    assert fm["table_penetration_mm"] == 0.0
    lift = out.hands["right"].transl[:, 2] - sink[:, 2]
    assert lift.min() >= 0.02 and np.abs(np.diff(lift)).max() < 0.01  # smooth, no pops


def test_hands_through_each_other_are_separated(hand):
    t = 12
    right = track(np.tile([0.0, 0.0, 0.2], (t, 1)))
    seq = HOISequence(
        fps=FPS,
        object_name="box",
        object_transl=np.zeros((t, 3), np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands={"right": right, "left": track(np.tile([0.0, 0.0, 0.25], (t, 1)))},
        object_vertices=np.zeros((4, 3), np.float32),
        object_faces=np.array([[0, 1, 2]], np.int64),
    )

    def depth(s):
        o = s.hand_outputs(hand)
        v = {k: o[k].vertices.double().numpy() for k in o}
        return hand_hand_depth(
            v["right"], v["left"], o["right"].faces.numpy(), o["left"].faces.numpy()
        )

    assert depth(seq).max() > 0.005
    out = separate_hands(seq, hand)
    assert depth(out).max() <= 0.003
    moved = np.linalg.norm(out.hands["right"].transl - seq.hands["right"].transl, axis=1)
    assert moved.max() < 0.05  # a push, not a throw


def test_track_is_on_by_default_and_switchable():
    from hoisynth.eval.benchmark import BenchmarkModel
    from hoisynth.pipeline import GenerationConfig

    assert GenerationConfig().contact_track is True
    assert BenchmarkModel.parse("m=default").track is True
    assert BenchmarkModel.parse("m=default,notrack").track is False
    raw = BenchmarkModel.parse("m=default,raw")
    assert raw.track is False and raw.refine is False


def test_holds_on_the_grid_match_the_exact_distances_on_a_known_case(hand, box):
    """The track's holds come from the object's SDF grid alone (no libigl import); on a hand
    that rises out of a box (its top face: the grid's trilinear distance is exact on a plane)
    they are the exact distances' holds, and so is the whole motion."""
    t = 40
    rise = np.tile(HAND_AT, (t, 1))
    rise[:, 2] += np.concatenate([np.zeros(10), np.linspace(0.0, 0.25, t - 10)])
    seq = sequence(box, np.tile(BOX_AT, (t, 1)), {"right": track(rise)}, "She lifts it.", 0)
    grid = consistent_track(seq, box, hand, 0, "She lifts it.", config=TrackConfig(pull=False))
    exact = consistent_track(
        seq, box, hand, 0, "She lifts it.", config=TrackConfig(pull=False, exact_contacts=True)
    )
    holds = grid.metadata["contact_track"]["holds"]["right"]
    assert holds == exact.metadata["contact_track"]["holds"]["right"]
    assert holds and holds[0][0] == 0 and 10 < holds[0][1] < t - 1  # held, then let go
    np.testing.assert_allclose(grid.hands["right"].transl, exact.hands["right"].transl, atol=1e-6)
    np.testing.assert_allclose(grid.object_transl, exact.object_transl, atol=1e-6)
