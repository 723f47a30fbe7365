"""The synthetic dataset generator: trajectories, plans, grasps, sequences, stats, features."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hoisynth.data.sequence import HOISequence
from hoisynth.data.synth.choreography import ACTIONS, plan_choreography
from hoisynth.data.synth.trajectory import PoseTrack, ScalarTrack, minimum_jerk


def test_minimum_jerk_profile_matches_closed_form() -> None:
    u = np.linspace(0, 1, 101)
    s = minimum_jerk(u)
    assert s[0] == 0 and s[-1] == 1
    # Zero velocity and acceleration at both ends (finite differences of the quintic).
    ds = np.gradient(s, u)
    assert abs(ds[0]) < 1e-3 and abs(ds[-1]) < 1e-3
    # Peak velocity of 10u^3-15u^4+6u^5 is 15/8 at u = 1/2.
    assert ds.max() == pytest.approx(1.875, abs=1e-3)


def test_pose_track_interpolates_and_holds() -> None:
    track = PoseTrack().add(0.0, np.zeros(3), Rotation.identity())
    track.add(1.0, np.array([1.0, 0, 0]), Rotation.from_euler("z", np.pi / 2))
    pos, rot = track.sample(np.array([-1.0, 0.0, 0.5, 1.0, 2.0]))
    np.testing.assert_allclose(pos[:, 0], [0, 0, 0.5, 1, 1], atol=1e-12)
    angles = rot.as_euler("zyx")[:, 0]
    np.testing.assert_allclose(angles, [0, 0, np.pi / 4, np.pi / 2, np.pi / 2], atol=1e-9)
    with pytest.raises(ValueError, match="before the previous"):
        track.add(0.5, np.zeros(3), Rotation.identity())


def test_scalar_track() -> None:
    tr = ScalarTrack().add(0.0, 0.0).add(1.0, 2.0).add(2.0, 2.0)
    np.testing.assert_allclose(tr.sample(np.array([0.0, 0.5, 1.0, 1.5, 3.0])), [0, 1, 2, 2, 2])


@pytest.mark.parametrize("action", ACTIONS)
def test_every_action_plan_is_well_formed(action: str) -> None:
    hands = "right" if action == "pass" else "both"
    rng = np.random.default_rng(0)
    plan = plan_choreography(action, hands, np.array([0.0, 0.05, 0.0]), 0.1, rng)
    times = np.linspace(0, plan.duration, 200)
    pos, rot = plan.object_track.sample(times)
    # The object is static on the table until the grasp, ends back on the table, upright.
    before = times <= plan.grasp_time
    np.testing.assert_allclose(pos[before], pos[:1].repeat(before.sum(), 0), atol=1e-12)
    assert abs(pos[-1, 2]) < 1e-9 and rot[-1].magnitude() < 1e-9
    if action == "turn_over":  # upside down on the way, its top never through the table
        assert rot.magnitude().max() > 0.9 * np.pi
        up = rot.apply(np.array([0.0, 0.0, 0.1]))  # the object's top, relative to its base
        assert (pos[:, 2] + np.minimum(up[:, 2], 0.0)).min() >= -1e-9, "top through the table"
    if action == "move":
        assert np.linalg.norm(pos[-1, :2] - pos[0, :2]) > 0.1, "a move ends somewhere else"
    assert pos[:, 2].min() >= -1e-9, "the object must never go below the table"
    assert pos[:, 2].max() > 0.05, "every action lifts the object"
    assert plan.duration <= 11.0
    # Whenever the object moves, some hand holds it.
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    for k in np.flatnonzero(speed > 1e-6):
        t = times[k]
        assert any(h.start - 1e-6 <= t <= h.end + 1e-6 for h in plan.holds), (action, t)
    if action == "pass":
        sides = {h.side for h in plan.holds}
        assert sides == {"right", "left"}
        first, second = plan.holds
        assert second.start < first.end, "the receiving hand closes before the first lets go"


def test_bad_plan_arguments() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="unknown action"):
        plan_choreography("juggle", "right", np.zeros(3), 0.1, rng)
    with pytest.raises(ValueError, match="pass action"):
        plan_choreography("pass", "both", np.zeros(3), 0.1, rng)


def test_grasp_synthesis_touches_without_penetrating() -> None:
    from hoisynth.data.objects import builtin_object
    from hoisynth.data.synth.grasp import GraspSynthesizer
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.hands.openhand import OpenHand, openhand_pose

    hand = OpenHand(flat_hand_mean=True)
    synth = GraspSynthesizer(hand, openhand_pose, steps=80, candidates=2)
    obj = builtin_object("can_medium")
    mesh = obj.to_object_mesh()
    sdf = SDFGrid.from_mesh(mesh, resolution=48, padding=0.12)
    region = next(r for r in obj.grasp_regions if r.kind == "side")
    g = synth.synthesize(mesh, sdf, region, "right", np.array([0.25, -0.25, 0.05]), "power")
    assert g.max_penetration < 0.003
    assert g.fingers_in_contact >= 3
    assert g.table_clearance > -0.001
    # Independent check on the exact mesh: finger tips are near the surface.
    out = hand(
        torch.as_tensor(g.global_orient[None], dtype=torch.float32),
        torch.as_tensor(g.hand_pose[None], dtype=torch.float32),
        torch.as_tensor(g.transl[None], dtype=torch.float32),
    )
    tips = out.joints[0, [4, 8, 12]].detach().double().numpy()
    assert np.abs(mesh.signed_distance(tips)).max() < 0.015
    # The palm faces the object: the palm normal points from the wrist toward the axis.
    assert np.dot(g.approach, region.center - out.joints[0, 0].detach().numpy()) > 0


def test_tiny_dataset_layout_and_labels(tiny_dataset) -> None:
    index = json.loads((tiny_dataset / "index.json").read_text())
    records = index["sequences"]
    assert len(records) == 8
    assert {r["split"] for r in records} == {"train", "test"}
    assert {r["object"] for r in records if r["split"] == "test"} == {"cylinder_medium"}
    grasps = np.load(tiny_dataset / "grasps.npz")
    assert set(grasps["object_name"]) == {"glass_medium", "cylinder_medium"}
    for rec in records:
        seq = HOISequence.load(tiny_dataset / rec["file"])
        assert seq.labels["action"] == rec["action"] in ACTIONS
        assert seq.labels["active_hands"] == rec["active_hands"]
        assert 0 < seq.labels["grasp_frame"] < seq.num_frames
        assert all(len(seq.texts[level]) >= 1 for level in ("simple", "detailed", "grasp"))
        # The object does not move before the grasp frame.
        g = seq.labels["grasp_frame"]
        np.testing.assert_allclose(
            seq.object_transl[: g + 1], seq.object_transl[:1].repeat(g + 1, 0), atol=1e-6
        )


def test_reused_grasps_give_the_same_sequences(tiny_dataset, tmp_path) -> None:
    from conftest_data import tiny_config
    from hoisynth.data.synth.generate import generate_dataset
    from hoisynth.errors import HoisynthError

    config = tiny_config(num_train=2, num_test=0)
    config.grasps_from = str(tiny_dataset)
    again = generate_dataset(tmp_path / "again", config, progress=False)
    a = HOISequence.load(tiny_dataset / "train" / "000001.npz")
    b = HOISequence.load(again / "train" / "000001.npz")
    np.testing.assert_array_equal(a.hands["left"].hand_pose, b.hands["left"].hand_pose)
    np.testing.assert_array_equal(a.object_orient, b.object_orient)
    config.grasps_from = str(tmp_path / "nowhere")
    with pytest.raises(HoisynthError, match="no grasps file"):
        generate_dataset(tmp_path / "bad", config, progress=False)


def test_generation_is_deterministic(tiny_dataset, tmp_path) -> None:
    from conftest_data import tiny_config
    from hoisynth.data.synth.generate import generate_dataset

    again = generate_dataset(
        tmp_path / "again", tiny_config(num_train=2, num_test=0), progress=False
    )
    a = HOISequence.load(tiny_dataset / "train" / "000000.npz")
    b = HOISequence.load(again / "train" / "000000.npz")
    np.testing.assert_array_equal(a.hands["right"].transl, b.hands["right"].transl)
    np.testing.assert_array_equal(a.object_transl, b.object_transl)
    assert a.texts == b.texts


def test_refuses_non_empty_output(tiny_dataset) -> None:
    from conftest_data import tiny_config
    from hoisynth.data.synth.generate import generate_dataset
    from hoisynth.errors import HoisynthError

    with pytest.raises(HoisynthError, match="already holds a dataset"):
        generate_dataset(tiny_dataset, tiny_config(), progress=False)


def test_ground_truth_is_clean(tiny_dataset) -> None:
    from hoisynth.data.stats import dataset_stats, format_stats

    stats = dataset_stats(tiny_dataset, stride=2, progress=False)
    assert stats.measured == 8
    assert stats.mean_penetration_mm < 2.0
    assert stats.hold_contact_ratio == 1.0
    text = format_stats(stats)
    assert "mean penetration depth" in text and "actions" in text


def test_feature_round_trip_reproduces_joints(tiny_dataset) -> None:
    from hoisynth.data.features import FeatureCodec, FeatureConfig
    from hoisynth.hands.openhand import OpenHand

    hand = OpenHand()
    seq = HOISequence.load(tiny_dataset / "train" / "000001.npz")
    for mode, dim in (("scalar", 117), ("offset", 201)):
        codec = FeatureCodec(hand, FeatureConfig(distance_mode=mode))
        x = codec.encode(seq)
        assert x.shape == (seq.num_frames, dim)
        back = codec.decode(x, seq)
        a, b = seq.hand_outputs(hand), back.hand_outputs(hand)
        for side in a:
            err = (a[side].joints - b[side].joints).norm(dim=-1).max().item()
            assert err < 1e-3, (mode, side, err)
        np.testing.assert_allclose(back.object_transl, seq.object_transl, atol=1e-6)
    # Hands-only (grasp stage) variant: 108 columns.
    assert FeatureConfig(include_object=False).dim == 108


def test_distance_features_are_signed_distances(tiny_dataset) -> None:
    from hoisynth.data.features import FeatureCodec, FeatureConfig
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.hands.openhand import OpenHand

    hand = OpenHand()
    seq = HOISequence.load(tiny_dataset / "train" / "000002.npz")
    codec = FeatureCodec(hand, FeatureConfig())
    x = codec.encode(seq)
    sl = codec.config.slices()
    frame = seq.num_frames // 2
    joints = seq.hand_outputs(hand)["right"].joints[frame].detach().double().numpy()
    rot = seq.object_rotations()[frame]
    local = (joints - seq.object_transl[frame]) @ rot  # R^T (p - t)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    np.testing.assert_allclose(
        x[frame, sl["right.distances"]], mesh.signed_distance(local), atol=1e-5
    )


def test_stage_dataset_windows_masks_and_conditions(tiny_dataset) -> None:
    from hoisynth.data.dataset import HOIStageDataset, StageConfig, prepare_features
    from hoisynth.text import get_text_encoder

    prepare_features(tiny_dataset, text_encoder=get_text_encoder("minilm"), progress=False)
    grasp = HOIStageDataset(tiny_dataset, StageConfig(stage="grasp"), split="train")
    full = HOIStageDataset(tiny_dataset, StageConfig(stage="full"), split="train")
    assert len(grasp) == len(full) == 6
    item = grasp[0]
    assert item["x"].shape == (50, 108) and item["frame_mask"].dtype == torch.bool
    assert item["object_code"].shape == (1024,)
    assert item["text_pooled"].shape == (384,) and item["text_tokens"].shape[1] == 384
    f = full[0]
    assert f["x"].shape == (200, 117)
    seq_frames = int(f["frame_mask"].sum())
    seq = HOISequence.load(tiny_dataset / "train" / "000000.npz")
    assert seq_frames == min(seq.num_frames, 200)
    assert int(item["frame_mask"].sum()) == min(seq.labels["grasp_frame"] + 1, 50)
    assert torch.all(f["x"][~f["frame_mask"]] == 0)
    # Normalisation: real training frames have ~zero mean and unit std per column.
    xs = torch.cat([full[i]["x"][full[i]["frame_mask"]] for i in range(len(full))])
    assert xs.mean(0).abs().max() < 1e-3
    varying = torch.as_tensor(full.std) > 1e-3 + 1e-6
    assert torch.allclose(
        xs.std(0, unbiased=False)[varying], torch.ones(int(varying.sum())), atol=1e-3
    )
    # Denormalise inverts normalise.
    raw = full._window(int(full.indices[0]))
    back = full.denormalize(full.normalize(raw))
    np.testing.assert_allclose(back.numpy(), raw, atol=1e-5)
    test = HOIStageDataset(tiny_dataset, StageConfig(stage="full"), split="test")
    assert len(test) == 2


def test_scenes_come_from_the_composer_passed_in(tiny_dataset, tmp_path) -> None:
    """The data layer does not import the scene layer: ``data synth --scenes`` passes the
    composer in, and a config asking for scenes without one (or the reverse) is refused."""
    from conftest_data import tiny_config
    from hoisynth.data.synth.generate import generate_dataset
    from hoisynth.errors import HoisynthError
    from hoisynth.scene.synth import compose_in_scene

    config = tiny_config(num_train=1, num_test=0)
    config.grasps_from = str(tiny_dataset)
    with pytest.raises(HoisynthError, match="without SynthConfig.scenes"):
        generate_dataset(tmp_path / "a", config, progress=False, composer=compose_in_scene)
    config.scenes = True
    with pytest.raises(HoisynthError, match="needs a scene composer"):
        generate_dataset(tmp_path / "b", config, progress=False)
    out = generate_dataset(tmp_path / "c", config, progress=False, composer=compose_in_scene)
    seq = HOISequence.load(out / "train" / "000000.npz")
    assert "scene" in seq.metadata and "scene_check" in seq.labels
