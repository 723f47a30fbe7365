"""Batched, differentiable rotation conversions in torch.

Every function accepts any number of leading batch dimensions (written ``...``) and works in
float32 and float64. Angles are in radians.

Representations and conventions:

- **axis-angle** ``(..., 3)``: rotation axis times angle. Outputs have angle in [0, pi].
- **matrix** ``(..., 3, 3)``: rotates column vectors, ``x' = R @ x``.
- **quaternion** ``(..., 4)`` ordered ``(w, x, y, z)`` (scalar first), Hamilton product, unit
  norm. Outputs are canonical: ``w >= 0`` (``q`` and ``-q`` are the same rotation).
- **6D** ``(..., 6)``: the continuous representation of Zhou et al. (CVPR 2019), the first two
  *columns* of the rotation matrix stored as ``[col0, col1]``; mapped back with Gram-Schmidt.

Numerical care: functions with a removable singularity at angle 0 (``sin(t)/t`` and friends) use
Taylor series below a small angle, with the square root guarded so that values *and* gradients
are finite at exactly zero. Matrix to quaternion uses Shepperd's method (pivot on the largest of
``4w^2, 4x^2, 4y^2, 4z^2``), which stays accurate for angles near pi.
"""

from __future__ import annotations

import torch

__all__ = [
    "axis_angle_to_matrix",
    "axis_angle_to_quaternion",
    "axis_angle_to_rotation_6d",
    "geodesic_angle",
    "matrix_to_axis_angle",
    "matrix_to_quaternion",
    "matrix_to_rotation_6d",
    "quaternion_invert",
    "quaternion_multiply",
    "quaternion_slerp",
    "quaternion_to_axis_angle",
    "quaternion_to_matrix",
    "random_quaternions",
    "rotate_points_matrix",
    "rotate_points_quaternion",
    "rotation_6d_to_axis_angle",
    "rotation_6d_to_matrix",
    "skew",
    "standardize_quaternion",
]

# Below this squared angle (angle < 1e-3) the Taylor series are used. Their first dropped term is
# of order angle^6 / 5040 < 1e-21, far below float64 resolution, while the closed forms are still
# accurate just above it.
_SMALL_ANGLE_SQ = 1e-6


def _check_last(x: torch.Tensor, size: int, name: str) -> None:
    if x.shape[-1:] != (size,):
        raise ValueError(f"{name} must have shape (..., {size}), got {tuple(x.shape)}")


def _check_matrix(m: torch.Tensor, name: str = "matrix") -> None:
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {tuple(m.shape)}")


def _safe_sqrt(sq: torch.Tensor, small: torch.Tensor) -> torch.Tensor:
    """sqrt(sq) where not ``small``, 1 elsewhere, so no 0-division or infinite gradient leaks."""
    return torch.sqrt(torch.where(small, torch.ones_like(sq), sq))


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix: ``skew(v) @ u == cross(v, u)``.

    Args:
        v: (..., 3).

    Returns:
        (..., 3, 3).
    """
    _check_last(v, 3, "v")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    rows = (
        torch.stack((o, -z, y), dim=-1),
        torch.stack((z, o, -x), dim=-1),
        torch.stack((-y, x, o), dim=-1),
    )
    return torch.stack(rows, dim=-2)


def standardize_quaternion(q: torch.Tensor) -> torch.Tensor:
    """Flip the sign of quaternions with ``w < 0`` so that ``w >= 0``.

    Args:
        q: (..., 4) quaternions ``(w, x, y, z)``.

    Returns:
        (..., 4), the same rotations with non-negative real part.
    """
    _check_last(q, 4, "quaternion")
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula ``R = I + a K + b K^2`` with ``K = skew(axis_angle)``.

    ``a = sin(t)/t`` and ``b = (1 - cos t)/t^2 = 2 sin^2(t/2)/t^2`` (the half-angle form avoids the
    cancellation of ``1 - cos t`` at small angles).

    Args:
        axis_angle: (..., 3) axis times angle (radians).

    Returns:
        (..., 3, 3) rotation matrices.
    """
    _check_last(axis_angle, 3, "axis_angle")
    theta_sq = (axis_angle * axis_angle).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    theta = _safe_sqrt(theta_sq, small)
    a_taylor = 1.0 - theta_sq / 6.0 + theta_sq * theta_sq / 120.0
    b_taylor = 0.5 - theta_sq / 24.0 + theta_sq * theta_sq / 720.0
    half_sin = torch.sin(0.5 * theta)
    a = torch.where(small, a_taylor, torch.sin(theta) / theta)
    b = torch.where(small, b_taylor, 2.0 * half_sin * half_sin / theta_sq.where(~small, 1.0))
    k = skew(axis_angle)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """Quaternion ``(cos(t/2), sin(t/2) * axis)``, canonicalised to ``w >= 0``.

    Args:
        axis_angle: (..., 3) axis times angle (radians).

    Returns:
        (..., 4) unit quaternions ``(w, x, y, z)`` with ``w >= 0``.
    """
    _check_last(axis_angle, 3, "axis_angle")
    theta_sq = (axis_angle * axis_angle).sum(-1)
    small = theta_sq < _SMALL_ANGLE_SQ
    theta = _safe_sqrt(theta_sq, small)
    # sin(t/2)/t = 1/2 - t^2/48 + t^4/3840 - ...
    s_taylor = 0.5 - theta_sq / 48.0 + theta_sq * theta_sq / 3840.0
    s = torch.where(small, s_taylor, torch.sin(0.5 * theta) / theta)
    # theta is the placeholder 1 on small entries, so cos needs its series too.
    w_taylor = 1.0 - theta_sq / 8.0 + theta_sq * theta_sq / 384.0
    w = torch.where(small, w_taylor, torch.cos(0.5 * theta))
    q = torch.cat((w[..., None], s[..., None] * axis_angle), dim=-1)
    return standardize_quaternion(q)


def quaternion_to_axis_angle(quaternion: torch.Tensor) -> torch.Tensor:
    """Axis-angle of a quaternion (normalised first), angle in [0, pi].

    Uses ``t = 2 atan2(|v|, w)`` after making ``w >= 0``, which is accurate at every angle, and a
    Taylor series of ``t / |v|`` when ``|v|`` is tiny.

    Args:
        quaternion: (..., 4) quaternions ``(w, x, y, z)``, any non-zero norm.

    Returns:
        (..., 3) axis times angle (radians).
    """
    _check_last(quaternion, 4, "quaternion")
    q = standardize_quaternion(quaternion)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w = q[..., 0]
    v = q[..., 1:]
    s_sq = (v * v).sum(-1)
    small = s_sq < _SMALL_ANGLE_SQ
    s = _safe_sqrt(s_sq, small)
    # With s = |v| = sin(t/2) small, w ~ 1:  t/s = (2/w) * atan(x)/x,  x = s/w,
    # atan(x)/x = 1 - x^2/3 + x^4/5 - ...
    w_safe = torch.where(small, w, torch.ones_like(w))
    x_sq = s_sq / (w_safe * w_safe)
    factor_taylor = (2.0 / w_safe) * (1.0 - x_sq / 3.0 + x_sq * x_sq / 5.0)
    factor = torch.where(small, factor_taylor, 2.0 * torch.atan2(s, w) / s)
    return factor[..., None] * v


def quaternion_to_matrix(quaternion: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a quaternion; non-unit inputs are normalised implicitly.

    Args:
        quaternion: (..., 4) quaternions ``(w, x, y, z)``, any non-zero norm.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    _check_last(quaternion, 4, "quaternion")
    w, x, y, z = quaternion.unbind(-1)
    two_s = 2.0 / (quaternion * quaternion).sum(-1)
    m = torch.stack(
        (
            1 - two_s * (y * y + z * z),
            two_s * (x * y - z * w),
            two_s * (x * z + y * w),
            two_s * (x * y + z * w),
            1 - two_s * (x * x + z * z),
            two_s * (y * z - x * w),
            two_s * (x * z - y * w),
            two_s * (y * z + x * w),
            1 - two_s * (x * x + y * y),
        ),
        dim=-1,
    )
    return m.reshape(quaternion.shape[:-1] + (3, 3))


def matrix_to_quaternion(matrix: torch.Tensor) -> torch.Tensor:
    """Quaternion of a rotation matrix by Shepperd's method, canonicalised to ``w >= 0``.

    Each of the four rows below equals ``4 q_i * q`` for pivot component ``q_i``; the row whose
    pivot ``4 q_i^2`` is largest (at least 1 for a rotation) is normalised. No square root of a
    possibly-zero number is taken, so gradients stay finite, and slightly non-orthogonal inputs
    give the nearest-looking unit quaternion.

    Args:
        matrix: (..., 3, 3) rotation matrices.

    Returns:
        (..., 4) unit quaternions ``(w, x, y, z)`` with ``w >= 0``.
    """
    _check_matrix(matrix)
    m00, m01, m02 = matrix[..., 0, 0], matrix[..., 0, 1], matrix[..., 0, 2]
    m10, m11, m12 = matrix[..., 1, 0], matrix[..., 1, 1], matrix[..., 1, 2]
    m20, m21, m22 = matrix[..., 2, 0], matrix[..., 2, 1], matrix[..., 2, 2]
    rows = torch.stack(
        (
            torch.stack((1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01), dim=-1),
            torch.stack((m21 - m12, 1 + m00 - m11 - m22, m10 + m01, m02 + m20), dim=-1),
            torch.stack((m02 - m20, m10 + m01, 1 - m00 + m11 - m22, m21 + m12), dim=-1),
            torch.stack((m10 - m01, m20 + m02, m21 + m12, 1 - m00 - m11 + m22), dim=-1),
        ),
        dim=-2,
    )  # (..., 4, 4)
    pivots = torch.diagonal(rows, dim1=-2, dim2=-1)  # (..., 4) = 4 q_i^2
    best = pivots.argmax(dim=-1, keepdim=True)  # (..., 1)
    index = best[..., None].expand(best.shape[:-1] + (1, 4))
    chosen = torch.gather(rows, -2, index).squeeze(-2)
    q = chosen / torch.linalg.vector_norm(chosen, dim=-1, keepdim=True)
    return standardize_quaternion(q)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """Axis-angle of a rotation matrix, angle in [0, pi]; accurate near 0 and near pi.

    Args:
        matrix: (..., 3, 3) rotation matrices.

    Returns:
        (..., 3) axis times angle (radians).
    """
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Rotation matrix from the 6D representation by Gram-Schmidt.

    Args:
        d6: (..., 6) two 3-vectors ``[a0, a1]`` approximating the first two matrix columns.

    Returns:
        (..., 3, 3) rotation matrices with columns ``b0 = a0/|a0|``, ``b1`` (``a1`` made
        orthogonal to ``b0`` and normalised) and ``b2 = b0 x b1``.
    """
    _check_last(d6, 6, "d6")
    a0, a1 = d6[..., :3], d6[..., 3:]
    b0 = torch.nn.functional.normalize(a0, dim=-1)
    b1 = a1 - (b0 * a1).sum(-1, keepdim=True) * b0
    b1 = torch.nn.functional.normalize(b1, dim=-1)
    b2 = torch.linalg.cross(b0, b1, dim=-1)
    return torch.stack((b0, b1, b2), dim=-1)


def matrix_to_rotation_6d(matrix: torch.Tensor) -> torch.Tensor:
    """The 6D representation: first two columns of ``matrix`` as ``[col0, col1]``.

    Args:
        matrix: (..., 3, 3) rotation matrices.

    Returns:
        (..., 6).
    """
    _check_matrix(matrix)
    return torch.cat((matrix[..., :, 0], matrix[..., :, 1]), dim=-1)


def axis_angle_to_rotation_6d(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle to (..., 6) 6D representation."""
    return matrix_to_rotation_6d(axis_angle_to_matrix(axis_angle))


def rotation_6d_to_axis_angle(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) 6D representation to (..., 3) axis-angle (angle in [0, pi])."""
    return matrix_to_axis_angle(rotation_6d_to_matrix(d6))


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor, canonical: bool = True) -> torch.Tensor:
    """Hamilton product ``a * b``: the rotation ``b`` followed by ``a``.

    ``quaternion_to_matrix(a * b) == quaternion_to_matrix(a) @ quaternion_to_matrix(b)``.

    Args:
        a: (..., 4) quaternions ``(w, x, y, z)``.
        b: (..., 4), broadcastable with ``a``.
        canonical: flip the result to ``w >= 0`` (set False for the raw product).

    Returns:
        (..., 4) product.
    """
    _check_last(a, 4, "a")
    _check_last(b, 4, "b")
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    q = torch.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        dim=-1,
    )
    return standardize_quaternion(q) if canonical else q


def quaternion_invert(quaternion: torch.Tensor) -> torch.Tensor:
    """Inverse ``conj(q) / |q|^2`` (the conjugate for unit quaternions); keeps ``w``'s sign.

    Args:
        quaternion: (..., 4) quaternions ``(w, x, y, z)``.

    Returns:
        (..., 4) inverse quaternions.
    """
    _check_last(quaternion, 4, "quaternion")
    sign = torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=quaternion.dtype, device=quaternion.device)
    return quaternion * sign / (quaternion * quaternion).sum(-1, keepdim=True)


def rotate_points_quaternion(quaternion: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Rotate 3D points by quaternions (normalised first).

    Uses ``p' = p + 2 w (u x p) + 2 u x (u x p)`` with ``q = (w, u)``.

    Args:
        quaternion: (..., 4) quaternions ``(w, x, y, z)``.
        points: (..., 3), broadcastable with ``quaternion[..., :3]``; e.g. quaternion (B, 1, 4)
            with points (B, N, 3).

    Returns:
        (..., 3) rotated points (broadcast shape).
    """
    _check_last(quaternion, 4, "quaternion")
    _check_last(points, 3, "points")
    q = quaternion / torch.linalg.vector_norm(quaternion, dim=-1, keepdim=True)
    w, u = q[..., :1], q[..., 1:]
    u, p = torch.broadcast_tensors(u, points)
    uxp = torch.linalg.cross(u, p, dim=-1)
    return p + 2.0 * w * uxp + 2.0 * torch.linalg.cross(u, uxp, dim=-1)


def rotate_points_matrix(matrix: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Rotate 3D points by matrices, ``p' = R @ p``.

    Args:
        matrix: (..., 3, 3) rotation matrices.
        points: (..., 3), batch dims broadcastable with ``matrix``'s; e.g. matrix (B, 1, 3, 3)
            with points (B, N, 3).

    Returns:
        (..., 3) rotated points (broadcast shape).
    """
    _check_matrix(matrix)
    _check_last(points, 3, "points")
    return (matrix @ points[..., None]).squeeze(-1)


def geodesic_angle(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """Angle of the relative rotation ``r1^T r2``, in [0, pi] radians.

    Computed as ``atan2(sin t, cos t)`` with ``sin t = |vee(R - R^T)| / 2`` and
    ``cos t = (trace R - 1) / 2``: accurate near 0 and near pi (unlike ``acos``). The gradient at
    exactly zero angle is 0 (the distance is not differentiable there).

    Args:
        r1: (..., 3, 3) rotation matrices.
        r2: (..., 3, 3), broadcastable with ``r1``.

    Returns:
        (...) angles in radians.
    """
    _check_matrix(r1, "r1")
    _check_matrix(r2, "r2")
    rel = r1.transpose(-1, -2) @ r2
    vee = torch.stack(
        (
            rel[..., 2, 1] - rel[..., 1, 2],
            rel[..., 0, 2] - rel[..., 2, 0],
            rel[..., 1, 0] - rel[..., 0, 1],
        ),
        dim=-1,
    )
    sin_sq4 = (vee * vee).sum(-1)  # 4 sin^2 t
    zero = sin_sq4 == 0
    sin_t = 0.5 * torch.where(zero, torch.zeros_like(sin_sq4), _safe_sqrt(sin_sq4, zero))
    cos_t = 0.5 * (torch.diagonal(rel, dim1=-2, dim2=-1).sum(-1) - 1.0)
    return torch.atan2(sin_t, cos_t)


def quaternion_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation along the shorter arc between rotations.

    Args:
        q0: (..., 4) start quaternions ``(w, x, y, z)`` (normalised first).
        q1: (..., 4) end quaternions, broadcastable with ``q0``.
        t: scalar or (...) interpolation weights (0 gives ``q0``, 1 gives ``q1``).

    Returns:
        (..., 4) unit quaternions with ``w >= 0``.
    """
    _check_last(q0, 4, "q0")
    _check_last(q1, 4, "q1")
    q0 = q0 / torch.linalg.vector_norm(q0, dim=-1, keepdim=True)
    q1 = q1 / torch.linalg.vector_norm(q1, dim=-1, keepdim=True)
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    # q and -q are the same rotation: flip to take the shorter arc.
    q1 = torch.where(dot < 0, -q1, q1)
    # Half the arc angle via atan2 of chord lengths: unlike acos(dot) it is accurate for tiny arcs.
    omega = 2.0 * torch.atan2(
        torch.linalg.vector_norm(q1 - q0, dim=-1, keepdim=True),
        torch.linalg.vector_norm(q1 + q0, dim=-1, keepdim=True),
    )
    # Identical rotations: the sin ratio is 0/0; normalised lerp is exact to O(omega^3) there.
    near = omega < 1e-6
    sin_omega = torch.where(near, torch.ones_like(omega), torch.sin(omega))
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * omega) / sin_omega)
    w1 = torch.where(near, t, torch.sin(t * omega) / sin_omega)
    q = w0 * q0 + w1 * q1
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return standardize_quaternion(q)


def random_quaternions(
    *shape: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Rotations drawn uniformly (Haar measure) as unit quaternions.

    A normalised 4D Gaussian is uniform on the 3-sphere, hence uniform on SO(3).

    Args:
        *shape: batch shape.
        generator: optional torch generator for reproducibility.

    Returns:
        (*shape, 4) unit quaternions ``(w, x, y, z)`` with ``w >= 0``.
    """
    q = torch.randn(*shape, 4, generator=generator, dtype=dtype, device=device)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    return standardize_quaternion(q)
