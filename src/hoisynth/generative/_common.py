"""Small helpers shared by the diffusion and flow processes (masked loss, seeded noise, the
``training_loss`` shortcut)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.models.conditioning import Condition, Denoiser


@dataclass
class TrainOutput:
    """Result of one training-loss evaluation.

    Attributes:
        loss: scalar loss with grad.
        logs: floats ``loss`` and ``mse`` (unweighted).
        prediction: (B, T, D) the network's clean estimate (diffusion ``x0_hat``, flow
            ``x1_hat``), with grad; feed it to an auxiliary loss such as the alignment loss.
        x_noisy: (B, T, D) the network input.
        t: (B,) the network time.
    """

    loss: torch.Tensor
    logs: dict[str, float]
    prediction: torch.Tensor
    x_noisy: torch.Tensor
    t: torch.Tensor


class TrainingLoss:
    """``training_loss``: the ``(loss, logs)`` of the process's own ``training_step``."""

    def training_loss(
        self,
        net: Denoiser,
        x: torch.Tensor,
        cond: Condition | None,
        frame_mask: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """``(loss, logs)`` of :meth:`training_step` (same arguments; ``x`` is the clean data)."""
        out = self.training_step(net, x, cond, frame_mask, **kwargs)  # type: ignore[attr-defined]
        return out.loss, out.logs


def masked_mse(
    pred: torch.Tensor,
    target: torch.Tensor,
    frame_mask: torch.Tensor | None,
    feature_weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """MSE over real frames: ``sum m w (pred - target)^2 / (D * sum m)``.

    Args:
        pred, target: (B, T, D).
        frame_mask: (B, T) bool/float or None (all frames real).
        feature_weights: (D,) or None.

    Returns:
        ``(loss, {"loss": float, "mse": float})``; ``mse`` ignores the feature weights.
    """
    err = (pred - target) ** 2
    if frame_mask is None:
        m = torch.ones(err.shape[:-1], dtype=err.dtype, device=err.device)
    else:
        if frame_mask.shape != err.shape[:-1]:
            raise GenerativeConfigError(
                f"frame_mask must be (B, T) = {tuple(err.shape[:-1])}, "
                f"got {tuple(frame_mask.shape)}"
            )
        m = frame_mask.to(err.dtype)
    denom = (m.sum() * err.shape[-1]).clamp(min=1.0)
    plain = (err * m.unsqueeze(-1)).sum() / denom
    if feature_weights is None:
        loss = plain
    else:
        w = torch.as_tensor(feature_weights, dtype=err.dtype, device=err.device)
        if w.shape != err.shape[-1:]:
            raise GenerativeConfigError(
                f"feature_weights must have shape ({err.shape[-1]},), got {tuple(w.shape)}"
            )
        loss = (err * m.unsqueeze(-1) * w).sum() / denom
    return loss, {"loss": float(loss.detach()), "mse": float(plain.detach())}


def frame_mask_of(
    frame_mask: torch.Tensor | None, cond: Condition | None, x: torch.Tensor
) -> torch.Tensor | None:
    if frame_mask is None and cond is not None:
        frame_mask = cond.frame_mask
    return None if frame_mask is None else frame_mask.to(x.device)


def randn(
    shape: tuple[int, ...] | torch.Size, like: torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """Standard normal of ``shape`` with ``like``'s dtype/device.

    Drawn on the generator's device and then moved, so a seed gives the same numbers whatever the
    target device is.
    """
    device = generator.device if generator is not None else like.device
    z = torch.randn(tuple(shape), generator=generator, device=device, dtype=like.dtype)
    return z.to(like.device)
