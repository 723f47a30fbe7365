"""A two-sided parametric hand built from :class:`HandModelData` arrays (MANO's layout).

Both :class:`~hoisynth.hands.mano.MANOModel` and the built-in OpenHand are this class with
different data. The left side defaults to the exact mirror of the right (:mod:`.mirror`).
"""

from __future__ import annotations

import numpy as np
import torch

from hoisynth.errors import HoisynthError
from hoisynth.hands.base import HandModel, HandOutput
from hoisynth.hands.lbs import skin
from hoisynth.hands.mirror import mirror_model_data
from hoisynth.hands.model_data import (
    KEYPOINT_SOURCES,
    NUM_POSE_PARAMS,
    NUM_SKELETON_JOINTS,
    HandModelData,
    Side,
)

_SIDES: tuple[Side, ...] = ("right", "left")
_FLOAT_KEYS = (
    "v_template",
    "shapedirs",
    "posedirs",
    "j_regressor",
    "skin_weights",
    "pca_components",
    "pca_mean",
)


class HandInputError(HoisynthError, ValueError):
    """Pose, shape or side arguments of a hand model have the wrong shape or value."""


def _keypoint_index() -> torch.Tensor:
    """(21,) index into ``cat([skeleton_joints(16), tips(5)])`` for each output keypoint."""
    idx = [s if s >= 0 else NUM_SKELETON_JOINTS + (-s - 1) for s in KEYPOINT_SOURCES]
    return torch.tensor(idx, dtype=torch.long)


class ParametricHand(HandModel):
    """MANO-style hand: shape blend shapes, pose correctives, LBS, optional PCA pose space.

    Args:
        right: the right-hand arrays (``side == "right"``).
        left: the left-hand arrays; None makes the left the exact mirror image of the right.
        use_pca: ``hand_pose`` passed to :meth:`forward` holds ``num_pca_comps`` PCA
            coefficients instead of 45 axis-angle values.
        num_pca_comps: number of PCA coefficients, 1..45.
        flat_hand_mean: if False (MANO's default) the model's mean pose is added to the decoded
            pose, so a zero ``hand_pose`` gives the relaxed mean hand instead of the flat one.
        name: model name (``"mano"``, ``"openhand"``).
        dtype: floating dtype of the buffers. ``torch.float64`` keeps the arrays' full precision,
            whereas ``.double()`` on a float32 model casts already-rounded values.

    All arrays are buffers (not saved in ``state_dict``); ``.to()``, ``.double()`` move and cast
    them.
    """

    def __init__(
        self,
        right: HandModelData,
        left: HandModelData | None = None,
        *,
        use_pca: bool = False,
        num_pca_comps: int = 24,
        flat_hand_mean: bool = False,
        name: str = "parametric",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if right.side != "right":
            raise ValueError(f"'right' model data has side {right.side!r}, expected 'right'")
        right.validate()
        if left is None:
            left = mirror_model_data(right)
        if left.side != "left":
            raise ValueError(f"'left' model data has side {left.side!r}, expected 'left'")
        left.validate()
        if left.num_betas != right.num_betas:
            raise ValueError(
                f"left and right hands have {left.num_betas} and {right.num_betas} betas"
            )
        if not 1 <= int(num_pca_comps) <= NUM_POSE_PARAMS:
            raise HandInputError(
                f"num_pca_comps must be in 1..{NUM_POSE_PARAMS}, got {num_pca_comps}"
            )
        self.name = name
        self.use_pca = bool(use_pca)
        self.num_pca_comps = int(num_pca_comps)
        self.flat_hand_mean = bool(flat_hand_mean)
        self._data: dict[str, HandModelData] = {"right": right, "left": left}
        self._parents: dict[str, tuple[int, ...]] = {}
        self._has_posedirs: dict[str, bool] = {}
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating type, got {dtype}")
        for side, data in self._data.items():
            for key in _FLOAT_KEYS:
                arr = torch.as_tensor(np.asarray(getattr(data, key), dtype=np.float64))
                self.register_buffer(f"{side}_{key}", arr.to(dtype), False)
            for key in ("faces", "tip_vertex_ids"):
                arr = np.asarray(getattr(data, key), dtype=np.int64)
                self.register_buffer(f"{side}_{key}", torch.from_numpy(arr.copy()), False)
            limits = data.joint_limits
            if limits is not None:
                lim = torch.as_tensor(np.asarray(limits, dtype=np.float64).reshape(45, 2))
                self.register_buffer(f"{side}_joint_limits", lim.to(dtype), False)
            self._parents[side] = tuple(int(p) for p in data.parents)
            self._has_posedirs[side] = bool(np.any(data.posedirs))
        self.register_buffer("_keypoint_index", _keypoint_index(), False)

    # ----------------------------------------------------------------------------- accessors
    def _buf(self, side: Side, key: str) -> torch.Tensor:
        return getattr(self, f"{side}_{key}")

    @staticmethod
    def _check_side(side: str) -> Side:
        if side not in _SIDES:
            raise HandInputError(f"unknown hand side {side!r}; use 'right' or 'left'")
        return side  # type: ignore[return-value]

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the model's buffers."""
        return self.right_v_template.dtype

    @property
    def device(self) -> torch.device:
        return self.right_v_template.device

    @property
    def num_betas(self) -> int:
        """Number of shape coefficients S."""
        return self._data["right"].num_betas

    def model_data(self, side: Side) -> HandModelData:
        """The numpy arrays defining ``side`` (as given, not cast)."""
        return self._data[self._check_side(side)]

    def faces(self, side: Side = "right") -> torch.Tensor:
        """(F, 3) int64 triangles of ``side``'s closed mesh."""
        return self._buf(self._check_side(side), "faces")

    def has_joint_limits(self, side: Side = "right") -> bool:
        return hasattr(self, f"{self._check_side(side)}_joint_limits")

    # ----------------------------------------------------------------------------- input checks
    def _float(self, x: torch.Tensor | np.ndarray | float) -> torch.Tensor:
        return torch.as_tensor(x, dtype=self.dtype, device=self.device)

    def _batch(
        self, x: torch.Tensor, width: int, name: str, batch: int | None = None
    ) -> torch.Tensor:
        x = self._float(x)
        if x.ndim != 2 or x.shape[1] != width:
            raise HandInputError(
                f"{name} must have shape (B, {width}), got {tuple(x.shape)}; add a batch axis"
            )
        if batch is not None and x.shape[0] != batch:
            if x.shape[0] == 1:
                return x.expand(batch, width)
            raise HandInputError(
                f"{name} has batch size {x.shape[0]} but global_orient has {batch}"
            )
        return x

    def _betas(self, betas: torch.Tensor | None, batch: int) -> torch.Tensor:
        s = self.num_betas
        if betas is None:
            return torch.zeros(batch, s, dtype=self.dtype, device=self.device)
        b = self._float(betas)
        if b.ndim == 1:
            b = b.unsqueeze(0)
        if b.ndim != 2 or b.shape[1] > s:
            raise HandInputError(
                f"betas must be (B, S) or (S,) with S <= {s}, got {tuple(b.shape)}"
            )
        if b.shape[1] < s:  # missing coefficients are zero, like a truncated shape space
            b = torch.cat([b, b.new_zeros(b.shape[0], s - b.shape[1])], dim=1)
        if b.shape[0] != batch:
            if b.shape[0] != 1:
                raise HandInputError(f"betas has batch size {b.shape[0]}, expected {batch} or 1")
            b = b.expand(batch, s)
        return b

    def _scale(self, scale: torch.Tensor | float, batch: int) -> torch.Tensor:
        s = self._float(scale)
        if s.ndim == 0:
            s = s.expand(batch)
        if s.ndim != 1 or s.shape[0] not in (1, batch):
            raise HandInputError(f"scale must be a scalar or ({batch},), got {tuple(s.shape)}")
        if bool((s <= 0).any()):
            raise HandInputError("scale must be positive; pass 1.0 for the model's own size")
        return s.expand(batch).reshape(batch, 1, 1)

    # ----------------------------------------------------------------------------- pose spaces
    def _pose_mean(self, side: Side) -> torch.Tensor:
        mean = self._buf(side, "pca_mean")
        return torch.zeros_like(mean) if self.flat_hand_mean else mean

    def pose_from_pca(self, coeffs: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """(B, k) PCA coefficients, k <= 45 -> (B, 45) axis-angle pose (mean added unless flat)."""
        side = self._check_side(side)
        c = self._float(coeffs)
        if c.ndim != 2 or not 1 <= c.shape[1] <= NUM_POSE_PARAMS:
            raise HandInputError(
                f"PCA coefficients must be (B, k) with k <= {NUM_POSE_PARAMS}, got {tuple(c.shape)}"
            )
        comps = self._buf(side, "pca_components")[: c.shape[1]]
        return c @ comps + self._pose_mean(side)

    def pca_from_pose(self, full_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """(B, 45) axis-angle pose -> (B, num_pca_comps) least-squares PCA coefficients.

        Inverse of :meth:`pose_from_pca` for poses inside the span of the first components.
        """
        side = self._check_side(side)
        p = self._batch(full_pose, NUM_POSE_PARAMS, "full_pose")
        comps = self._buf(side, "pca_components")[: self.num_pca_comps]  # (k, 45)
        # Solves min_c |c @ comps - (p - mean)|; pinv also copes with non-orthonormal bases.
        return (p - self._pose_mean(side)) @ torch.linalg.pinv(comps)

    def decode_hand_pose(self, hand_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """``forward``'s ``hand_pose`` (PCA or axis-angle) -> (B, 45) applied axis-angle pose."""
        side = self._check_side(side)
        if self.use_pca:
            return self.pose_from_pca(
                self._batch(hand_pose, self.num_pca_comps, "hand_pose (PCA coefficients)"), side
            )
        return self._batch(hand_pose, NUM_POSE_PARAMS, "hand_pose") + self._pose_mean(side)

    def encode_hand_pose(self, full_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """Inverse of :meth:`decode_hand_pose` (least squares when ``use_pca``)."""
        side = self._check_side(side)
        if self.use_pca:
            return self.pca_from_pose(full_pose, side)
        return self._batch(full_pose, NUM_POSE_PARAMS, "full_pose") - self._pose_mean(side)

    def clamp_to_limits(self, full_pose: torch.Tensor, side: Side = "right") -> torch.Tensor:
        """Clamp a (B, 45) axis-angle pose to the joint limits (radians, per joint and axis)."""
        side = self._check_side(side)
        if not self.has_joint_limits(side):
            raise HandInputError(
                f"the {self.name} {side} hand has no joint limits; skip clamp_to_limits for it"
            )
        p = self._batch(full_pose, NUM_POSE_PARAMS, "full_pose")
        lim = self._buf(side, "joint_limits")
        return torch.clamp(p, min=lim[:, 0], max=lim[:, 1])

    # ----------------------------------------------------------------------------- posing
    def rest_joints(self, side: Side = "right", betas: torch.Tensor | None = None) -> torch.Tensor:
        """Skeleton joints of the shaped rest pose: (B, 16, 3) for (B, S) betas, else (16, 3)."""
        side = self._check_side(side)
        batched = betas is not None and torch.as_tensor(betas).ndim == 2
        b = self._betas(betas, 1 if betas is None else max(1, torch.as_tensor(betas).shape[0]))
        v = self._buf(side, "v_template") + torch.einsum(
            "vcs,bs->bvc", self._buf(side, "shapedirs"), b
        )
        joints = torch.einsum("jv,bvc->bjc", self._buf(side, "j_regressor"), v)
        return joints if batched else joints[0]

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
        """Pose the hand; see :meth:`HandModel.forward` for shapes. Inputs are cast to ``dtype``.

        ``keypoints_only=True`` skins only the 5 fingertip vertices (much faster when only the
        21 keypoints are needed): ``vertices`` is then the (B, 5, 3) tips.

        Order of operations: LBS about the rest wrist, then uniform ``scale`` about the posed
        wrist joint, then ``transl``.
        """
        side = self._check_side(side)
        go = self._batch(global_orient, 3, "global_orient")
        batch = go.shape[0]
        full = self.decode_hand_pose(hand_pose, side)
        if full.shape[0] != batch:
            raise HandInputError(
                f"hand_pose has batch size {full.shape[0]} but global_orient has {batch}"
            )
        pose = torch.cat([go, full], dim=1).reshape(batch, NUM_SKELETON_JOINTS, 3)
        tip_ids = self._buf(side, "tip_vertex_ids")
        res = skin(
            pose,
            self._betas(betas, batch),
            self._buf(side, "v_template"),
            self._buf(side, "shapedirs"),
            self._buf(side, "posedirs"),
            self._buf(side, "j_regressor"),
            self._buf(side, "skin_weights"),
            self._parents[side],
            vertex_ids=tip_ids if keypoints_only else None,
            has_posedirs=self._has_posedirs[side],
        )
        verts, skel = res.vertices, res.joints
        tips = verts if keypoints_only else verts[:, tip_ids]
        keypoints = torch.cat([skel, tips], dim=1)[:, self._keypoint_index]
        if scale is not None:
            s = self._scale(scale, batch)
            wrist = skel[:, :1]
            verts = wrist + s * (verts - wrist)
            keypoints = wrist + s * (keypoints - wrist)
            skel = wrist + s * (skel - wrist)
        if transl is not None:
            t = self._batch(transl, 3, "transl", batch).unsqueeze(1)
            verts, keypoints, skel = verts + t, keypoints + t, skel + t
        return HandOutput(
            vertices=verts,
            faces=self._buf(side, "faces"),
            joints=keypoints,
            skeleton_joints=skel,
            full_pose=full,
            side=side,
        )
