"""Canonical per-frame feature vectors: the space the generative models work in.

A :class:`HOISequence` is encoded into a (T, D) array and decoded back. The layout, per frame, in
this order (DiffH2O sec. 4.1, FlowHOI's 117-D variant):

=================  =====  ===========================================================
block              dims   meaning
=================  =====  ===========================================================
object position    3      object translation minus the reference position (below)
object rotation    6      continuous 6D rotation (first two matrix columns)
right hand root    3      hand ``transl`` minus the reference position
right hand orient  6      6D of the wrist's global orientation
right hand pose    k      k PCA coefficients of the 45-D finger pose (k = 24 default)
right distances    21|63  per keypoint: signed distance to the object surface (FlowHOI,
                          ``distance_mode="scalar"``) or the 3D offset to the closest
                          surface point (DiffH2O, ``distance_mode="offset"``)
left hand ...      same   as the right hand
=================  =====  ===========================================================

The object blocks are left out for the grasping stage (``include_object=False``): the object is
static there. Dimensions: with the object, k = 24, scalar distances 9 + 2 x 54 = **117** (FlowHOI);
with offsets 9 + 2 x 96 = 201 (DiffH2O). Hands only: 108 and 192.

The reference position is the object's position at the grasp/transition frame, so hand and
object positions are relative to where the object was grasped (DiffH2O's normalisation); decode
takes it back as an argument (the object's resting place in the scene being generated).
The distance blocks are redundant given the other blocks; they are inputs for learning and
guidance, and decoding ignores them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.rotations import (
    axis_angle_to_matrix,
    axis_angle_to_rotation_6d,
    rotation_6d_to_axis_angle,
)

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

SIDES: tuple[str, str] = ("right", "left")


@dataclass(frozen=True)
class FeatureConfig:
    """Which feature variant to use (see the module docstring for the layout)."""

    distance_mode: Literal["scalar", "offset"] = "scalar"
    num_pca_comps: int = 24
    include_object: bool = True

    @property
    def distance_dim(self) -> int:
        return 21 if self.distance_mode == "scalar" else 63

    @property
    def hand_dim(self) -> int:
        return 3 + 6 + self.num_pca_comps + self.distance_dim

    @property
    def object_dim(self) -> int:
        return 9 if self.include_object else 0

    @property
    def dim(self) -> int:
        return self.object_dim + 2 * self.hand_dim

    def slices(self) -> dict[str, slice]:
        """Named column ranges, e.g. ``"right.pose"`` or ``"object.rot6d"``."""
        out: dict[str, slice] = {}
        start = 0

        def take(name: str, width: int) -> None:
            nonlocal start
            out[name] = slice(start, start + width)
            start += width

        if self.include_object:
            take("object.position", 3)
            take("object.rot6d", 6)
        for side in SIDES:
            take(f"{side}.transl", 3)
            take(f"{side}.rot6d", 6)
            take(f"{side}.pose", self.num_pca_comps)
            take(f"{side}.distances", self.distance_dim)
        return out

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def _hand_pca(hand_model: HandModel, full_pose: np.ndarray, side: str, k: int) -> np.ndarray:
    """(T, 45) applied axis-angle pose -> (T, k) PCA coefficients of ``hand_model``."""
    comps = torch.as_tensor(hand_model.model_data(side).pca_components[:k], dtype=torch.float64)
    mean = 0.0 if hand_model.flat_hand_mean else hand_model.model_data(side).pca_mean
    centred = torch.as_tensor(full_pose - mean, dtype=torch.float64)
    return (centred @ torch.linalg.pinv(comps)).numpy()


def _hand_pose_from_pca(hand_model: HandModel, coeffs: np.ndarray, side: str) -> np.ndarray:
    data = hand_model.model_data(side)
    mean = 0.0 if hand_model.flat_hand_mean else data.pca_mean
    return coeffs @ data.pca_components[: coeffs.shape[1]] + mean


def joint_object_distances(
    joints: np.ndarray,
    object_mesh: ObjectMesh,
    object_transl: np.ndarray,
    object_orient: np.ndarray,
    mode: Literal["scalar", "offset"] = "scalar",
) -> np.ndarray:
    """Distances of world-frame joints (T, J, 3) to the posed object surface.

    Returns (T, J) signed distances (negative inside) for ``"scalar"`` or (T, J, 3) world-frame
    vectors from each joint to its closest surface point for ``"offset"``.
    """
    rot = axis_angle_to_matrix(torch.as_tensor(object_orient, dtype=torch.float64)).numpy()
    local = np.einsum("tji,tkj->tki", rot, joints - object_transl[:, None, :])  # R^T (p - t)
    flat = local.reshape(-1, 3)
    if mode == "scalar":
        return object_mesh.signed_distance(flat).reshape(joints.shape[:2])
    closest, _, _ = object_mesh.closest_points(flat)
    offsets_local = (closest - flat).reshape(joints.shape)
    return np.einsum("tij,tkj->tki", rot, offsets_local)


class FeatureCodec:
    """Encode :class:`HOISequence` objects into (T, D) features and decode them back."""

    def __init__(self, hand_model: HandModel, config: FeatureConfig | None = None) -> None:
        self.hand_model = hand_model
        self.config = config or FeatureConfig()
        if self.config.num_pca_comps > 45 or self.config.num_pca_comps < 1:
            raise ValueError("num_pca_comps must be between 1 and 45")

    @property
    def dim(self) -> int:
        return self.config.dim

    def reference_position(self, seq: HOISequence) -> np.ndarray:
        """The object position at the grasp frame (frame 0 when the sequence has no label)."""
        frame = int(seq.labels.get("grasp_frame", 0) or 0)
        frame = min(max(frame, 0), seq.num_frames - 1)
        return np.asarray(seq.object_transl[frame], dtype=np.float64)

    def encode(self, seq: HOISequence, object_mesh: ObjectMesh | None = None) -> np.ndarray:
        """Features (T, D) float32 of ``seq``; ``object_mesh`` defaults to the sequence's own."""
        cfg = self.config
        mesh = object_mesh or ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
        ref = self.reference_position(seq)
        obj_t = np.asarray(seq.object_transl, np.float64)
        obj_r = np.asarray(seq.object_orient, np.float64)
        blocks: list[np.ndarray] = []
        if cfg.include_object:
            blocks.append(obj_t - ref)
            blocks.append(axis_angle_to_rotation_6d(torch.as_tensor(obj_r)).numpy())
        outputs = seq.hand_outputs(self.hand_model, keypoints_only=True)
        for side in SIDES:
            track = seq.hands[side]
            if side not in outputs:  # an absent hand is all zeros
                blocks.append(np.zeros((seq.num_frames, cfg.hand_dim)))
                continue
            blocks.append(np.asarray(track.transl, np.float64) - ref)
            blocks.append(axis_angle_to_rotation_6d(torch.as_tensor(track.global_orient)).numpy())
            blocks.append(_hand_pca(self.hand_model, track.hand_pose, side, cfg.num_pca_comps))
            joints = outputs[side].joints.detach().double().numpy()
            dist = joint_object_distances(joints, mesh, obj_t, obj_r, cfg.distance_mode)
            blocks.append(dist.reshape(seq.num_frames, -1))
        features = np.concatenate(blocks, axis=1).astype(np.float32)
        if not np.all(np.isfinite(features)):
            raise ValueError("encoded features contain NaN or inf; check the sequence values")
        return features

    def decode(
        self,
        features: np.ndarray,
        template: HOISequence,
        reference_position: np.ndarray | None = None,
    ) -> HOISequence:
        """Build a sequence from features (T, D), copying object, texts and shapes from
        ``template``. Without object blocks the object stays at ``template``'s first pose.
        """
        cfg = self.config
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != cfg.dim:
            raise ValueError(f"features must be (T, {cfg.dim}) for this config, got {f.shape}")
        ref = (
            self.reference_position(template)
            if reference_position is None
            else np.asarray(reference_position, np.float64)
        )
        sl = cfg.slices()
        frames = f.shape[0]
        if cfg.include_object:
            obj_t = f[:, sl["object.position"]] + ref
            obj_r = rotation_6d_to_axis_angle(torch.as_tensor(f[:, sl["object.rot6d"]])).numpy()
        else:
            obj_t = np.repeat(np.asarray(template.object_transl[:1], np.float64), frames, 0)
            obj_r = np.repeat(np.asarray(template.object_orient[:1], np.float64), frames, 0)
        hands = {}
        for side in SIDES:
            base = template.hands[side]
            orient = rotation_6d_to_axis_angle(torch.as_tensor(f[:, sl[f"{side}.rot6d"]])).numpy()
            pose = _hand_pose_from_pca(self.hand_model, f[:, sl[f"{side}.pose"]], side)
            hands[side] = HandTrack(
                global_orient=orient.astype(np.float32),
                hand_pose=pose.astype(np.float32),
                transl=(f[:, sl[f"{side}.transl"]] + ref).astype(np.float32),
                betas=np.asarray(base.betas, np.float32),
                scale=base.scale,
                present=base.present,
            )
        labels = dict(template.labels)
        if "grasp_frame" in labels and labels["grasp_frame"] >= frames:
            labels.pop("grasp_frame")
        return replace(
            template,
            object_transl=obj_t.astype(np.float32),
            object_orient=obj_r.astype(np.float32),
            hands=hands,
            labels=labels,
        )
