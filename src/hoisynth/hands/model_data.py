"""The arrays that define one side of a parametric hand, in MANO's layout.

Both hand models fill this same structure: :class:`~hoisynth.hands.mano.MANOModel` reads it from the
official ``MANO_RIGHT.pkl``/``MANO_LEFT.pkl`` files, and :class:`~hoisynth.hands.openhand.OpenHand`
builds it from its own procedural skeleton and mesh. One skinning code path then serves both.

Joint conventions (MANO's kinematic tree, 16 joints, 15 articulated)::

    0 wrist (root)
    1 index1   2 index2   3 index3
    4 middle1  5 middle2  6 middle3
    7 pinky1   8 pinky2   9 pinky3
    10 ring1   11 ring2   12 ring3
    13 thumb1  14 thumb2  15 thumb3

The 21 output keypoints (``HandOutput.joints``) are ordered wrist first, then each finger
base-to-tip including its tip, thumb to pinky (the OpenPose / HO-3D order)::

    0 wrist
    1-4   thumb1, thumb2, thumb3, thumb tip
    5-8   index1, index2, index3, index tip
    9-12  middle1, middle2, middle3, middle tip
    13-16 ring1, ring2, ring3, ring tip
    17-20 pinky1, pinky2, pinky3, pinky tip

Tips are vertices of the mesh (``tip_vertex_ids``, ordered thumb, index, middle, ring, pinky).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

Side = Literal["right", "left"]

NUM_SKELETON_JOINTS = 16
NUM_KEYPOINTS = 21
NUM_POSE_PARAMS = 45  # 15 articulated joints x 3 axis-angle components

#: MANO's parent of each of the 16 skeleton joints (-1 for the wrist).
MANO_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)

SKELETON_JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "index1", "index2", "index3",
    "middle1", "middle2", "middle3",
    "pinky1", "pinky2", "pinky3",
    "ring1", "ring2", "ring3",
    "thumb1", "thumb2", "thumb3",
)  # fmt: skip

KEYPOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb1", "thumb2", "thumb3", "thumb_tip",
    "index1", "index2", "index3", "index_tip",
    "middle1", "middle2", "middle3", "middle_tip",
    "ring1", "ring2", "ring3", "ring_tip",
    "pinky1", "pinky2", "pinky3", "pinky_tip",
)  # fmt: skip

#: For each of the 21 keypoints: index into the 16 skeleton joints, or -(k+1) for tip k
#: (k indexes ``tip_vertex_ids``: 0 thumb, 1 index, 2 middle, 3 ring, 4 pinky).
KEYPOINT_SOURCES: tuple[int, ...] = (
    0,
    13, 14, 15, -1,
    1, 2, 3, -2,
    4, 5, 6, -3,
    10, 11, 12, -4,
    7, 8, 9, -5,
)  # fmt: skip

#: The tip vertices of the official MANO right-hand mesh (thumb, index, middle, ring, pinky).
MANO_TIP_VERTEX_IDS: tuple[int, ...] = (745, 317, 444, 556, 673)


@dataclass
class HandModelData:
    """One side of a hand model, as numpy arrays in MANO's layout (units: metres).

    Attributes:
        side: ``"right"`` or ``"left"``.
        v_template: (V, 3) rest-pose vertices (flat hand, zero shape).
        faces: (F, 3) int64 triangle indices; the mesh is closed (watertight).
        j_regressor: (16, V) maps vertices to the 16 skeleton joints.
        skin_weights: (V, 16) linear-blend-skinning weights, rows sum to 1.
        shapedirs: (V, 3, S) shape blend shapes (S = 10 for MANO).
        posedirs: (V, 3, 135) pose-corrective blend shapes (zeros where a model has none).
        parents: (16,) int64 parent of each joint, -1 for the root.
        pca_components: (45, 45) rows are principal directions of the 45-D axis-angle pose.
        pca_mean: (45,) mean pose (MANO's ``hands_mean``); added unless ``flat_hand_mean``.
        tip_vertex_ids: (5,) int64 vertex ids of the fingertips (thumb, index, middle, ring, pinky).
        joint_limits: optional (15, 3, 2) [min, max] axis-angle limits in radians per joint and axis,
            in each joint's local frame.
        name: which model produced it (``"mano"`` or ``"openhand"``).
        extra: free-form metadata (provenance, version).
    """

    side: Side
    v_template: np.ndarray
    faces: np.ndarray
    j_regressor: np.ndarray
    skin_weights: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    parents: np.ndarray
    pca_components: np.ndarray
    pca_mean: np.ndarray
    tip_vertex_ids: np.ndarray
    joint_limits: np.ndarray | None = None
    name: str = "mano"
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[2])

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first array whose shape is inconsistent."""
        v = self.num_vertices
        expected = {
            "v_template": (v, 3),
            "j_regressor": (NUM_SKELETON_JOINTS, v),
            "skin_weights": (v, NUM_SKELETON_JOINTS),
            "posedirs": (v, 3, 9 * (NUM_SKELETON_JOINTS - 1)),
            "parents": (NUM_SKELETON_JOINTS,),
            "pca_components": (NUM_POSE_PARAMS, NUM_POSE_PARAMS),
            "pca_mean": (NUM_POSE_PARAMS,),
            "tip_vertex_ids": (5,),
        }
        for key, shape in expected.items():
            got = tuple(getattr(self, key).shape)
            if got != shape:
                raise ValueError(f"hand model array {key!r} has shape {got}, expected {shape}")
        if self.shapedirs.ndim != 3 or self.shapedirs.shape[:2] != (v, 3):
            raise ValueError(f"hand model array 'shapedirs' has shape {self.shapedirs.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"hand model array 'faces' has shape {self.faces.shape}")
        if self.joint_limits is not None and self.joint_limits.shape != (15, 3, 2):
            raise ValueError(f"joint_limits has shape {self.joint_limits.shape}, expected (15,3,2)")
