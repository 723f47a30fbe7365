"""How the interaction stage is joined to the grasping stage's prefix: a table of strategies,
one chosen (and validated) before any sampling.

- ``impute`` (DiffH2O eq. 5, subsequence imputing): the prefix of every denoised estimate is
  replaced by the grasp; after sampling the prefix is exactly the grasp stage's output.
- ``inpaint`` (FlowHOI eqs. 23-24): soft inpainting of the prefix while tau < 0.9 plus a hard
  clamp of the transition frame.

``"auto"`` picks imputing for a diffusion model and inpainting for a flow model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from hoisynth.generative import sampling as gs
from hoisynth.pipeline.inputs import PipelineError


def _impute(values: torch.Tensor, known: torch.Tensor, grasp_frames: int) -> gs.StepCallback:
    return gs.impute_clean(values, known)


def _inpaint(values: torch.Tensor, known: torch.Tensor, grasp_frames: int) -> gs.StepCallback:
    transition = torch.zeros_like(known)
    transition[:, grasp_frames - 1] = True
    return gs.compose(gs.soft_inpaint(values, known, until=0.9), gs.hard_clamp(values, transition))


@dataclass(frozen=True)
class Join:
    """A joining strategy.

    Attributes:
        name: ``"impute"`` or ``"inpaint"``.
        callback: ``(values, known, grasp_frames) -> StepCallback`` of the interaction stage's
            sampling, with ``values`` the normalised prefix and ``known`` its mask.
        exact_prefix: the sampled prefix is replaced by the grasp stage's output afterwards.
    """

    name: str
    callback: Callable[[torch.Tensor, torch.Tensor, int], gs.StepCallback]
    exact_prefix: bool


JOINS: dict[str, Join] = {
    "impute": Join("impute", _impute, exact_prefix=True),
    "inpaint": Join("inpaint", _inpaint, exact_prefix=False),
}
#: The strategy ``"auto"`` picks per process kind of the interaction stage.
AUTO_JOIN = {"diffusion": "impute", "flow": "inpaint"}


def choose_join(name: str, kind: str) -> Join:
    """The strategy ``name`` (``"auto"``: by the interaction stage's ``kind``); raises on an
    unknown name."""
    if name == "auto":
        name = AUTO_JOIN[kind]
    if name not in JOINS:
        raise PipelineError(f"unknown join {name!r}; use auto, {' or '.join(JOINS)}")
    return JOINS[name]
