"""What a denoising network is conditioned on, and the call signature every backbone follows.

Generative processes (``hoisynth.generative``) never look inside a network: they call any
:class:`Denoiser` as ``net(x, t, cond)`` and interpret its output (noise, clean sample or
velocity) according to their own configuration. Backbones (``hoisynth.models``) never know which
process trains them.

Time convention: ``t`` is a float tensor of shape (B,) in [0, 1]. Diffusion passes
``step / num_steps`` (1 = pure noise); flow matching passes tau (0 = noise, 1 = data).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Protocol

import torch


@dataclass
class Condition:
    """Conditioning signals for a batch of B motions; every field is optional.

    Attributes:
        text_tokens: (B, L, Dt) token embeddings of the prompt.
        text_mask: (B, L) bool, True where a token is real (not padding).
        text_pooled: (B, Dt) pooled sentence embedding.
        object_code: (B, Do) object shape code (BPS distances).
        extra: (B, De) any further per-sample vector (e.g. grasp / transition state).
        frame_mask: (B, T) bool, True on real frames of a padded sequence.
        drop: (B,) bool, True where the condition is replaced by the learned "null" condition
            (classifier-free guidance: unconditional pass and training-time dropout).
    """

    text_tokens: torch.Tensor | None = None
    text_mask: torch.Tensor | None = None
    text_pooled: torch.Tensor | None = None
    object_code: torch.Tensor | None = None
    extra: torch.Tensor | None = None
    frame_mask: torch.Tensor | None = None
    drop: torch.Tensor | None = None

    def batch_size(self) -> int | None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                return int(value.shape[0])
        return None

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Condition:
        """Apply ``fn`` to every tensor field (e.g. ``lambda v: v.repeat(2, *[1]*(v.dim()-1))``)."""
        return replace(
            self,
            **{
                f.name: fn(getattr(self, f.name))
                for f in fields(self)
                if getattr(self, f.name) is not None
            },
        )

    def concat(self, other: Condition) -> Condition:
        """Stack two conditions along the batch dimension (fields must be set in both or neither)."""
        out = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if (a is None) != (b is None):
                raise ValueError(f"cannot concatenate conditions: field {f.name!r} set in only one")
            out[f.name] = None if a is None else torch.cat([a, b], dim=0)
        return Condition(**out)

    def with_drop(self, drop: torch.Tensor) -> Condition:
        return replace(self, drop=drop)


class Denoiser(Protocol):
    """Any network mapping a noisy motion to a prediction of the same shape."""

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: Condition | None) -> torch.Tensor:
        """x: (B, T, D) noisy sample; t: (B,) time in [0, 1]; returns (B, T, D)."""
        ...
