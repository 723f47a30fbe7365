"""Linear blend skinning in MANO's formulation, shared by every parametric hand.

The pipeline for a batch of B poses (units: metres, radians):

1. shape blend: ``v_shaped = v_template + shapedirs @ betas``
2. rest joints: ``J = j_regressor @ v_shaped``
3. pose correctives: ``v_posed = v_shaped + posedirs @ vec(R_j - I)`` over the 15 non-root joints,
   flattened joint-major then row-major (entry ``9 * (j - 1) + 3 * r + c`` is ``(R_j - I)[r, c]``)
4. forward kinematics along the kinematic tree, giving each joint's world transform ``G_j``
5. skinning: ``v = sum_k w_k G_k [I, -J_k] v_posed``

Everything is plain batched torch, differentiable in every input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from hoisynth.geometry.rotations import axis_angle_to_matrix


def axis_angle_to_rotmat(axis_angle: torch.Tensor) -> torch.Tensor:
    """Batched Rodrigues: axis-angle (..., 3) in radians -> rotation matrices (..., 3, 3)."""
    if axis_angle.shape[-1] != 3:
        raise ValueError(f"axis-angle tensor must end in 3, got shape {tuple(axis_angle.shape)}")
    return axis_angle_to_matrix(axis_angle)  # one Rodrigues for the whole project


def _check_parents(parents: Sequence[int] | torch.Tensor, num_joints: int) -> list[int]:
    plist = [int(p) for p in (parents.tolist() if isinstance(parents, torch.Tensor) else parents)]
    if len(plist) != num_joints:
        raise ValueError(f"parents has {len(plist)} entries, expected {num_joints}")
    if plist[0] != -1 or any(not (0 <= p < j) for j, p in enumerate(plist) if j > 0):
        raise ValueError(f"parents must be topologically ordered with root -1 first, got {plist}")
    return plist


def forward_kinematics(
    rot_mats: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: Sequence[int] | torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose a kinematic tree.

    Args:
        rot_mats: (B, J, 3, 3) local rotation of each joint (the root's is the global orient).
        rest_joints: (B, J, 3) rest-pose joint positions.
        parents: (J,) parent index of each joint, ``-1`` for the root (index 0); every parent
            must come before its children.

    Returns:
        posed_joints: (B, J, 3) world positions of the joints (the root stays at its rest position).
        rel_transforms: (B, J, 4, 4) skinning transforms ``G_j @ [I, -J_j]`` that map a rest-pose
            point rigidly attached to joint j to its posed position.
    """
    if rot_mats.ndim != 4 or rot_mats.shape[-2:] != (3, 3):
        raise ValueError(f"rot_mats must be (B, J, 3, 3), got {tuple(rot_mats.shape)}")
    if rest_joints.shape != rot_mats.shape[:2] + (3,):
        raise ValueError(
            f"rest_joints must be (B, J, 3) = {tuple(rot_mats.shape[:2]) + (3,)}, "
            f"got {tuple(rest_joints.shape)}"
        )
    plist = _check_parents(parents, rot_mats.shape[1])
    parent_idx = torch.tensor(plist[1:], device=rest_joints.device)
    # Each joint's offset from its parent in the rest pose; the root keeps its absolute position.
    offsets = torch.cat(
        [rest_joints[:, :1], rest_joints[:, 1:] - rest_joints[:, parent_idx]], dim=1
    )
    world_rot: list[torch.Tensor] = [rot_mats[:, 0]]
    world_pos: list[torch.Tensor] = [offsets[:, 0]]
    for j in range(1, len(plist)):
        p = plist[j]
        world_rot.append(world_rot[p] @ rot_mats[:, j])
        world_pos.append(world_pos[p] + (world_rot[p] @ offsets[:, j].unsqueeze(-1)).squeeze(-1))
    rot = torch.stack(world_rot, dim=1)  # (B, J, 3, 3)
    posed = torch.stack(world_pos, dim=1)  # (B, J, 3)
    trans = posed - (rot @ rest_joints.unsqueeze(-1)).squeeze(-1)
    top = torch.cat([rot, trans.unsqueeze(-1)], dim=-1)  # (B, J, 3, 4)
    bottom = torch.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return posed, torch.cat([top, bottom], dim=-2)


def linear_blend_skinning(
    v_shaped: torch.Tensor,
    pose_offsets: torch.Tensor | None,
    rel_transforms: torch.Tensor,
    skin_weights: torch.Tensor,
) -> torch.Tensor:
    """Skin vertices with per-joint rigid transforms.

    Args:
        v_shaped: (B, V, 3) rest-pose vertices after the shape blend.
        pose_offsets: (B, V, 3) pose-corrective offsets added before skinning, or None.
        rel_transforms: (B, J, 4, 4) from :func:`forward_kinematics`.
        skin_weights: (V, J) blend weights (rows sum to 1).

    Returns:
        (B, V, 3) posed vertices.
    """
    v = v_shaped if pose_offsets is None else v_shaped + pose_offsets
    if skin_weights.shape != (v.shape[1], rel_transforms.shape[1]):
        raise ValueError(
            f"skin_weights must be (V, J) = {(v.shape[1], rel_transforms.shape[1])}, "
            f"got {tuple(skin_weights.shape)}"
        )
    b, j = rel_transforms.shape[:2]
    rows = rel_transforms[:, :, :3, :].reshape(b, j, 12)
    blended = (skin_weights @ rows).reshape(b, -1, 3, 4)  # (B, V, 3, 4)
    # R v + t as one product-sum with the homogeneous vertex: ~30 % faster on a CPU than a
    # batch of (3, 3) @ (3, 1) matmuls, with the same numbers
    homogeneous = torch.cat([v, torch.ones_like(v[..., :1])], dim=-1)
    return (blended * homogeneous.unsqueeze(-2)).sum(dim=-1)


def pose_feature(rot_mats: torch.Tensor) -> torch.Tensor:
    """Pose-corrective feature ``vec(R_j - I)`` for j >= 1: (B, J, 3, 3) -> (B, 9 (J - 1))."""
    eye = torch.eye(3, dtype=rot_mats.dtype, device=rot_mats.device)
    return (rot_mats[:, 1:] - eye).reshape(rot_mats.shape[0], -1)


@dataclass
class SkinningResult:
    """Output of :func:`skin` for B poses.

    Attributes:
        vertices: (B, V, 3) posed vertices (before any global translation or scale).
        joints: (B, J, 3) posed skeleton joints.
        rest_joints: (B, J, 3) joints of the shaped rest pose.
        rel_transforms: (B, J, 4, 4) skinning transforms.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    rest_joints: torch.Tensor
    rel_transforms: torch.Tensor


def shape_blend(
    betas: torch.Tensor, v_template: torch.Tensor, shapedirs: torch.Tensor
) -> torch.Tensor:
    """(B, S) betas, (V, 3) template, (V, 3, S) blend shapes -> (B, V, 3) shaped vertices."""
    return v_template + torch.einsum("vcs,bs->bvc", shapedirs, betas)


def skin(
    full_pose: torch.Tensor,
    betas: torch.Tensor,
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor,
    j_regressor: torch.Tensor,
    skin_weights: torch.Tensor,
    parents: Sequence[int] | torch.Tensor,
    vertex_ids: torch.Tensor | None = None,
    has_posedirs: bool = True,
) -> SkinningResult:
    """The full MANO pipeline: shape blend, joint regression, pose correctives, FK, LBS.

    ``vertex_ids`` skins only those vertices (``vertices`` is then (B, len(ids), 3));
    ``has_posedirs=False`` skips the pose correctives (a model whose posedirs are all zero).

    Args:
        full_pose: (B, J, 3) axis-angle per joint (root first) or (B, J, 3, 3) rotation matrices.
        betas: (B, S) shape coefficients.
        v_template: (V, 3) rest template.
        shapedirs: (V, 3, S) shape blend shapes.
        posedirs: (V, 3, 9 * (J - 1)) pose-corrective blend shapes.
        j_regressor: (J, V) joint regressor.
        skin_weights: (V, J) skinning weights.
        parents: (J,) kinematic tree.
    """
    if full_pose.ndim == 4 and full_pose.shape[-2:] == (3, 3):
        rot_mats = full_pose
    elif full_pose.ndim == 3 and full_pose.shape[-1] == 3:
        rot_mats = axis_angle_to_matrix(full_pose)
    else:
        raise ValueError(
            f"full_pose must be (B, J, 3) or (B, J, 3, 3), got {tuple(full_pose.shape)}"
        )
    batch = rot_mats.shape[0]
    if not betas.requires_grad and torch.count_nonzero(betas) == 0:  # zero shape: skip the blend
        v_shaped = v_template.expand(batch, -1, -1)
        rest = (j_regressor @ v_template).expand(batch, -1, -1)
    else:
        v_shaped = shape_blend(betas, v_template, shapedirs)
        rest = torch.einsum("jv,bvc->bjc", j_regressor, v_shaped)
    if vertex_ids is not None:  # skin only these vertices (e.g. fingertips for keypoints)
        v_shaped, posedirs, skin_weights = (
            v_shaped[:, vertex_ids],
            posedirs[vertex_ids],
            skin_weights[vertex_ids],
        )
    offsets = (
        None if not has_posedirs else torch.einsum("vcp,bp->bvc", posedirs, pose_feature(rot_mats))
    )
    joints, rel = forward_kinematics(rot_mats, rest, parents)
    verts = linear_blend_skinning(v_shaped, offsets, rel, skin_weights)
    return SkinningResult(vertices=verts, joints=joints, rest_joints=rest, rel_transforms=rel)
