"""The hand-model interface shared by MANO and OpenHand.

A :class:`HandModel` holds both sides of a hand and turns pose parameters into a posed mesh and
keypoints with one ``forward`` call, for a batch of frames. Implementations differ only in where
their :class:`~hoisynth.hands.model_data.HandModelData` comes from.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch

from hoisynth.hands.model_data import HandModelData, Side


@dataclass
class HandOutput:
    """Result of :meth:`HandModel.forward` for a batch of B frames (units: metres).

    Attributes:
        vertices: (B, V, 3) posed mesh vertices in world coordinates.
        faces: (F, 3) int64 triangle indices (shared by all frames, watertight mesh).
        joints: (B, 21, 3) keypoints in the order of ``model_data.KEYPOINT_NAMES``.
        skeleton_joints: (B, 16, 3) posed skeleton joints in MANO's order.
        full_pose: (B, 45) axis-angle pose of the 15 articulated joints actually applied
            (after PCA decoding and adding the mean pose).
        side: which hand.
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    joints: torch.Tensor
    skeleton_joints: torch.Tensor
    full_pose: torch.Tensor
    side: Side


class HandModel(ABC, torch.nn.Module):
    """A two-sided parametric hand: everything callers may use, so none needs to probe.

    Build one with :func:`hoisynth.hands.create`. Constructor options common to
    implementations:

    - ``use_pca``: ``hand_pose`` holds ``num_pca_comps`` PCA coefficients instead of 45 axis-angle
      values.
    - ``num_pca_comps``: number of PCA coefficients (24 by default).
    - ``flat_hand_mean``: if True the zero pose is the flat hand; otherwise the model's mean pose
      is added to the decoded pose (MANO's convention).

    Attributes:
        name: the model's name as recorded in sequences and model folders (``"openhand"``,
            ``"mano"``).
        use_pca, num_pca_comps, flat_hand_mean: the options above.
    """

    name: str
    use_pca: bool
    num_pca_comps: int
    flat_hand_mean: bool

    @property
    @abstractmethod
    def dtype(self) -> torch.dtype:
        """Floating dtype of the model's arrays (inputs are cast to it)."""

    @property
    @abstractmethod
    def device(self) -> torch.device:
        """Device of the model's arrays."""

    @property
    @abstractmethod
    def num_betas(self) -> int:
        """Number of shape coefficients S."""

    @abstractmethod
    def model_data(self, side: Side) -> HandModelData:
        """The arrays defining ``side``."""

    @abstractmethod
    def faces(self, side: Side = "right") -> torch.Tensor:
        """(F, 3) int64 triangles of ``side``'s closed mesh."""

    @abstractmethod
    def rest_joints(self, side: Side = "right", betas: torch.Tensor | None = None) -> torch.Tensor:
        """Skeleton joints of the shaped rest pose: (B, 16, 3) for (B, S) betas, else (16, 3)."""

    @abstractmethod
    def decode_hand_pose(self, hand_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """``forward``'s ``hand_pose`` (PCA or axis-angle) -> (B, 45) applied axis-angle pose."""

    @abstractmethod
    def encode_hand_pose(self, full_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """(B, 45) applied axis-angle pose -> ``forward``'s ``hand_pose`` (inverse of decode)."""

    @abstractmethod
    def pose_from_pca(self, coeffs: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """(B, k) PCA coefficients -> (B, 45) axis-angle pose (mean added unless flat)."""

    @abstractmethod
    def pca_from_pose(self, full_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """(B, 45) axis-angle pose -> (B, num_pca_comps) PCA coefficients."""

    @abstractmethod
    def has_joint_limits(self, side: Side = "right") -> bool:
        """Whether :meth:`clamp_to_limits` can be used for ``side``."""

    @abstractmethod
    def clamp_to_limits(self, full_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """Clamp a (B, 45) axis-angle pose to the joint limits."""

    @abstractmethod
    def forward(
        self,
        global_orient: torch.Tensor,
        hand_pose: torch.Tensor,
        transl: torch.Tensor | None = None,
        betas: torch.Tensor | None = None,
        scale: torch.Tensor | float | None = None,
        side: Side = "right",
        keypoints_only: bool = False,
    ) -> HandOutput:
        """Pose the hand.

        Args:
            global_orient: (B, 3) axis-angle rotation of the wrist.
            hand_pose: (B, 45) axis-angle of the 15 finger joints, or (B, num_pca_comps) PCA
                coefficients when the model was built with ``use_pca=True``.
            transl: (B, 3) translation added to all vertices and joints (default zero).
            betas: (B, S) or (S,) shape coefficients (default zero).
            scale: scalar or (B,) uniform scale about the wrist joint (default 1).
            side: ``"right"`` or ``"left"``.
            keypoints_only: only the 21 keypoints are needed; ``vertices`` may then hold just
                the fingertips.
        """
