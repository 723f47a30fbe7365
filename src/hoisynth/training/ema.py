"""Exponential moving average of model weights (the weights used for sampling).

After each optimizer update ``shadow <- d * shadow + (1 - d) * param`` with ``d = decay``
(DiffH2O Tab. 6: 0.9999). With ``warmup=True`` the decay of the ``n``-th update (1-based) is
``min(decay, (1 + n) / (10 + n))`` so that short runs are not dominated by the initial weights.
Floating-point buffers are tracked the same way; other buffers are copied.
"""

from __future__ import annotations

import torch
from torch import nn

from hoisynth.errors import TrainingConfigError


class EMA:
    """Shadow copy of a module's parameters and buffers (float32 where floating).

    Args:
        model: the module whose weights are averaged (not a DDP wrapper).
        decay: ``d`` in [0, 1).
        warmup: ramp the decay up as ``(1 + n) / (10 + n)``.
    """

    def __init__(self, model: nn.Module, decay: float = 0.9999, warmup: bool = False) -> None:
        if not 0.0 <= decay < 1.0:
            raise TrainingConfigError(f"ema_decay must be in [0, 1), got {decay}")
        self.decay = float(decay)
        self.warmup = bool(warmup)
        self.num_updates = 0
        self.shadow: dict[str, torch.Tensor] = {
            k: (v.detach().float().clone() if v.is_floating_point() else v.detach().clone())
            for k, v in model.state_dict().items()
        }

    def decay_at(self, n: int) -> float:
        """Decay used by the ``n``-th update (1-based)."""
        if self.warmup:
            return min(self.decay, (1.0 + n) / (10.0 + n))
        return self.decay

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """One EMA step towards ``model``'s current weights."""
        self.num_updates += 1
        d = self.decay_at(self.num_updates)
        for name, value in model.state_dict().items():
            shadow = self.shadow[name]
            if value.is_floating_point():
                shadow.lerp_(value.detach().to(shadow.dtype), 1.0 - d)
            else:
                shadow.copy_(value)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Tensors to save (the shadow weights; ``num_updates`` goes in the trainer state)."""
        return dict(self.shadow)

    def load_state_dict(self, state: dict[str, torch.Tensor], num_updates: int) -> None:
        missing = sorted(set(self.shadow) - set(state))
        if missing:
            raise TrainingConfigError(f"EMA state lacks {', '.join(missing[:5])}")
        for k in self.shadow:
            self.shadow[k].copy_(state[k])
        self.num_updates = int(num_updates)

    @torch.no_grad()
    def copy_to(self, model: nn.Module) -> None:
        """Load the shadow weights into ``model`` (cast to its dtypes)."""
        current = model.state_dict()
        model.load_state_dict({k: v.to(current[k].dtype) for k, v in self.shadow.items()})
