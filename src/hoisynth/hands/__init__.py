"""Hand models: one :class:`~hoisynth.hands.base.HandModel` interface, two models.

- ``"openhand"``: the built-in, license-free :class:`~hoisynth.hands.openhand.OpenHand`;
- ``"mano"``: :class:`~hoisynth.hands.mano.MANOModel` read from the user's MANO files
  (``mano_dir``, else ``$HOISYNTH_MANO_DIR``).

Build one with :func:`create`; :class:`HandModelSet` hands out one model per name (the name a
``HOISequence``, a dataset index or a model folder records), building each once.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

import torch

from hoisynth.errors import HoisynthError

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

#: The hand-model names hoisynth knows (as recorded in sequences, indexes and model.json).
HAND_MODEL_NAMES: tuple[str, ...] = ("openhand", "mano")
#: Environment variable naming the folder with MANO_RIGHT.pkl / MANO_LEFT.pkl.
MANO_DIR_ENV = "HOISYNTH_MANO_DIR"

__all__ = ["HAND_MODEL_NAMES", "MANO_DIR_ENV", "HandModelSet", "check_name", "create"]


def check_name(name: str) -> str:
    """``name`` if it is a known hand model, else a one-line error saying which exist."""
    if name not in HAND_MODEL_NAMES:
        raise HoisynthError(
            f"unknown hand model {name!r}; use {' or '.join(repr(n) for n in HAND_MODEL_NAMES)}"
        )
    return name


def create(
    name: str = "openhand",
    mano_dir: str | os.PathLike[str] | None = None,
    *,
    flat_hand_mean: bool = False,
    use_pca: bool = False,
    num_pca_comps: int = 24,
    dtype: torch.dtype = torch.float32,
) -> HandModel:
    """A new hand model by name.

    Args:
        name: ``"openhand"`` or ``"mano"``.
        mano_dir: folder with the MANO files (None: ``$HOISYNTH_MANO_DIR``); MANO only.
        flat_hand_mean: if False (MANO's default) the model's mean pose is added to
            ``hand_pose``; sequences and features are relative to the flat hand either way.
        use_pca, num_pca_comps, dtype: as for :class:`~hoisynth.hands.parametric.ParametricHand`.

    Raises:
        HoisynthError: unknown name; MissingAssetError: MANO files not found (the message names
        ``--mano-dir`` and ``$HOISYNTH_MANO_DIR``).
    """
    opts: dict[str, Any] = {
        "use_pca": use_pca,
        "num_pca_comps": num_pca_comps,
        "flat_hand_mean": flat_hand_mean,
    }
    if check_name(name) == "openhand":
        from hoisynth.hands.openhand import OpenHand

        return OpenHand(dtype=dtype, **opts)
    from hoisynth.hands.mano import MANOModel

    return MANOModel.from_dir(mano_dir, dtype=dtype, **opts)


class HandModelSet:
    """One hand model per name, each built on first use with :func:`create`.

    Use it where sequences of either model are posed (evaluation, viewers): ``models(name)``
    or ``models.for_sequence(seq)``. The models are shared: do not move or cast them.

    Args:
        mano_dir: MANO folder (None: ``$HOISYNTH_MANO_DIR``).
        flat_hand_mean: passed to :func:`create`.
    """

    def __init__(
        self, mano_dir: str | os.PathLike[str] | None = None, flat_hand_mean: bool = True
    ) -> None:
        self.mano_dir = mano_dir
        self.flat_hand_mean = flat_hand_mean
        self._models: dict[str, HandModel] = {}

    def __call__(self, name: str) -> HandModel:
        if name not in self._models:
            self._models[name] = create(name, self.mano_dir, flat_hand_mean=self.flat_hand_mean)
        return self._models[name]

    def for_sequence(self, seq: Any) -> HandModel:
        """The model of a :class:`~hoisynth.data.sequence.HOISequence` (its ``hand_model``)."""
        return self(seq.hand_model)
