import numpy as np
import pytest
import torch
import trimesh

from hoisynth.errors import HoisynthError
from hoisynth.hands.mirror import mirror_axis_angle
from hoisynth.hands.openhand import (
    OpenHand,
    load_openhand_arrays,
    load_openhand_data,
    openhand_pose,
    openhand_pose_names,
    palm_frame,
)
from hoisynth.hands.openhand import poses as P
from hoisynth.hands.openhand.build import BuildConfig, build_arrays
from hoisynth.hands.openhand.mesh_build import MeshConfig
from hoisynth.hands.openhand.skeleton import build_skeleton
from hoisynth.hands.parametric import ParametricHand


@pytest.fixture(scope="module")
def hand():
    return OpenHand(flat_hand_mean=True).double()


@pytest.fixture(scope="module")
def data():
    return load_openhand_data("right")


def _pose(hand, name):
    with torch.no_grad():
        return hand(torch.zeros(1, 3, dtype=torch.float64), hand.library_pose(name))


def test_mesh_is_closed_single_component(data):
    m = trimesh.Trimesh(data.v_template, data.faces, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.is_volume
    assert m.volume > 2.0e-4  # > 200 ml, positive: outward winding
    assert len(m.split(only_watertight=False)) == 1
    assert 2000 <= data.num_vertices <= 5000
    data.validate()


def test_proportions_of_adult_right_hand(hand, data):
    out = _pose(hand, "flat")
    k = out.joints[0].numpy()
    assert 0.18 <= np.linalg.norm(k[12] - k[0]) <= 0.19  # wrist -> middle tip
    v, w = data.v_template, data.skin_weights
    band = (v[:, 0] > 0.07) & (v[:, 0] < 0.09) & (w[:, 13:16].sum(1) < 0.5)  # knuckles
    width = np.ptp(v[band, 2])
    assert 0.08 <= width <= 0.09
    # thumb on the radial (+z) side, fingers along +x, palm facing +y (documented frame)
    assert k[4, 2] > k[8, 2] > k[12, 2] > k[16, 2] > k[20, 2]
    assert np.all(k[[8, 12, 16, 20], 0] > 0.14)
    thumb_cmc = out.skeleton_joints[0, 13].numpy()
    assert thumb_cmc[1] > 0.005 and thumb_cmc[2] > 0.01  # palmar, radial
    pf = palm_frame("right")
    inside = trimesh.Trimesh(data.v_template, data.faces).contains(
        [pf.center - 0.005 * pf.normal, pf.center + 0.006 * pf.normal]
    )
    assert inside.tolist() == [True, False]  # centre lies on the palm skin, normal points out


def test_regressor_and_skin_weights(data):
    sk = build_skeleton()
    assert np.abs(data.j_regressor @ data.v_template - sk.joints).max() < 1e-6
    assert (data.j_regressor >= 0).all()
    assert np.allclose(data.j_regressor.sum(1), 1.0, atol=1e-5)
    w = data.skin_weights
    assert (w >= 0).all() and np.allclose(w.sum(1), 1.0, atol=1e-5)
    assert (np.count_nonzero(data.j_regressor, axis=1) >= 4).all()  # spread, not one vertex
    tips = data.v_template[data.tip_vertex_ids]
    assert np.linalg.norm(tips - sk.tips, axis=1).max() < 0.005
    assert not data.posedirs.any()


def test_forward_matches_independent_rigid_kinematics(hand):
    sk = build_skeleton()
    rng = np.random.default_rng(3)
    lim = P.anatomical_ranges()
    ang = rng.uniform(lim[..., 0], lim[..., 1])
    pose = torch.as_tensor(P.anatomical_to_pose(ang, sk))[None]
    with torch.no_grad():
        out = hand(torch.zeros(1, 3, dtype=torch.float64), pose)
    joints, posed = P.forward_points(ang, sk, {15: sk.tips[:1]})
    assert np.abs(out.skeleton_joints[0].numpy() - joints).max() < 1e-5
    assert np.linalg.norm(out.joints[0, 4].numpy() - posed[15][0]) < 0.006
    assert isinstance(hand, ParametricHand) and hand.name == "openhand"


def test_fist_and_pinch(hand):
    pf = palm_frame("right")
    k = _pose(hand, "fist").joints[0].numpy()
    d = np.linalg.norm(k[[8, 12, 16, 20]] - pf.center, axis=1)
    assert d.max() < 0.035, d
    k = _pose(hand, "pinch").joints[0].numpy()
    assert np.linalg.norm(k[4] - k[8]) < 0.015
    flat = _pose(hand, "flat").joints[0].numpy()
    assert np.linalg.norm(flat[4] - flat[8]) > 0.05


def test_library_within_limits_and_bending_is_smooth(hand, data):
    lim = data.joint_limits.reshape(45, 2)
    names = openhand_pose_names()
    assert {"flat", "fist", "pinch", "tripod", "lateral_pinch", "power_45mm", "hook", "ok"} <= set(
        names
    )
    for name in names:
        p = openhand_pose(name)
        assert np.all(p >= lim[:, 0] - 1e-5) and np.all(p <= lim[:, 1] + 1e-5), name
    # large flexion: no edge stretches more than 2.5x, none collapses
    m = trimesh.Trimesh(data.v_template, data.faces, process=False)
    e = m.edges_unique
    rest = np.linalg.norm(data.v_template[e[:, 0]] - data.v_template[e[:, 1]], axis=1)
    v = _pose(hand, "fist").vertices[0].numpy()
    posed = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    ratio = posed / rest
    assert ratio.max() < 2.5 and ratio.min() > 0.2


def test_pca_reconstructs_library_poses(data):
    comps = data.pca_components
    assert np.allclose(comps @ comps.T, np.eye(45), atol=1e-5)
    var = load_openhand_arrays()["pca_variance"]
    assert np.all(np.diff(var) <= 1e-9)
    hand = OpenHand(use_pca=True, num_pca_comps=24).double()
    for name in openhand_pose_names():
        p = torch.as_tensor(openhand_pose(name))[None]
        rec = hand.pose_from_pca(hand.pca_from_pose(p))
        assert torch.linalg.norm(rec - p) < 0.1, name  # radians, over all 45 components


def test_left_is_mirror_of_right(hand):
    rng = np.random.default_rng(0)
    go = torch.as_tensor(rng.normal(0, 0.3, (2, 3)))
    pose = torch.as_tensor(np.stack([openhand_pose("tripod"), openhand_pose("fist")]))
    with torch.no_grad():
        r = hand(go, pose, side="right")
        lft = hand(mirror_axis_angle(go), mirror_axis_angle(pose), side="left")
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    assert torch.allclose(lft.vertices, r.vertices * flip, atol=1e-6)
    assert torch.allclose(lft.joints, r.joints * flip, atol=1e-6)
    left = load_openhand_data("left")
    assert trimesh.Trimesh(left.v_template, left.faces, process=False).volume > 0
    assert np.allclose(palm_frame("left").finger_dir, [-1, 0, 0])
    assert np.allclose(
        openhand_pose("pinch", "left"),
        mirror_axis_angle(torch.tensor(openhand_pose("pinch"))).numpy(),
    )


def test_shape_blend_shapes(hand):
    with torch.no_grad():
        base = hand.rest_joints("right")
        betas = torch.zeros(10, dtype=torch.float64)
        betas[0] = 1.0
        big = hand.rest_joints("right", betas)
        betas[:] = 0
        betas[2] = 1.0
        long_fingers = hand.rest_joints("right", betas)
    assert torch.allclose(big, 1.05 * base, atol=2e-4)  # beta 0: overall scale
    mid = (long_fingers[6] - long_fingers[4]).norm() / (base[6] - base[4]).norm()
    assert 1.04 < mid < 1.08  # beta 2: finger length, palm unchanged
    assert (long_fingers[0] - base[0]).norm() < 1e-4


def test_bad_side_and_pose_names_raise():
    with pytest.raises(HoisynthError):
        load_openhand_data("middle")
    with pytest.raises(HoisynthError):
        openhand_pose("jazz_hands")
    with pytest.raises(HoisynthError):
        palm_frame("up")


def test_build_is_deterministic_on_a_coarse_grid():
    cfg = BuildConfig(
        mesh=MeshConfig(voxel=0.003, target_faces=1500, smooth_iterations=2), pca_samples=300
    )
    a = build_arrays(cfg)
    b = build_arrays(cfg)
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
    m = trimesh.Trimesh(a["v_template"], a["faces"], process=False)
    assert m.is_watertight and m.volume > 0
