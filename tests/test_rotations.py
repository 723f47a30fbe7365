"""Rotation conversions checked against scipy.spatial.transform.Rotation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from hoisynth.geometry import rotations as rot

N = 1000


def _wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """scipy's (x, y, z, w) to canonical (w, x, y, z) with w >= 0."""
    q = q_xyzw[..., [3, 0, 1, 2]].copy()
    q[q[..., 0] < 0] *= -1
    return q


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return q_wxyz[..., [1, 2, 3, 0]]


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def aa_random() -> np.ndarray:
    return Rotation.random(N, random_state=7).as_rotvec()


@pytest.fixture
def aa_small(rng: np.random.Generator) -> np.ndarray:
    angles = 10.0 ** rng.uniform(-8, -4, size=N)
    return _unit(rng, N) * angles[:, None]


@pytest.fixture
def aa_near_pi(rng: np.random.Generator) -> np.ndarray:
    delta = 10.0 ** rng.uniform(-9, -6, size=N)
    return _unit(rng, N) * (np.pi - delta)[:, None]


def _t(x: np.ndarray, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    return torch.tensor(x, dtype=dtype)


# ---------------------------------------------------------------- axis-angle -> matrix


@pytest.mark.parametrize("which", ["aa_random", "aa_small", "aa_near_pi"])
def test_axis_angle_to_matrix_matches_scipy(which: str, request: pytest.FixtureRequest) -> None:
    aa = request.getfixturevalue(which)
    expected = Rotation.from_rotvec(aa).as_matrix()
    got64 = rot.axis_angle_to_matrix(_t(aa)).numpy()
    np.testing.assert_allclose(got64, expected, atol=1e-14)
    got32 = rot.axis_angle_to_matrix(_t(aa, torch.float32))
    assert got32.dtype == torch.float32
    np.testing.assert_allclose(got32.numpy(), expected, atol=2e-6)


def test_axis_angle_to_matrix_large_angles(rng: np.random.Generator) -> None:
    # Angles beyond pi (up to 3 pi) are valid inputs and must wrap correctly.
    aa = _unit(rng, N) * rng.uniform(0, 3 * np.pi, size=N)[:, None]
    expected = Rotation.from_rotvec(aa).as_matrix()
    np.testing.assert_allclose(rot.axis_angle_to_matrix(_t(aa)).numpy(), expected, atol=1e-13)


def test_axis_angle_to_matrix_zero_is_identity() -> None:
    for dtype in (torch.float32, torch.float64):
        m = rot.axis_angle_to_matrix(torch.zeros(2, 3, dtype=dtype))
        assert torch.equal(m, torch.eye(3, dtype=dtype).expand(2, 3, 3))


# ---------------------------------------------------------------- matrix -> axis-angle


@pytest.mark.parametrize("which", ["aa_random", "aa_small", "aa_near_pi"])
def test_matrix_to_axis_angle_matches_scipy_float64(
    which: str, request: pytest.FixtureRequest
) -> None:
    aa = request.getfixturevalue(which)
    m = Rotation.from_rotvec(aa).as_matrix()
    got = rot.matrix_to_axis_angle(_t(m)).numpy()
    # Angles < pi have a unique axis-angle, so the input itself is the answer; small angles are
    # compared relatively (1e-8 rad needs better than absolute 1e-14 to be meaningful).
    tol = {"aa_random": 1e-13, "aa_small": 1e-15, "aa_near_pi": 1e-12}[which]
    np.testing.assert_allclose(got, aa, atol=tol, rtol=1e-9)


def test_matrix_to_axis_angle_near_pi_is_accurate(aa_near_pi: np.ndarray) -> None:
    # Angle within 1e-6 of pi: the recovered angle error must be tiny compared to 1e-6. The
    # matrices are products R_a @ (R_a^T R), as in real pipelines: rounding then perturbs the
    # antisymmetric part (scipy's own matrices have it exact, which would hide a trace-based
    # method's 1e-16 / (pi - angle) error).
    ra = Rotation.random(N, random_state=11).as_matrix()
    m = ra @ (ra.transpose(0, 2, 1) @ Rotation.from_rotvec(aa_near_pi).as_matrix())
    got = rot.matrix_to_axis_angle(_t(m)).numpy()
    angle_err = np.abs(np.linalg.norm(got, axis=1) - np.linalg.norm(aa_near_pi, axis=1))
    assert angle_err.max() < 1e-13
    axis_cos = np.sum(got * aa_near_pi, axis=1) / (
        np.linalg.norm(got, axis=1) * np.linalg.norm(aa_near_pi, axis=1)
    )
    assert axis_cos.min() > 1 - 1e-13


def test_matrix_to_axis_angle_exactly_pi(rng: np.random.Generator) -> None:
    axes = _unit(rng, 50)
    m = Rotation.from_rotvec(axes * np.pi).as_matrix()
    got = rot.matrix_to_axis_angle(_t(m)).numpy()
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), np.pi, atol=1e-12)
    # Axis is defined up to sign at exactly pi.
    np.testing.assert_allclose(np.abs(np.sum(got * axes, axis=1)), np.pi, atol=1e-12)


@pytest.mark.parametrize("which", ["aa_random", "aa_small", "aa_near_pi"])
def test_matrix_to_axis_angle_float32(which: str, request: pytest.FixtureRequest) -> None:
    aa = request.getfixturevalue(which)
    m = Rotation.from_rotvec(aa).as_matrix()
    got = rot.matrix_to_axis_angle(_t(m, torch.float32))
    assert got.dtype == torch.float32
    # Compare rotations (near pi float32 cannot tell the axis sign apart).
    angle = (
        Rotation.from_rotvec(got.double().numpy()).inv() * Rotation.from_rotvec(aa)
    ).magnitude()
    assert angle.max() < 2e-6
    assert np.isfinite(got.numpy()).all()


# ---------------------------------------------------------------- quaternions


@pytest.mark.parametrize("which", ["aa_random", "aa_small", "aa_near_pi"])
def test_quaternion_conversions_match_scipy(which: str, request: pytest.FixtureRequest) -> None:
    aa = request.getfixturevalue(which)
    r = Rotation.from_rotvec(aa)
    q_ref = _wxyz(r.as_quat())
    m_ref = r.as_matrix()

    q_from_aa = rot.axis_angle_to_quaternion(_t(aa)).numpy()
    np.testing.assert_allclose(q_from_aa, q_ref, atol=1e-15 if which == "aa_small" else 1e-14)
    q_from_m = rot.matrix_to_quaternion(_t(m_ref)).numpy()
    np.testing.assert_allclose(q_from_m, q_ref, atol=1e-14)
    assert (q_from_m[:, 0] >= 0).all() and (q_from_aa[:, 0] >= 0).all()
    np.testing.assert_allclose(np.linalg.norm(q_from_m, axis=1), 1.0, atol=1e-14)

    np.testing.assert_allclose(rot.quaternion_to_matrix(_t(q_ref)).numpy(), m_ref, atol=1e-14)
    np.testing.assert_allclose(
        rot.quaternion_to_axis_angle(_t(q_ref)).numpy(), aa, atol=1e-13, rtol=1e-9
    )


def test_quaternion_to_axis_angle_any_sign_and_norm(aa_random: np.ndarray) -> None:
    q = _wxyz(Rotation.from_rotvec(aa_random).as_quat())
    scaled = -3.5 * q  # negative real part and non-unit norm: same rotation
    np.testing.assert_allclose(
        rot.quaternion_to_axis_angle(_t(scaled)).numpy(), aa_random, atol=1e-13
    )
    np.testing.assert_allclose(
        rot.quaternion_to_matrix(_t(scaled)).numpy(),
        Rotation.from_rotvec(aa_random).as_matrix(),
        atol=1e-14,
    )


def test_axis_angle_to_quaternion_beyond_pi_is_canonical(rng: np.random.Generator) -> None:
    aa = _unit(rng, N) * rng.uniform(np.pi, 2 * np.pi, size=N)[:, None]
    q = rot.axis_angle_to_quaternion(_t(aa)).numpy()
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(q, _wxyz(Rotation.from_rotvec(aa).as_quat()), atol=1e-14)


def test_quaternion_multiply_and_invert(rng: np.random.Generator) -> None:
    ra = Rotation.random(N, random_state=1)
    rb = Rotation.random(N, random_state=2)
    qa, qb = _t(_wxyz(ra.as_quat())), _t(_wxyz(rb.as_quat()))
    prod = rot.quaternion_multiply(qa, qb).numpy()
    np.testing.assert_allclose(prod, _wxyz((ra * rb).as_quat()), atol=1e-14)
    raw = rot.quaternion_multiply(-qa, qb, canonical=False).numpy()
    np.testing.assert_allclose(raw, -rot.quaternion_multiply(qa, qb, canonical=False).numpy())

    inv = rot.quaternion_invert(qa).numpy()
    np.testing.assert_allclose(inv, _wxyz(ra.inv().as_quat()), atol=1e-15)
    ident = rot.quaternion_multiply(qa, rot.quaternion_invert(qa)).numpy()
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-15)
    # Non-unit quaternions invert properly too.
    scaled = 2.0 * qa
    ident2 = rot.quaternion_multiply(scaled, rot.quaternion_invert(scaled)).numpy()
    np.testing.assert_allclose(ident2, np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-15)


# ---------------------------------------------------------------- 6D


def test_rotation_6d_is_first_two_columns(aa_random: np.ndarray) -> None:
    m = Rotation.from_rotvec(aa_random).as_matrix()
    d6 = rot.matrix_to_rotation_6d(_t(m)).numpy()
    np.testing.assert_array_equal(d6[:, :3], m[:, :, 0])
    np.testing.assert_array_equal(d6[:, 3:], m[:, :, 1])
    np.testing.assert_allclose(rot.rotation_6d_to_matrix(_t(d6)).numpy(), m, atol=1e-15)
    np.testing.assert_allclose(rot.axis_angle_to_rotation_6d(_t(aa_random)).numpy(), d6, atol=1e-15)
    back = rot.rotation_6d_to_axis_angle(_t(d6)).numpy()
    np.testing.assert_allclose(back, aa_random, atol=1e-13)


def test_rotation_6d_gram_schmidt_on_arbitrary_input(rng: np.random.Generator) -> None:
    d6 = rng.normal(size=(N, 6)) * rng.uniform(0.1, 10.0, size=(N, 1))
    m = rot.rotation_6d_to_matrix(_t(d6)).numpy()
    np.testing.assert_allclose(m.transpose(0, 2, 1) @ m, np.tile(np.eye(3), (N, 1, 1)), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-14)
    a0, a1 = d6[:, :3], d6[:, 3:]
    # Reference Gram-Schmidt via QR: Q's columns match b0, b1 up to the sign of R's diagonal.
    for i in range(0, N, 97):
        q, r = np.linalg.qr(np.stack([a0[i], a1[i]], axis=1))
        q = q * np.sign(np.diag(r))
        np.testing.assert_allclose(m[i, :, :2], q, atol=1e-14)


# ---------------------------------------------------------------- points, geodesic, slerp


def test_rotate_points_match_scipy_with_broadcasting(rng: np.random.Generator) -> None:
    b, n = 20, 30
    r = Rotation.random(b, random_state=3)
    pts = rng.normal(size=(b, n, 3))
    expected = np.stack([r[i].apply(pts[i]) for i in range(b)])
    q = _t(_wxyz(r.as_quat()))[:, None]  # (B, 1, 4)
    m = _t(r.as_matrix())[:, None]  # (B, 1, 3, 3)
    np.testing.assert_allclose(
        rot.rotate_points_quaternion(q, _t(pts)).numpy(), expected, atol=1e-14
    )
    np.testing.assert_allclose(rot.rotate_points_matrix(m, _t(pts)).numpy(), expected, atol=1e-14)
    # Non-unit quaternion: rotation only, no scaling.
    np.testing.assert_allclose(
        rot.rotate_points_quaternion(3.0 * q, _t(pts)).numpy(), expected, atol=1e-13
    )


@pytest.mark.parametrize("which", ["aa_random", "aa_small", "aa_near_pi"])
def test_geodesic_angle_matches_scipy(
    which: str, request: pytest.FixtureRequest, aa_random: np.ndarray
) -> None:
    rel = request.getfixturevalue(which)
    r1 = Rotation.from_rotvec(aa_random)
    r2 = r1 * Rotation.from_rotvec(rel)
    got = rot.geodesic_angle(_t(r1.as_matrix()), _t(r2.as_matrix())).numpy()
    expected = np.linalg.norm(rel, axis=1)
    # Products of two matrices cost a few ulps; near 0 the angle error stays absolute ~1e-15.
    np.testing.assert_allclose(got, expected, atol=5e-15 if which == "aa_small" else 1e-13)
    assert rot.geodesic_angle(_t(r1.as_matrix()), _t(r1.as_matrix())).abs().max() < 1e-15


def test_slerp_matches_scipy(rng: np.random.Generator) -> None:
    n = 200
    r0 = Rotation.random(n, random_state=4)
    r1 = Rotation.random(n, random_state=5)
    t = rng.uniform(0, 1, size=n)
    q0 = _wxyz(r0.as_quat())
    q1 = _wxyz(r1.as_quat())
    got = rot.quaternion_slerp(_t(q0), _t(-q1), _t(t)).numpy()  # -q1: same rotation
    expected = np.stack(
        [
            _wxyz(Slerp([0.0, 1.0], Rotation.concatenate([r0[i], r1[i]]))([t[i]]).as_quat())[0]
            for i in range(n)
        ]
    )
    np.testing.assert_allclose(got, expected, atol=1e-13)
    np.testing.assert_allclose(rot.quaternion_slerp(_t(q0), _t(q1), 0.0).numpy(), q0, atol=1e-15)
    np.testing.assert_allclose(rot.quaternion_slerp(_t(q0), _t(q1), 1.0).numpy(), q1, atol=1e-15)
    # Identical and nearly identical endpoints stay finite and exact.
    same = rot.quaternion_slerp(_t(q0), _t(q0), _t(t)).numpy()
    np.testing.assert_allclose(same, q0, atol=1e-15)
    tiny = _wxyz((r0 * Rotation.from_rotvec(_unit(rng, n) * 1e-9)).as_quat())
    mid = rot.quaternion_slerp(_t(q0), _t(tiny), 0.5).numpy()
    assert np.isfinite(mid).all()
    np.testing.assert_allclose(mid, q0, atol=1e-9)


def test_random_quaternions_uniform_and_seeded() -> None:
    g = torch.Generator().manual_seed(0)
    q = rot.random_quaternions(20000, generator=g, dtype=torch.float64)
    assert q.shape == (20000, 4) and (q[:, 0] >= 0).all()
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0, atol=1e-15)
    # Haar measure: E[R] = 0 (a biased sampler, e.g. uniform axis-angle, fails this).
    mean = rot.quaternion_to_matrix(q).mean(0).numpy()
    assert np.abs(mean).max() < 0.02
    g2 = torch.Generator().manual_seed(0)
    assert torch.equal(q, rot.random_quaternions(20000, generator=g2, dtype=torch.float64))


def test_skew_is_cross_product(rng: np.random.Generator) -> None:
    v, u = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    got = (rot.skew(_t(v)) @ _t(u)[..., None])[..., 0].numpy()
    np.testing.assert_allclose(got, np.cross(v, u), atol=1e-14)


# ---------------------------------------------------------------- batching, dtypes, errors


def test_arbitrary_leading_dims_and_dtype(aa_random: np.ndarray) -> None:
    aa = _t(aa_random[:60]).reshape(3, 4, 5, 3)
    m = rot.axis_angle_to_matrix(aa)
    assert m.shape == (3, 4, 5, 3, 3)
    assert rot.matrix_to_quaternion(m).shape == (3, 4, 5, 4)
    assert rot.matrix_to_rotation_6d(m).shape == (3, 4, 5, 6)
    assert rot.geodesic_angle(m, m[:1]).shape == (3, 4, 5)
    np.testing.assert_allclose(
        rot.matrix_to_axis_angle(m).reshape(-1, 3).numpy(), aa_random[:60], atol=1e-13
    )
    for fn, shape in [
        (rot.axis_angle_to_matrix, (3,)),
        (rot.axis_angle_to_quaternion, (3,)),
        (rot.quaternion_to_axis_angle, (4,)),
        (rot.quaternion_to_matrix, (4,)),
        (rot.matrix_to_quaternion, (3, 3)),
        (rot.matrix_to_axis_angle, (3, 3)),
        (rot.rotation_6d_to_matrix, (6,)),
    ]:
        x = torch.ones(2, *shape, dtype=torch.float32) * 0.3
        assert fn(x).dtype == torch.float32
        assert fn(torch.zeros(0, *shape)).shape[0] == 0


def test_wrong_shapes_raise() -> None:
    with pytest.raises(ValueError, match="axis_angle"):
        rot.axis_angle_to_matrix(torch.zeros(4, 4))
    with pytest.raises(ValueError, match="3, 3"):
        rot.matrix_to_quaternion(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="6"):
        rot.rotation_6d_to_matrix(torch.zeros(4, 5))


# ---------------------------------------------------------------- gradients


def _g(x: np.ndarray | list[float]) -> torch.Tensor:
    return torch.tensor(x, dtype=torch.float64, requires_grad=True)


def test_gradcheck_at_zero_angle() -> None:
    zero = _g([[0.0, 0.0, 0.0], [1e-9, -2e-9, 0.5e-9]])
    assert torch.autograd.gradcheck(rot.axis_angle_to_matrix, (zero,))
    assert torch.autograd.gradcheck(rot.axis_angle_to_quaternion, (zero,))
    assert torch.autograd.gradcheck(rot.axis_angle_to_rotation_6d, (zero,))
    identity_q = _g([[1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0]])
    assert torch.autograd.gradcheck(rot.quaternion_to_axis_angle, (identity_q,))
    eye = _g(np.eye(3)[None].repeat(2, 0))
    assert torch.autograd.gradcheck(rot.matrix_to_axis_angle, (eye,))
    assert torch.autograd.gradcheck(rot.matrix_to_quaternion, (eye,))

    # At zero, d R / d aa is the generator of each axis: dR[2,1]/d aa_x = 1, dR[1,2]/d aa_x = -1.
    x = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    m = rot.axis_angle_to_matrix(x)
    (m[2, 1] - m[1, 2]).backward()
    np.testing.assert_allclose(x.grad.numpy(), [2.0, 0.0, 0.0], atol=1e-15)
    # And the round trip aa -> R -> aa has identity Jacobian at zero.
    jac = torch.autograd.functional.jacobian(
        lambda a: rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(a)), torch.zeros(3).double()
    )
    np.testing.assert_allclose(jac.numpy(), np.eye(3), atol=1e-14)


def test_gradcheck_random_and_near_pi(aa_random: np.ndarray, aa_near_pi: np.ndarray) -> None:
    aa = _g(aa_random[:8])
    assert torch.autograd.gradcheck(rot.axis_angle_to_matrix, (aa,))
    assert torch.autograd.gradcheck(rot.axis_angle_to_quaternion, (aa,))
    q = _g(_wxyz(Rotation.from_rotvec(aa_random[:8]).as_quat()))
    assert torch.autograd.gradcheck(rot.quaternion_to_axis_angle, (q,))
    assert torch.autograd.gradcheck(rot.quaternion_to_matrix, (q,))
    m = _g(Rotation.from_rotvec(aa_random[:8]).as_matrix())
    assert torch.autograd.gradcheck(rot.matrix_to_quaternion, (m,))
    assert torch.autograd.gradcheck(rot.matrix_to_axis_angle, (m,))
    m2 = _g(Rotation.from_rotvec(aa_random[8:16]).as_matrix())
    assert torch.autograd.gradcheck(rot.geodesic_angle, (m, m2))
    d6 = _g(np.random.default_rng(0).normal(size=(8, 6)))
    assert torch.autograd.gradcheck(rot.rotation_6d_to_matrix, (d6,))
    q2 = _g(_wxyz(Rotation.from_rotvec(aa_random[8:16]).as_quat()))
    t = _g(np.linspace(0.1, 0.9, 8))
    assert torch.autograd.gradcheck(rot.quaternion_slerp, (q, q2, t))
    assert torch.autograd.gradcheck(rot.quaternion_multiply, (q, q2))
    pts = _g(np.random.default_rng(1).normal(size=(8, 3)))
    assert torch.autograd.gradcheck(rot.rotate_points_quaternion, (q, pts))
    # Near pi (angle pi - 1e-3: finite differences of eps 1e-6 must not cross pi).
    aa_pi = aa_near_pi[:8] / np.linalg.norm(aa_near_pi[:8], axis=1, keepdims=True) * (np.pi - 1e-3)
    m_pi = _g(Rotation.from_rotvec(aa_pi).as_matrix())
    assert torch.autograd.gradcheck(rot.matrix_to_axis_angle, (m_pi,))


def test_gradients_finite_at_pi_and_zero() -> None:
    m = torch.tensor(
        Rotation.from_rotvec([[np.pi, 0, 0], [0, 0, 0]]).as_matrix(), requires_grad=True
    )
    rot.matrix_to_axis_angle(m).sum().backward()
    assert torch.isfinite(m.grad).all()
    r = torch.eye(3, dtype=torch.float64, requires_grad=True)
    rot.geodesic_angle(r, torch.eye(3, dtype=torch.float64)).backward()
    assert torch.isfinite(r.grad).all()
