"""A trained stage model (network, generative process, normalisation), the sampler and steps
it runs with, and the raw features of both stages."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hoisynth.data.features import FeatureConfig
from hoisynth.errors import GenerativeConfigError
from hoisynth.generative.diffusion import GaussianDiffusion
from hoisynth.generative.flow import FlowMatching
from hoisynth.generative.sampling import SAMPLERS, resolve_sampler
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.pipeline.inputs import PipelineError
from hoisynth.training.config import TrainConfig

#: Sampler shorthands: the process kind names its usual sampler.
SAMPLER_SHORTHANDS = {FlowMatching.name: "euler", GaussianDiffusion.name: "ddim"}
#: Flow sampling steps when the caller gives none: 20 Euler steps are as good as 50 for the
#: default model on the text-following benchmark, 2.5x faster.
DEFAULT_FLOW_STEPS = 20


@dataclass(frozen=True)
class SamplingPlan:
    """The sampler and number of steps one stage actually runs."""

    sampler: str
    steps: int


@dataclass
class StageOutputs:
    """Raw features of both stages (before decoding).

    Attributes:
        grasp: (B, n_g, hands dims) grasping-stage features.
        full: (B, n, D) whole-sequence features; its first ``grasp_frames`` frames are the
            grasping stage's (imputed exactly, or inpainted and clamped at the transition).
        mesh: the object as placed (resting on the table at the origin).
        grasp_frames: n_g.
        join: ``"impute"``, ``"inpaint"`` or ``"none"`` (single-stage model).
        plans: the sampler and steps each stage ran (``"grasp"``, ``"full"``).
    """

    grasp: torch.Tensor
    full: torch.Tensor
    mesh: ObjectMesh
    grasp_frames: int
    join: str
    plans: dict[str, SamplingPlan] | None = None


class StageModel:
    """A trained stage: network (EMA weights), generative process and normalisation."""

    def __init__(
        self, net: torch.nn.Module, process: GaussianDiffusion | FlowMatching, config: TrainConfig
    ) -> None:
        self.net = net.eval()
        self.process = process
        self.config = config
        norm = config.data.normalization or {}
        if "mean" not in norm or "std" not in norm:
            raise PipelineError("the checkpoint has no normalisation statistics; retrain it")
        self.mean = torch.as_tensor(np.asarray(norm["mean"], np.float32))
        self.std = torch.as_tensor(np.asarray(norm["std"], np.float32))
        self.info = norm

    @classmethod
    def load(cls, path: str | Path) -> StageModel:
        from hoisynth.training.checkpoint import load_for_inference

        net, process, config = load_for_inference(path)
        return cls(net, process, config)

    @property
    def has_scene_input(self) -> bool:
        """Whether the network takes a scene (a scene DiT with a scene encoder)."""
        return bool(getattr(self.net, "has_scene_input", False))

    @property
    def kind(self) -> str:
        """``"flow"`` or ``"diffusion"``."""
        return self.process.name

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    def plan(self, sampler: str | None, steps: int | None) -> SamplingPlan:
        """The sampler and steps this stage runs for a request (None: the defaults; the
        shorthands ``"flow"`` / ``"diffusion"`` name the kind's usual sampler); raises on a
        sampler of the other kind or fewer than one step."""
        if steps is not None and steps < 1:
            raise PipelineError(f"steps must be >= 1, got {steps}")
        name = sampler or None
        if name in SAMPLER_SHORTHANDS:
            name = SAMPLER_SHORTHANDS[name]
        if steps is None and self.kind == FlowMatching.name:
            steps = DEFAULT_FLOW_STEPS
        try:
            return SamplingPlan(*resolve_sampler(self.process, name, steps))
        except GenerativeConfigError:
            names = SAMPLERS[self.kind]
            raise PipelineError(
                f"sampler {name!r} does not fit this {self.kind} model; use "
                f"{', '.join(names[:-1])} or {names[-1]}"
            ) from None


def sampled_window(stage: StageModel, length: int, real: int) -> int:
    """Frames to sample of a ``length``-frame window with ``real`` real frames: just the real
    ones for networks whose real frames ignore the padding (same numbers, less work)."""
    return real if getattr(stage.net, "padding_free", False) else length


def detect_grasp_frames(features: torch.Tensor, config: FeatureConfig, default: int) -> int:
    """Frames up to the grasp of single-stage samples (B, T, D): the last frame before the
    object (in any sample) has moved 1 cm from where it started, at least 2; ``default`` when
    it never moves."""
    sl = config.slices()
    pos = features[..., sl["object.position"]]
    moved = (pos - pos[:, :1]).norm(dim=-1) > 0.01  # (B, T)
    any_moved = moved.any(dim=0)
    if not bool(any_moved.any()):
        return int(min(default, features.shape[1] - 1))
    first = int(torch.nonzero(any_moved)[0, 0])
    return int(min(max(first, 2), features.shape[1] - 1))
