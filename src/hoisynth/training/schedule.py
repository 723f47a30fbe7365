"""Learning-rate schedule: linear warm-up, then cosine, linear or no decay.

The rate is a pure function of the optimizer step, so a resumed run needs no scheduler state:
``lr(s)`` for the ``s``-th update (0-based) is

- warm-up (``s < W``): ``base * (s + 1) / W``;
- after: ``base * (r + (1 - r) * f(p))`` with progress ``p = (s - W) / max(1, S - W)`` clamped to
  [0, 1], floor ratio ``r = min_lr_ratio`` and ``f(p) = (1 + cos(pi p)) / 2`` (cosine),
  ``1 - p`` (linear) or ``1`` (constant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hoisynth.errors import TrainingConfigError

DECAYS = ("cosine", "linear", "constant")


@dataclass(frozen=True)
class LRSchedule:
    """Warm-up + decay schedule.

    Attributes:
        base_lr: peak learning rate.
        warmup_steps: W, number of linear warm-up updates (0 = none).
        total_steps: S, the step at which the decay reaches its floor.
        decay: ``"cosine"``, ``"linear"`` or ``"constant"``.
        min_lr_ratio: floor as a fraction of ``base_lr``.
    """

    base_lr: float
    warmup_steps: int
    total_steps: int
    decay: str = "cosine"
    min_lr_ratio: float = 0.0

    def __post_init__(self) -> None:
        if self.decay not in DECAYS:
            raise TrainingConfigError(f"unknown lr_decay {self.decay!r}; use one of {DECAYS}")
        if self.warmup_steps < 0 or self.total_steps < 1:
            raise TrainingConfigError(
                f"warmup_steps must be >= 0 and max_steps >= 1, got {self.warmup_steps}, "
                f"{self.total_steps}"
            )
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise TrainingConfigError(f"min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")

    def factor(self, step: int) -> float:
        """Multiplier of ``base_lr`` for the ``step``-th update (0-based)."""
        w = self.warmup_steps
        if step < w:
            return (step + 1) / w
        p = min(1.0, max(0.0, (step - w) / max(1, self.total_steps - w)))
        if self.decay == "cosine":
            f = 0.5 * (1.0 + math.cos(math.pi * p))
        elif self.decay == "linear":
            f = 1.0 - p
        else:
            f = 1.0
        r = self.min_lr_ratio
        return r + (1.0 - r) * f

    def __call__(self, step: int) -> float:
        """Learning rate of the ``step``-th update."""
        return self.base_lr * self.factor(step)
