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
    """A two-sided parametric hand.

    Constructor options common to implementations:

    - ``use_pca``: ``hand_pose`` holds ``num_pca_comps`` PCA coefficients instead of 45 axis-angle
      values.
    - ``num_pca_comps``: number of PCA coefficients (24 by default).
    - ``flat_hand_mean``: if True the zero pose is the flat hand; otherwise the model's mean pose
      is added to the decoded pose (MANO's convention).
    """

    name: str

    @abstractmethod
    def model_data(self, side: Side) -> HandModelData:
        """The arrays defining ``side``."""

    @abstractmethod
    def forward(
        self,
        global_orient: torch.Tensor,
        hand_pose: torch.Tensor,
        transl: torch.Tensor | None = None,
        betas: torch.Tensor | None = None,
        scale: torch.Tensor | float | None = None,
        side: Side = "right",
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
        """
