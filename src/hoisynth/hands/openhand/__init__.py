"""OpenHand: hoisynth's built-in, license-free parametric hand with MANO's interface.

OpenHand is procedural: a designed adult skeleton (:mod:`.skeleton`), a smooth implicit skin
meshed once with marching cubes (:mod:`.mesh_build`), skinning weights, joint regressor and 10
analytic shape blend shapes (:mod:`.skinning`), joint limits, a named pose library and a PCA
pose basis (:mod:`.poses`). :mod:`.build` writes them all to ``assets/openhand_v1.npz``; this
module loads that file. It runs through :class:`~hoisynth.hands.parametric.ParametricHand`
exactly like MANO (16 joints, 45 pose parameters, 21 keypoints, 10 betas); posedirs are zero.

Canonical frame of the right hand in the rest pose (metres): wrist joint at the origin, fingers
along +x, palm normal +y (out of the palm), thumb toward +z. The left hand is the exact mirror
through x = 0 (fingers along -x; palm still +y, thumb still +z), matching
:func:`hoisynth.hands.mirror.mirror_model_data`. :func:`palm_frame` gives the palm centre,
normal, finger and thumb directions of either side.

Joint limits are box bounds on the 45 pose components (see :mod:`.poses` for the anatomical
ranges they come from).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from hoisynth.errors import MissingAssetError
from hoisynth.hands.mirror import mirror_axis_angle_np, mirror_model_data
from hoisynth.hands.model_data import HandModelData, Side
from hoisynth.hands.openhand.asset import DEFAULT_ASSET, arrays_to_model_data
from hoisynth.hands.openhand.skeleton import PalmFrame, palm_frame
from hoisynth.hands.parametric import HandInputError, ParametricHand

__all__ = [
    "OpenHand",
    "PalmFrame",
    "load_openhand_arrays",
    "load_openhand_data",
    "openhand_pose",
    "openhand_pose_names",
    "palm_frame",
]


@lru_cache(maxsize=4)
def _load(path: str) -> dict[str, np.ndarray]:
    p = Path(path)
    if not p.is_file():
        raise MissingAssetError(
            f"OpenHand asset {p} is missing; "
            "rebuild it with 'python -m hoisynth.hands.openhand.build'"
        )
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_openhand_arrays(path: str | Path = DEFAULT_ASSET) -> dict[str, np.ndarray]:
    """All arrays of the asset (a copy), including ``poses``/``pose_names`` and ``rest_joints``."""
    return {k: v.copy() for k, v in _load(str(path)).items()}


def load_openhand_data(side: Side = "right", path: str | Path = DEFAULT_ASSET) -> HandModelData:
    """OpenHand's :class:`HandModelData` for ``side`` (the left is the mirror of the right)."""
    if side not in ("right", "left"):
        raise HandInputError(f"unknown hand side {side!r}; use 'right' or 'left'")
    right = arrays_to_model_data(_load(str(path)))
    return right if side == "right" else mirror_model_data(right)


def openhand_pose_names(path: str | Path = DEFAULT_ASSET) -> list[str]:
    """Names of the built-in pose library (``flat``, ``relaxed``, ``fist``, ``pinch``, ...)."""
    return [str(n) for n in _load(str(path))["pose_names"]]


def openhand_pose(name: str, side: Side = "right", path: str | Path = DEFAULT_ASSET) -> np.ndarray:
    """(45,) full axis-angle pose (radians) of a library pose; mirrored for the left hand.

    Pass it as ``hand_pose`` to a model built with ``flat_hand_mean=True`` (or subtract
    ``pca_mean`` otherwise).
    """
    arrays = _load(str(path))
    names = [str(n) for n in arrays["pose_names"]]
    if name not in names:
        raise HandInputError(f"unknown OpenHand pose {name!r}; choose one of {', '.join(names)}")
    if side not in ("right", "left"):
        raise HandInputError(f"unknown hand side {side!r}; use 'right' or 'left'")
    pose = arrays["poses"][names.index(name)].astype(np.float64)
    return pose if side == "right" else mirror_axis_angle_np(pose)


class OpenHand(ParametricHand):
    """The built-in open hand: a :class:`ParametricHand` loaded from ``openhand_v1.npz``.

    Args:
        use_pca: ``hand_pose`` holds ``num_pca_comps`` PCA coefficients.
        num_pca_comps: number of PCA coefficients (1..45).
        flat_hand_mean: if False the PCA mean pose (a relaxed hand) is added to ``hand_pose``.
        path: asset file (defaults to the shipped one).
        dtype: floating dtype of the buffers.
    """

    def __init__(
        self,
        use_pca: bool = False,
        num_pca_comps: int = 24,
        flat_hand_mean: bool = False,
        path: str | Path = DEFAULT_ASSET,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__(
            load_openhand_data("right", path),
            None,
            use_pca=use_pca,
            num_pca_comps=num_pca_comps,
            flat_hand_mean=flat_hand_mean,
            name="openhand",
            dtype=dtype,
        )
        self.asset_path = Path(path)

    def library_pose(self, name: str, side: Side = "right", batch: int = 1) -> torch.Tensor:
        """(batch, 45) full axis-angle pose of a library pose, as ``forward``'s ``hand_pose``
        (the mean pose is subtracted when ``flat_hand_mean`` is False; PCA is not applied)."""
        full = torch.as_tensor(openhand_pose(name, side, self.asset_path), dtype=self.dtype)
        full = full.to(self.device).expand(batch, 45)
        return full - self._pose_mean(self._check_side(side))
