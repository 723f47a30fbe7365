"""Skinning, the two-sided parametric hand and mirroring, checked against independent answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoisynth.errors import HoisynthError
from hoisynth.hands.lbs import (
    axis_angle_to_rotmat,
    forward_kinematics,
    linear_blend_skinning,
    skin,
)
from hoisynth.hands.mano import close_boundary_loops, mano_data_from_dict
from hoisynth.hands.mirror import mirror_model_data, mirror_pose
from hoisynth.hands.model_data import KEYPOINT_SOURCES, MANO_PARENTS, HandModelData
from hoisynth.hands.parametric import HandInputError, ParametricHand
from mano_fixture import fake_mano_dict

F64 = torch.float64
REFLECT = torch.tensor([-1.0, 1.0, 1.0], dtype=F64)


@pytest.fixture(scope="module")
def right_data() -> HandModelData:
    """Watertight fake-MANO right hand (779 vertices) with made-up joint limits."""
    data = close_boundary_loops(mano_data_from_dict(fake_mano_dict("right", seed=3), "right"))
    lo = -np.linspace(0.2, 0.9, 45).reshape(15, 3)
    return dataclasses.replace(data, joint_limits=np.stack([lo, -0.5 * lo], axis=-1))


def _rand_pose(gen: torch.Generator, batch: int, scale: float = 0.6) -> tuple[torch.Tensor, ...]:
    go = torch.randn(batch, 3, generator=gen, dtype=F64) * scale
    hp = torch.randn(batch, 45, generator=gen, dtype=F64) * scale
    transl = torch.randn(batch, 3, generator=gen, dtype=F64) * 0.1
    betas = torch.randn(batch, 10, generator=gen, dtype=F64)
    return go, hp, transl, betas


# --------------------------------------------------------------------------------- rotations
def test_rodrigues_matches_scipy_and_is_smooth_at_zero() -> None:
    rng = np.random.default_rng(0)
    aa = np.concatenate(
        [rng.normal(size=(50, 3)) * 2.0, [[0, 0, 0], [1e-5, 0, 0], [0, 3e-4, 2e-4]]]
    )
    ours = axis_angle_to_rotmat(torch.from_numpy(aa)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)
    ours32 = axis_angle_to_rotmat(torch.from_numpy(aa).float()).numpy()
    np.testing.assert_allclose(ours32, Rotation.from_rotvec(aa).as_matrix(), atol=2e-6)
    # dR/dw at w = 0 is the cross-product generator: d R / d w_x = [[0,0,0],[0,0,-1],[0,1,0]].
    jac = torch.autograd.functional.jacobian(axis_angle_to_rotmat, torch.zeros(3, dtype=F64))
    gen_x = torch.tensor([[0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=F64)
    assert torch.isfinite(jac).all()
    torch.testing.assert_close(jac[..., 0], gen_x)


# --------------------------------------------------------------------------------- FK / LBS
def _rz(deg: float) -> torch.Tensor:
    return torch.from_numpy(Rotation.from_euler("z", deg, degrees=True).as_matrix())


def test_forward_kinematics_hand_computed_chain() -> None:
    # Chain 0 -> 1 -> 2 along +y, each joint turning 90 degrees about z.
    rest = torch.tensor([[[1.0, 0, 0], [1, 1, 0], [1, 2, 0]]], dtype=F64)
    rots = torch.stack([_rz(90), _rz(90), _rz(0)]).unsqueeze(0)
    posed, rel = forward_kinematics(rots, rest, (-1, 0, 1))
    # J1 = J0 + Rz90 (0,1,0) = (0,0,0); J2 = J1 + Rz180 (0,1,0) = (0,-1,0).
    expected = torch.tensor([[[1.0, 0, 0], [0, 0, 0], [0, -1, 0]]], dtype=F64)
    torch.testing.assert_close(posed, expected)
    # A point rigidly attached to joint 1, 0.5 along +x, ends at J1 + Rz180 (0.5,0,0).
    p = torch.tensor([1.5, 1.0, 0.0, 1.0], dtype=F64)
    torch.testing.assert_close(rel[0, 1] @ p, torch.tensor([-0.5, 0, 0, 1], dtype=F64))
    # Each rel transform maps its own rest joint to its posed joint.
    for j in range(3):
        torch.testing.assert_close(rel[0, j, :3, :3] @ rest[0, j] + rel[0, j, :3, 3], posed[0, j])


def test_forward_kinematics_rejects_bad_tree() -> None:
    rots = torch.eye(3, dtype=F64).expand(1, 3, 3, 3)
    with pytest.raises(ValueError, match="topologically"):
        forward_kinematics(rots, torch.zeros(1, 3, 3, dtype=F64), (-1, 2, 0))


def _reference_skin(data: HandModelData, pose: np.ndarray, betas: np.ndarray) -> np.ndarray:
    """Per-vertex loop version of MANO's formula with scipy rotations (independent check)."""
    v_shaped = data.v_template + data.shapedirs @ betas
    joints = data.j_regressor @ v_shaped
    rots = Rotation.from_rotvec(pose.reshape(16, 3)).as_matrix()
    feat = np.concatenate([(rots[j] - np.eye(3)).ravel() for j in range(1, 16)])
    v_posed = v_shaped + data.posedirs @ feat
    world = [None] * 16
    for j in range(16):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        p = data.parents[j]
        local[:3, 3] = joints[j] - (joints[p] if p >= 0 else 0.0)
        world[j] = local if p < 0 else world[p] @ local
    out = np.zeros_like(v_posed)
    for i in range(len(v_posed)):
        acc = np.zeros(3)
        for j in range(16):
            g = world[j]
            acc += data.skin_weights[i, j] * (g[:3, :3] @ (v_posed[i] - joints[j]) + g[:3, 3])
        out[i] = acc
    return out


def test_skin_matches_reference_loop(right_data: HandModelData) -> None:
    rng = np.random.default_rng(1)
    pose, betas = rng.normal(size=48) * 0.7, rng.normal(size=10)
    t = {
        k: torch.from_numpy(np.asarray(getattr(right_data, k), dtype=np.float64))
        for k in ("v_template", "shapedirs", "posedirs", "j_regressor", "skin_weights")
    }
    res = skin(
        torch.from_numpy(pose).reshape(1, 16, 3),
        torch.from_numpy(betas)[None],
        t["v_template"],
        t["shapedirs"],
        t["posedirs"],
        t["j_regressor"],
        t["skin_weights"],
        right_data.parents,
    )
    expected = _reference_skin(right_data, pose, betas)
    np.testing.assert_allclose(res.vertices[0].numpy(), expected, atol=1e-12)


def test_pose_corrective_entry_order() -> None:
    # One vertex, posedirs nonzero only at entry 9 * (j - 1) + 3 r + c for j = 2, r = 0, c = 1.
    posedirs = torch.zeros(1, 3, 135, dtype=F64)
    posedirs[0, 2, 9 * 1 + 3 * 0 + 1] = 1.0
    pose = torch.zeros(1, 16, 3, dtype=F64)
    pose[0, 2] = torch.tensor([0.3, -0.2, 0.5], dtype=F64)
    w = torch.zeros(1, 16, dtype=F64)
    w[0, 0] = 1.0  # attached to the unrotated root, so only the corrective moves it
    res = skin(
        pose,
        torch.zeros(1, 1, dtype=F64),
        torch.zeros(1, 3, dtype=F64),
        torch.zeros(1, 3, 1, dtype=F64),
        posedirs,
        torch.zeros(16, 1, dtype=F64),
        w,
        MANO_PARENTS,
    )
    r = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    torch.testing.assert_close(res.vertices[0, 0], torch.tensor([0, 0, r[0, 1]], dtype=F64))


def test_identity_pose_returns_shaped_template(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data, flat_hand_mean=True, dtype=F64)
    betas = torch.linspace(-1, 1, 10, dtype=F64)[None]
    out = hand(torch.zeros(1, 3), torch.zeros(1, 45), betas=betas)
    shaped = torch.from_numpy(right_data.v_template + right_data.shapedirs @ betas[0].numpy())
    torch.testing.assert_close(out.vertices[0], shaped)
    v = torch.randn(2, 5, 3, dtype=F64)
    eye = torch.eye(4, dtype=F64).expand(2, 16, 4, 4)
    w = torch.softmax(torch.randn(5, 16, dtype=F64), -1)
    torch.testing.assert_close(linear_blend_skinning(v, None, eye, w), v)


# --------------------------------------------------------------------------------- the hand
def test_global_orient_is_rigid_about_wrist(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data, dtype=F64)
    gen = torch.Generator().manual_seed(0)
    go, hp, transl, betas = _rand_pose(gen, 3)
    base = hand(torch.zeros_like(go), hp, transl, betas)
    rotated = hand(go, hp, transl, betas)
    rot = axis_angle_to_rotmat(go)  # (B, 3, 3)
    wrist = base.skeleton_joints[:, :1]
    expected = (base.vertices - wrist) @ rot.transpose(1, 2) + wrist
    torch.testing.assert_close(rotated.vertices, expected)
    torch.testing.assert_close(rotated.skeleton_joints[:, 0], base.skeleton_joints[:, 0])


def test_keypoints_scale_and_translation(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data, dtype=F64)
    gen = torch.Generator().manual_seed(1)
    go, hp, transl, betas = _rand_pose(gen, 2)
    plain = hand(go, hp, betas=betas)
    tips = right_data.tip_vertex_ids
    for k, src in enumerate(KEYPOINT_SOURCES):
        want = plain.skeleton_joints[:, src] if src >= 0 else plain.vertices[:, tips[-src - 1]]
        torch.testing.assert_close(plain.joints[:, k], want)
    scale = torch.tensor([0.5, 2.0], dtype=F64)
    big = hand(go, hp, transl, betas, scale=scale)
    wrist = plain.skeleton_joints[:, :1]
    s = scale[:, None, None]
    torch.testing.assert_close(big.vertices, s * (plain.vertices - wrist) + wrist + transl[:, None])
    torch.testing.assert_close(big.joints, s * (plain.joints - wrist) + wrist + transl[:, None])
    assert big.vertices.shape == (2, 779, 3) and big.faces.shape == (1554, 3)


def test_batching_and_dtypes(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data)
    assert hand.right_v_template.dtype == torch.float32
    gen = torch.Generator().manual_seed(2)
    go, hp, transl, betas = (x.float() for x in _rand_pose(gen, 7))
    full = hand(go, hp, transl, betas)
    assert full.vertices.dtype == torch.float32 and full.joints.shape == (7, 21, 3)
    for i in (0, 4, 6):
        one = hand(go[i : i + 1], hp[i : i + 1], transl[i : i + 1], betas[i : i + 1])
        torch.testing.assert_close(one.vertices[0], full.vertices[i], atol=1e-6, rtol=1e-5)
    hand64 = ParametricHand(right_data).double()  # .double() casts the float32 buffers
    assert hand64.right_posedirs.dtype == F64 and hand64.right_faces.dtype == torch.long
    out64 = hand64(go.double(), hp.double(), transl.double(), betas.double())
    assert out64.vertices.dtype == F64
    torch.testing.assert_close(out64.vertices.float(), full.vertices, atol=1e-5, rtol=1e-4)
    # (S,) betas broadcast over the batch; fewer betas than the model are zero-padded.
    a = hand64(go.double(), hp.double(), betas=betas[0].double())
    b = hand64(go.double(), hp.double(), betas=betas[:1].double().expand(7, 10))
    torch.testing.assert_close(a.vertices, b.vertices)
    c = hand64(go.double(), hp.double(), betas=torch.zeros(7, 4, dtype=F64))
    torch.testing.assert_close(c.vertices, hand64(go.double(), hp.double()).vertices)


def test_gradients_flow_to_pose_and_shape(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data, flat_hand_mean=True, dtype=F64)
    go = torch.zeros(2, 3, dtype=F64, requires_grad=True)  # zero: the Rodrigues edge case
    hp = (torch.randn(2, 45, dtype=F64) * 0.3).requires_grad_()
    betas = torch.zeros(2, 10, dtype=F64, requires_grad=True)
    out = hand(go, hp, betas=betas)
    (out.vertices.square().sum() + out.joints.sum()).backward()
    for g in (go.grad, hp.grad, betas.grad):
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0
    # Gradient check against finite differences on a small function of the pose.
    f = lambda p: hand(go.detach()[:1] + 0.1, p, betas=betas.detach()[:1]).joints[0, 8]  # noqa: E731
    assert torch.autograd.gradcheck(f, (hp.detach()[:1].clone().requires_grad_(),), fast_mode=True)


def test_pca_round_trip_and_flat_mean(right_data: HandModelData) -> None:
    pca = ParametricHand(right_data, use_pca=True, num_pca_comps=12, dtype=F64)
    axis = ParametricHand(right_data, dtype=F64)
    flat = ParametricHand(right_data, flat_hand_mean=True, dtype=F64)
    gen = torch.Generator().manual_seed(3)
    coeffs = torch.randn(4, 12, generator=gen, dtype=F64)
    full = pca.pose_from_pca(coeffs, "right")
    torch.testing.assert_close(pca.pca_from_pose(full, "right"), coeffs)
    comps = torch.from_numpy(right_data.pca_components[:12])
    mean = torch.from_numpy(right_data.pca_mean)
    torch.testing.assert_close(full, coeffs @ comps + mean)
    go = torch.randn(4, 3, generator=gen, dtype=F64) * 0.3
    a, b = pca(go, coeffs), axis(go, full - mean)
    torch.testing.assert_close(a.vertices, b.vertices)
    torch.testing.assert_close(a.full_pose, b.full_pose)
    # flat_hand_mean: zero hand_pose is the flat hand, otherwise the mean pose.
    zeros = torch.zeros(4, 45, dtype=F64)
    torch.testing.assert_close(flat(go, zeros).full_pose, zeros)
    torch.testing.assert_close(axis(go, zeros).full_pose, mean.expand(4, 45))
    torch.testing.assert_close(flat(go, mean.expand(4, 45)).vertices, axis(go, zeros).vertices)
    # Least squares: a pose outside the 12-D span projects onto it.
    pose = torch.randn(3, 45, generator=gen, dtype=F64)
    proj = pca.pose_from_pca(pca.pca_from_pose(pose, "left"), "left")
    resid = pose - proj
    comps_l = pca.left_pca_components[:12]
    torch.testing.assert_close(resid @ comps_l.T, torch.zeros(3, 12, dtype=F64))


def test_input_validation_messages(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data)
    go, hp = torch.zeros(2, 3), torch.zeros(2, 45)
    bad = [
        dict(global_orient=torch.zeros(3), hand_pose=hp),
        dict(global_orient=go, hand_pose=torch.zeros(2, 24)),
        dict(global_orient=go, hand_pose=torch.zeros(3, 45)),
        dict(global_orient=go, hand_pose=hp, transl=torch.zeros(2, 2)),
        dict(global_orient=go, hand_pose=hp, betas=torch.zeros(2, 11)),
        dict(global_orient=go, hand_pose=hp, scale=-1.0),
        dict(global_orient=go, hand_pose=hp, side="middle"),
    ]
    for kwargs in bad:
        with pytest.raises(HandInputError) as info:
            hand(**kwargs)
        assert isinstance(info.value, HoisynthError) and "\n" not in str(info.value)
    with pytest.raises(HandInputError, match="num_pca_comps"):
        ParametricHand(right_data, use_pca=True, num_pca_comps=46)
    with pytest.raises(ValueError, match="expected 'right'"):
        ParametricHand(mirror_model_data(right_data))


def test_clamp_to_limits(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data, dtype=F64)
    pose = torch.linspace(-2, 2, 90, dtype=F64).reshape(2, 45)
    lim = right_data.joint_limits.reshape(45, 2)
    expected = np.clip(pose.numpy(), lim[:, 0], lim[:, 1])
    np.testing.assert_allclose(hand.clamp_to_limits(pose, "right").numpy(), expected)
    # Left limits are the mirror image: clamping a mirrored pose gives the mirrored clamp.
    sign = torch.tensor([1.0, -1.0, -1.0], dtype=F64).repeat(15)
    torch.testing.assert_close(
        hand.clamp_to_limits(pose * sign, "left"), torch.from_numpy(expected) * sign
    )
    no_limits = ParametricHand(dataclasses.replace(right_data, joint_limits=None))
    with pytest.raises(HandInputError, match="no joint limits"):
        no_limits.clamp_to_limits(pose.float())


def test_rest_joints_and_faces(right_data: HandModelData) -> None:
    hand = ParametricHand(right_data, dtype=F64)
    betas = torch.randn(3, 10, dtype=F64)
    joints = hand.rest_joints("right", betas)
    shaped = right_data.v_template + np.einsum("vcs,bs->bvc", right_data.shapedirs, betas.numpy())
    np.testing.assert_allclose(joints.numpy(), right_data.j_regressor @ shaped, atol=1e-12)
    assert hand.rest_joints("left").shape == (16, 3) and hand.num_betas == 10
    torch.testing.assert_close(hand.faces("left"), torch.from_numpy(right_data.faces[:, [0, 2, 1]]))


# --------------------------------------------------------------------------------- mirroring
def test_mirror_model_data_is_an_outward_involution(right_data: HandModelData) -> None:
    left = mirror_model_data(right_data)
    assert left.side == "left"
    mesh = trimesh.Trimesh(left.v_template, left.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(
        mesh.volume, trimesh.Trimesh(right_data.v_template, right_data.faces, process=False).volume
    )
    back = mirror_model_data(left)
    for key in ("v_template", "faces", "shapedirs", "posedirs", "pca_components", "joint_limits"):
        np.testing.assert_array_equal(getattr(back, key), getattr(right_data, key))
    assert left.joint_limits is not None
    assert (left.joint_limits[..., 0] <= left.joint_limits[..., 1]).all()


@pytest.mark.parametrize("use_pca", [False, True])
def test_mirrored_pose_gives_mirrored_mesh(right_data: HandModelData, use_pca: bool) -> None:
    """The key property: left(mirror_pose(p)) == reflect(right(p)), vertex for vertex."""
    hand = ParametricHand(right_data, use_pca=use_pca, num_pca_comps=45, dtype=F64)
    gen = torch.Generator().manual_seed(4)
    go, hp, transl, betas = _rand_pose(gen, 3)
    scale = torch.tensor([1.0, 0.8, 1.3], dtype=F64)
    right = hand(go, hp, transl, betas, scale=scale, side="right")
    for model in (None, hand) if not use_pca else (hand,):
        lgo, lhp, ltr = mirror_pose(go, hp, transl, model=model, betas=betas)
        left = hand(lgo, lhp, ltr, betas, scale=scale, side="left")
        torch.testing.assert_close(left.vertices, right.vertices * REFLECT, atol=1e-12, rtol=0)
        torch.testing.assert_close(left.joints, right.joints * REFLECT, atol=1e-12, rtol=0)
    # And back again.
    rgo, rhp, rtr = mirror_pose(lgo, lhp, ltr, model=hand, betas=betas, from_side="left")
    torch.testing.assert_close(torch.cat([rgo, rhp, rtr], 1), torch.cat([go, hp, transl], 1))


def test_mirror_pose_uses_rest_wrists_for_offset_left(right_data: HandModelData) -> None:
    # A left hand that mirrors the right relative to its wrist but sits elsewhere (like MANO).
    mirrored = mirror_model_data(right_data)
    offset = np.array([0.03, -0.01, 0.02])
    left = dataclasses.replace(mirrored, v_template=mirrored.v_template + offset)
    hand = ParametricHand(right_data, left, dtype=F64)
    gen = torch.Generator().manual_seed(5)
    go, hp, transl, betas = _rand_pose(gen, 2)
    right = hand(go, hp, transl, betas)
    lgo, lhp, ltr = mirror_pose(go, hp, transl, model=hand, betas=betas)
    exact = hand(lgo, lhp, ltr, betas, side="left")
    torch.testing.assert_close(exact.vertices, right.vertices * REFLECT, atol=1e-12, rtol=0)
    lgo, lhp, ltr = mirror_pose(go, hp, transl)  # naive: reflected translation only
    naive = hand(lgo, lhp, ltr, betas, side="left")
    err = (naive.vertices - right.vertices * REFLECT).norm(dim=-1)
    torch.testing.assert_close(err, torch.full_like(err, float(np.linalg.norm(offset))))


def test_mirror_pose_rejects_bad_shapes() -> None:
    with pytest.raises(HoisynthError, match="hand_pose"):
        mirror_pose(torch.zeros(1, 3), torch.zeros(1, 10))
    with pytest.raises(HoisynthError, match="global_orient"):
        mirror_pose(torch.zeros(3), torch.zeros(1, 45))
