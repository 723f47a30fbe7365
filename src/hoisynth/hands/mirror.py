"""Left/right mirroring of hand models and poses across the world YZ plane (x -> -x).

With ``M = diag(-1, 1, 1)`` a mirrored rotation is ``M R M``. For an axis-angle vector ``w`` this is
``R(det(M) M w) = R((w_x, -w_y, -w_z))``, which is the rule applied to every joint.

Pose correctives multiply the entries of ``R_j - I``. Mirroring gives
``(M R M - I)[r, c] = s_r s_c (R - I)[r, c]`` with ``s = (-1, 1, 1)``: no entry moves, only signs
change. The corrective offset itself is mirrored too (its x component ``d = 0`` flips), so the
mirrored blend shape is ``posedirs_L[v, d, p] = s_d s_r s_c posedirs_R[v, d, p]`` with
``p = 9 j + 3 r + c``: an entry flips sign exactly when an odd number of ``d, r, c`` are the x axis.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import torch

from hoisynth.errors import HoisynthError
from hoisynth.hands.model_data import NUM_POSE_PARAMS, NUM_SKELETON_JOINTS, HandModelData

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

#: Per-axis sign of the reflection M = diag(-1, 1, 1).
_REFLECT = np.array([-1.0, 1.0, 1.0])
#: Per-axis sign that maps an axis-angle vector to its mirror image: (x, y, z) -> (x, -y, -z).
AXIS_ANGLE_MIRROR = np.array([1.0, -1.0, -1.0])


def posedirs_mirror_signs(num_joints: int = NUM_SKELETON_JOINTS - 1) -> np.ndarray:
    """(3, 9 * num_joints) signs ``s_d s_r s_c`` that mirror a (V, 3, 9 J) posedirs array."""
    s = _REFLECT
    per_joint = (s[:, None, None] * s[None, :, None] * s[None, None, :]).reshape(3, 9)
    return np.tile(per_joint, (1, num_joints))


def mirror_axis_angle_np(pose: np.ndarray) -> np.ndarray:
    """Mirror a (..., 3k) axis-angle array joint by joint: (x, y, z) -> (x, -y, -z)."""
    return pose * np.tile(AXIS_ANGLE_MIRROR, pose.shape[-1] // 3)


def mirror_axis_angle(pose: torch.Tensor) -> torch.Tensor:
    """Torch version of :func:`mirror_axis_angle_np`: (..., 3k) -> (..., 3k)."""
    if pose.shape[-1] % 3 != 0:
        raise ValueError(f"axis-angle pose must have 3k entries, got shape {tuple(pose.shape)}")
    sign = torch.tensor(AXIS_ANGLE_MIRROR, dtype=pose.dtype, device=pose.device)
    return (pose.reshape(*pose.shape[:-1], -1, 3) * sign).reshape(pose.shape)


def mirror_model_data(right: HandModelData) -> HandModelData:
    """The exact mirror image of one side's model data (usually right -> left).

    Posing the result with :func:`mirror_pose` of a pose gives the mirror image of the original
    posed mesh, vertex for vertex. Joint order, skinning weights, regressor and tip ids are
    unchanged; faces are re-wound so normals still point outwards.
    """
    right.validate()
    limits = None
    if right.joint_limits is not None:
        lo, hi = right.joint_limits[..., 0], right.joint_limits[..., 1]
        sign = AXIS_ANGLE_MIRROR[None, :]
        # A negated axis swaps which bound is the lower one.
        new_lo = np.where(sign > 0, lo, -hi)
        new_hi = np.where(sign > 0, hi, -lo)
        limits = np.stack([new_lo, new_hi], axis=-1)
    other_side = "left" if right.side == "right" else "right"
    extra = dict(right.extra)
    extra["mirrored_from"] = right.side
    return dataclasses.replace(
        right,
        side=other_side,
        v_template=right.v_template * _REFLECT,
        faces=right.faces[:, [0, 2, 1]].copy(),
        j_regressor=right.j_regressor.copy(),
        skin_weights=right.skin_weights.copy(),
        shapedirs=right.shapedirs * _REFLECT[None, :, None],
        posedirs=right.posedirs * posedirs_mirror_signs(right.posedirs.shape[2] // 9)[None],
        parents=right.parents.copy(),
        # Rows are pose-space directions: mirror each like a pose so the same coefficients decode
        # to mirrored poses.
        pca_components=mirror_axis_angle_np(right.pca_components),
        pca_mean=mirror_axis_angle_np(right.pca_mean),
        tip_vertex_ids=right.tip_vertex_ids.copy(),
        joint_limits=limits,
        extra=extra,
    )


def mirror_pose(
    global_orient: torch.Tensor,
    hand_pose: torch.Tensor,
    transl: torch.Tensor | None = None,
    model: HandModel | None = None,
    betas: torch.Tensor | None = None,
    from_side: str = "right",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Mirror a hand pose across the world plane x = 0 and switch sides.

    Args:
        global_orient: (B, 3) axis-angle wrist rotation.
        hand_pose: (B, 45) axis-angle finger pose, or whatever ``model.forward`` takes as
            ``hand_pose`` when ``model`` is given (PCA coefficients, or a pose relative to the mean
            pose when ``flat_hand_mean`` is False); the result is in the same form.
        transl: (B, 3) translation, or None.
        model: the hand model the pose is used with. Without it the translation is simply
            reflected, which is exact only when the other side's rest wrist is the mirror image
            of this side's (true for :func:`mirror_model_data`). With it the rest wrists are used,
            which is exact whenever the two sides' meshes mirror each other relative to the wrist
            (e.g. official MANO, whose two templates sit at different places).
        betas: (B, S) or (S,) shape coefficients used with ``model`` (default zero).
        from_side: the side the input pose belongs to.

    Returns:
        ``(global_orient, hand_pose, transl)`` for the other side; ``transl`` is None only if it
        was None and no model was given.

    The wrist joint ``J0`` stays fixed when posing, so a posed point is
    ``R0 (v - J0) + J0 + t + ...``; equating the other side's posed mesh with the reflected one
    gives ``t' = M (t + J0) - J0'`` with ``J0'`` the other side's rest wrist.
    """
    if from_side not in ("right", "left"):
        raise HoisynthError(f"unknown hand side {from_side!r}; use 'right' or 'left'")
    to_side = "left" if from_side == "right" else "right"
    if global_orient.ndim != 2 or global_orient.shape[-1] != 3:
        raise HoisynthError(
            f"global_orient must be (B, 3), got {tuple(global_orient.shape)}; add a batch axis"
        )
    go = mirror_axis_angle(global_orient)

    if model is not None:
        # Go through the full 45-D pose so PCA bases and mean poses of the two sides may differ.
        full = model.decode_hand_pose(hand_pose, from_side)
        hp = model.encode_hand_pose(mirror_axis_angle(full), to_side)
    elif hand_pose.shape[-1] == NUM_POSE_PARAMS:
        hp = mirror_axis_angle(hand_pose)
    else:
        raise HoisynthError(
            f"hand_pose must be (B, {NUM_POSE_PARAMS}) axis-angle without a model, got "
            f"{tuple(hand_pose.shape)}; pass model= to mirror PCA coefficients"
        )

    reflect = torch.tensor(_REFLECT, dtype=global_orient.dtype, device=global_orient.device)
    if model is None:
        return go, hp, None if transl is None else transl * reflect
    t = torch.zeros_like(global_orient) if transl is None else transl
    wrist_from = model.rest_joints(from_side, betas)[..., 0, :].to(t.dtype)
    wrist_to = model.rest_joints(to_side, betas)[..., 0, :].to(t.dtype)
    return go, hp, (t + wrist_from) * reflect - wrist_to
