"""Noise schedules of discrete Gaussian diffusion.

Indexing convention (used everywhere in ``hoisynth.generative``): a diffusion with ``T`` steps has
zero-based step indices ``t_int in {0, ..., T-1}``; index ``i`` is the paper's step ``t = i + 1``
(DiffH2O Sec. 3 uses ``t in [1, T]``), so ``alpha_bar[i] = prod_{j<=i} (1 - beta[j])`` and index
``T-1`` is (almost) pure noise. The network sees the float time ``(i + 1) / T`` in (0, 1], which is
1 at pure noise (see :mod:`hoisynth.models.conditioning`).

All schedule arrays are float64: with a cosine schedule ``alpha_bar`` spans ten orders of
magnitude and float32 would lose the low end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from hoisynth.errors import GenerativeConfigError

SCHEDULES = ("cosine", "linear")
COSINE_OFFSET = 0.008  # s in Nichol & Dhariwal (2021), eq. 17: keeps beta_1 from being too small
MAX_BETA = 0.999  # Nichol & Dhariwal clip betas at 0.999 to avoid the singularity at t = T


def cosine_alpha_bar(u: torch.Tensor | float, s: float = COSINE_OFFSET) -> torch.Tensor:
    """Unclipped cosine ``alpha_bar`` of Nichol & Dhariwal (2021), eq. 17.

    ``alpha_bar(u) = f(u) / f(0)`` with ``f(u) = cos(((u + s) / (1 + s)) * pi / 2) ** 2``.

    Args:
        u: continuous time ``t / T`` in [0, 1] (any shape; float or tensor).
        s: small offset ``s`` (0.008 in the paper).

    Returns:
        float64 tensor of the same shape as ``u``.
    """
    u = torch.as_tensor(u, dtype=torch.float64)
    f = torch.cos((u + s) / (1.0 + s) * (math.pi / 2.0)) ** 2
    f0 = math.cos(s / (1.0 + s) * math.pi / 2.0) ** 2
    return f / f0


def make_betas(name: str, num_steps: int, max_beta: float = MAX_BETA) -> torch.Tensor:
    """Betas ``beta_1 .. beta_T`` of a named schedule.

    - ``"cosine"`` (Nichol & Dhariwal 2021, eq. 17 and the clipping of Sec. 3.2):
      ``beta_t = min(1 - alpha_bar(t/T) / alpha_bar((t-1)/T), max_beta)``.
    - ``"linear"`` (Ho et al. 2020): linear from 1e-4 to 0.02 for ``T = 1000``, rescaled by
      ``1000 / T`` so that other ``T`` end at a similar ``alpha_bar`` (a common convention;
      the rescaled end value is clipped at ``max_beta``).

    Args:
        name: ``"cosine"`` or ``"linear"``.
        num_steps: ``T`` (>= 2).
        max_beta: upper clip of each beta (cosine only).

    Returns:
        (T,) float64 tensor.
    """
    if num_steps < 2:
        raise GenerativeConfigError(
            f"num_train_steps must be >= 2, got {num_steps}; use e.g. 400 (DiffH2O)"
        )
    if name == "cosine":
        grid = torch.arange(num_steps + 1, dtype=torch.float64) / num_steps
        ab = cosine_alpha_bar(grid)
        betas = 1.0 - ab[1:] / ab[:-1]
        return betas.clamp(max=max_beta)
    if name == "linear":
        scale = 1000.0 / num_steps
        return torch.linspace(
            scale * 1e-4, min(scale * 0.02, max_beta), num_steps, dtype=torch.float64
        )
    raise GenerativeConfigError(f"unknown noise schedule {name!r}; use one of {SCHEDULES}")


@dataclass(frozen=True)
class NoiseSchedule:
    """Precomputed quantities of a beta schedule (all (T,) float64, zero-based index).

    Attributes:
        betas: ``beta_t``.
        alphas: ``alpha_t = 1 - beta_t``.
        alpha_bar: ``prod_{s<=t} alpha_s``.
        alpha_bar_prev: ``alpha_bar`` of the previous step, 1 before the first step.
        posterior_variance: ``beta_tilde_t = (1 - alpha_bar_prev) / (1 - alpha_bar) * beta_t``
            (Ho et al. 2020 eq. 7; DiffH2O Tab. 6 "fixed small"); 0 at the first step.
        posterior_log_variance_clipped: ``log beta_tilde`` with the first (zero) entry replaced
            by the second so that it stays finite.
        posterior_mean_coef_x0: ``sqrt(alpha_bar_prev) * beta_t / (1 - alpha_bar)`` (eq. 7).
        posterior_mean_coef_xt: ``sqrt(alpha_t) * (1 - alpha_bar_prev) / (1 - alpha_bar)``.
    """

    betas: torch.Tensor
    alphas: torch.Tensor
    alpha_bar: torch.Tensor
    alpha_bar_prev: torch.Tensor
    posterior_variance: torch.Tensor
    posterior_log_variance_clipped: torch.Tensor
    posterior_mean_coef_x0: torch.Tensor
    posterior_mean_coef_xt: torch.Tensor

    @property
    def num_steps(self) -> int:
        return int(self.betas.shape[0])

    @classmethod
    def from_betas(cls, betas: torch.Tensor) -> NoiseSchedule:
        """Build every derived array from (T,) betas in (0, 1)."""
        betas = torch.as_tensor(betas, dtype=torch.float64)
        if betas.dim() != 1 or not bool(((betas > 0) & (betas < 1)).all()):
            raise GenerativeConfigError("betas must be a 1-D tensor with values in (0, 1)")
        alphas = 1.0 - betas
        alpha_bar = torch.cumprod(alphas, dim=0)
        alpha_bar_prev = torch.cat([torch.ones(1, dtype=torch.float64), alpha_bar[:-1]])
        post_var = (1.0 - alpha_bar_prev) / (1.0 - alpha_bar) * betas
        log_var = torch.log(torch.cat([post_var[1:2], post_var[1:]]))
        return cls(
            betas=betas,
            alphas=alphas,
            alpha_bar=alpha_bar,
            alpha_bar_prev=alpha_bar_prev,
            posterior_variance=post_var,
            posterior_log_variance_clipped=log_var,
            posterior_mean_coef_x0=alpha_bar_prev.sqrt() * betas / (1.0 - alpha_bar),
            posterior_mean_coef_xt=alphas.sqrt() * (1.0 - alpha_bar_prev) / (1.0 - alpha_bar),
        )

    @classmethod
    def named(cls, name: str, num_steps: int) -> NoiseSchedule:
        """Named schedule (``"cosine"`` / ``"linear"``) with ``num_steps`` steps, see make_betas."""
        return cls.from_betas(make_betas(name, num_steps))
