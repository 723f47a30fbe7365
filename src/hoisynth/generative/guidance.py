"""Classifier-free guidance (Ho & Salimans 2022), shared by diffusion and flow matching.

Both DiffH2O (Sec. 4.2, "classifier-free manner") and FlowHOI (supp. Sec. A: drop probability 0.1
in training, scale 2.5 at inference) train one network for the conditional and the unconditional
model; the unconditional model is the same network with ``Condition.drop = True`` (the backbone
swaps in its learned null condition).

At sampling time the guided output is ``out = out_uncond + s (out_cond - out_uncond)``, applied to
the raw network output (eps, x0, x1 or v). Each of those is an affine function of the others for a
fixed state and time, so guiding the raw output equals guiding the derived clean estimate or
velocity. Both passes run as ONE network call on a doubled batch ``[cond; uncond]``.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.models.conditioning import Condition, Denoiser

DEFAULT_GUIDANCE_SCALE = 2.5  # FlowHOI supp. Sec. A
DEFAULT_COND_DROP_PROB = 0.1  # FlowHOI supp. Sec. A


def _drop_or_false(cond: Condition, batch: int, device: torch.device) -> torch.Tensor:
    if cond.drop is None:
        return torch.zeros(batch, dtype=torch.bool, device=device)
    return cond.drop.to(device=device, dtype=torch.bool)


def cfg_denoise(
    net: Denoiser,
    x: torch.Tensor,
    t: torch.Tensor,
    cond: Condition | None,
    scale: float = DEFAULT_GUIDANCE_SCALE,
) -> torch.Tensor:
    """Guided network output ``uncond + scale * (cond - uncond)``.

    Args:
        net: a :class:`Denoiser` trained with condition dropout.
        x: (B, T, D) state; t: (B,) time.
        cond: the condition; ``None`` (unconditional model) calls ``net`` once, unguided.
        scale: guidance scale ``s``; 1 = plain conditional (one pass, batch B), 0 = plain
            unconditional (one pass), otherwise one pass on a batch of 2B.

    Returns:
        (B, T, D).
    """
    scale = float(scale)
    if cond is None:
        return net(x, t, None)
    b = x.shape[0]
    drop_c = _drop_or_false(cond, b, x.device)
    if scale == 1.0:
        return net(x, t, cond.with_drop(drop_c))
    drop_u = torch.ones(b, dtype=torch.bool, device=x.device)
    if scale == 0.0:
        return net(x, t, cond.with_drop(drop_u))
    both = cond.with_drop(drop_c).concat(cond.with_drop(drop_u))
    out = net(torch.cat([x, x], dim=0), torch.cat([t, t], dim=0), both)
    out_c, out_u = out[:b], out[b:]
    return out_u + scale * (out_c - out_u)


class GuidedDenoiser:
    """A :class:`Denoiser` view of ``net`` that applies :func:`cfg_denoise` with a fixed scale."""

    def __init__(self, net: Denoiser, scale: float = DEFAULT_GUIDANCE_SCALE) -> None:
        self.net = net
        self.scale = float(scale)

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: Condition | None) -> torch.Tensor:
        return cfg_denoise(self.net, x, t, cond, self.scale)


def drop_mask(
    batch: int,
    p: float = DEFAULT_COND_DROP_PROB,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """(B,) bool, each entry independently True with probability ``p``."""
    if not 0.0 <= p <= 1.0:
        raise GenerativeConfigError(f"condition drop probability must be in [0, 1], got {p}")
    gen_device = generator.device if generator is not None else device
    mask = torch.rand(batch, generator=generator, device=gen_device) < p
    return mask.to(device) if device is not None else mask


def condition_dropout(
    cond: Condition,
    p: float = DEFAULT_COND_DROP_PROB,
    generator: torch.Generator | None = None,
) -> Condition:
    """Training-time condition dropout for CFG: sets ``drop`` True with probability ``p``.

    Samples whose ``drop`` is already True stay dropped. The other fields are kept: the backbone
    is responsible for ignoring them where ``drop`` is True.
    """
    b = cond.batch_size()
    if b is None:
        raise GenerativeConfigError(
            "condition_dropout needs a Condition with at least one field set"
        )
    device = next(
        v.device
        for v in (
            cond.text_tokens,
            cond.text_pooled,
            cond.object_code,
            cond.extra,
            cond.frame_mask,
            cond.text_mask,
            cond.drop,
        )
        if v is not None
    )
    mask = drop_mask(b, p, generator, device)
    if cond.drop is not None:
        mask = mask | cond.drop.to(device=device, dtype=torch.bool)
    return replace(cond, drop=mask)
