"""Two-hand holds in the synthetic data: the hands are never inside each other (data v3)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hoisynth.data.synth.generate import (
    ObjectGrasps,
    SequenceSpec,
    SynthConfig,
    _choose_two_hand_grasps,
    draw_specs,
    load_grasps,
    save_grasps,
    two_hand_penetration,
)
from hoisynth.data.synth.grasp import GraspResult


@pytest.fixture(scope="module")
def kin():
    from hoisynth.data.synth.generate import HandKinematics
    from hoisynth.data.synth.grasp import GraspSynthesizer
    from hoisynth.hands.openhand import OpenHand, openhand_pose

    hand = OpenHand(flat_hand_mean=True)
    return HandKinematics(hand, GraspSynthesizer(hand, openhand_pose, 10, 1), openhand_pose)


def _grasp(side: str, transl=(0.0, 0.0, 0.0)) -> GraspResult:
    return GraspResult(
        side=side,
        grasp_type="power",
        region_kind="side",
        global_orient=np.zeros(3),
        transl=np.asarray(transl, float),
        hand_pose=np.zeros(45),
        open_pose=np.zeros(45),
        approach=np.array([0.0, 1.0, 0.0]),
        max_penetration=0.0,
        fingers_in_contact=3,
        table_clearance=0.0,
    )


def test_two_hand_penetration_sees_stacked_hands_and_not_separate_ones(kin) -> None:
    # A right and a left flat hand posed at the same wrist overlap over the palm (mirror images
    # through their wrists): centimetres deep. Half a metre apart nothing is inside anything.
    stacked = two_hand_penetration(kin, _grasp("right"), _grasp("left"))
    apart = two_hand_penetration(kin, _grasp("right"), _grasp("left", (0.5, 0.0, 0.0)))
    assert stacked > 0.005
    assert apart == 0.0


def _spec(name: str) -> SequenceSpec:
    return SequenceSpec(0, "train", name, "lift_place", "both", 0)


def test_two_hand_choice_takes_a_clean_pair_or_falls_back_to_one_hand(kin) -> None:
    from hoisynth.data.objects import builtin_object

    right, left_in, left_out = _grasp("right"), _grasp("left"), _grasp("left", (0.5, 0, 0))
    config = SynthConfig(two_hand_clearance_m=0.003)
    both = ObjectGrasps("can_small", {"right": [(right, 0.0)], "left": [(left_in, 0.0)]})
    both.pairs = {"right": [(right, 0.0)], "left": [(left_out, 0.0)]}
    for seed in range(4):  # whatever the draw, the stacked pair is never taken
        chosen, _, spec = _choose_two_hand_grasps(
            _spec("can_small"), builtin_object("can_small"), both, kin, config,
            np.random.default_rng(seed),
        )  # fmt: skip
        assert chosen["left"] is left_out and spec.active_hands == "both"
    stacked_only = ObjectGrasps("can_small", {"right": [(right, 0.0)], "left": [(left_in, 0.0)]})
    chosen, _, spec = _choose_two_hand_grasps(
        _spec("can_small"), builtin_object("can_small"), stacked_only, kin, config,
        np.random.default_rng(0),
    )  # fmt: skip
    assert set(chosen) == {"right"} and spec.active_hands == "right"
    # Even an object that is normally held with two hands: stacked hands are worse data.
    plate = builtin_object("plate_large")
    assert plate.two_handed
    chosen, _, spec = _choose_two_hand_grasps(
        _spec("plate_large"), plate, stacked_only, kin, config, np.random.default_rng(0)
    )
    assert set(chosen) == {"right"} and spec.active_hands == "right"


def test_pair_offsets_put_the_two_hands_on_either_side() -> None:
    from hoisynth.data.objects import GraspRegion
    from hoisynth.data.synth.generate import pair_offset

    box = np.array([[-0.1, -0.03, 0.0], [0.1, 0.03, 0.05]])  # 20 cm along x
    lying = GraspRegion("body", (0.0, 0.0, 0.02), (-1.0, 0.0, 0.0), 0.02)
    right, left = pair_offset(lying, "right", box), pair_offset(lying, "left", box)
    np.testing.assert_allclose(right, [0.05, 0.0, 0.0])  # min(5 cm, 0.3 x 20 cm)
    np.testing.assert_allclose(left, [-0.05, 0.0, 0.0])
    top = GraspRegion("top", (0.0, 0.0, 0.05), (0.0, 0.0, 1.0), 0.03)
    np.testing.assert_allclose(pair_offset(top, "right", box), [0.05, 0.0, 0.0])
    upright = GraspRegion("side", (0.0, 0.0, 0.02), (0.0, 0.0, 1.0), 0.03)
    assert pair_offset(upright, "right", box) is None


def test_medium_objects_are_held_with_both_hands_only_from_the_size_set() -> None:
    def hands(min_size: float) -> list[str]:
        config = SynthConfig(
            num_train=200, num_test=0, objects=["can_small"], two_hand_min_size_m=min_size
        )
        return [s.active_hands for s in draw_specs(config)]

    assert "both" not in hands(0.10)  # can_small is 8 cm: one hand in data v1-v2
    share = hands(0.06).count("both") / 200
    # 30 % drawn, the passes among them (one of the ten actions) become one-hand
    assert 0.15 < share < 0.4


def test_pair_grasps_survive_a_save_and_load(tmp_path) -> None:
    right, left = _grasp("right"), _grasp("left", (0.1, 0.0, 0.0))
    og = ObjectGrasps("can_small", {"right": [(right, 0.0)], "left": [(left, 0.0)]})
    og.pairs = {"right": [(dataclasses.replace(right, grasp_type="disc"), 0.0)], "left": []}
    save_grasps(tmp_path / "grasps.npz", {"can_small": og})
    back = load_grasps(tmp_path, ["can_small"])["can_small"]
    assert [g.grasp_type for g, _ in back.by_side["right"]] == ["power"]
    assert [g.grasp_type for g, _ in back.pairs["right"]] == ["disc"]
    np.testing.assert_allclose(back.by_side["left"][0][0].transl, [0.1, 0.0, 0.0])


def test_tracks_penetration_over_frames(kin) -> None:
    from hoisynth.data.sequence import HandTrack
    from hoisynth.data.synth.generate import _tracks_penetration

    def track(x: float) -> HandTrack:
        transl = np.zeros((3, 3), np.float32)
        transl[1, 0] = x  # only the middle frame differs
        return HandTrack(np.zeros((3, 3), np.float32), np.zeros((3, 45), np.float32), transl)

    assert _tracks_penetration(kin, {"right": track(0.5), "left": track(0.0)}) > 0.005
    assert _tracks_penetration(kin, {"right": track(0.5), "left": track(0.5)}) > 0.005
    far = {"right": track(0.0), "left": track(0.0)}
    far["left"].transl[:, 0] += 0.6
    assert _tracks_penetration(kin, far) == 0.0


def test_hands_that_meet_on_the_way_give_a_one_hand_sequence(kin, monkeypatch) -> None:
    from hoisynth.data.objects import builtin_object
    from hoisynth.data.synth import generate

    obj = builtin_object("can_large")
    right, left = _grasp("right"), _grasp("left", (0.5, 0.0, 0.0))
    og = ObjectGrasps("can_large", {"right": [(right, 0.0)], "left": [(left, 0.0)]})
    config = SynthConfig(texts_per_level=1)
    spec = SequenceSpec(0, "train", "can_large", "lift_place", "both", 5)
    monkeypatch.setattr(generate, "_tracks_penetration", lambda kin, hands: 0.0)
    assert generate.compose_sequence(spec, obj, og, kin, config).labels["active_hands"] == "both"
    monkeypatch.setattr(generate, "_tracks_penetration", lambda kin, hands: 0.01)
    seq = generate.compose_sequence(spec, obj, og, kin, config)
    assert seq.labels["active_hands"] == "right"
    assert not any("both" in t or "two" in t for lvl in seq.texts.values() for t in lvl)
