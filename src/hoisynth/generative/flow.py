"""Conditional flow matching on the optimal-transport path, independent of any network.

Follows FlowHOI (Zeng et al.) Sec. III and IV-C. Convention (FlowHOI eq. 2): flow time ``tau``
runs from **noise at tau = 0** to **data at tau = 1**,

    x_tau = (1 - (1 - sigma_min) tau) x_0 + tau x_1,   x_0 ~ N(0, I),  x_1 ~ data.

Write ``a(tau) = 1 - (1 - sigma_min) tau``. The conditional target velocity is the path derivative
``u = d x_tau / d tau = x_1 - (1 - sigma_min) x_0``. Eliminating ``x_0 = (x_tau - tau x_1) / a``:

    u = x_1 - (1 - sigma_min)(x_tau - tau x_1) / a
      = (x_1 (a + (1 - sigma_min) tau) - (1 - sigma_min) x_tau) / a
      = (x_1 - (1 - sigma_min) x_tau) / a                     (FlowHOI eqs. 3 and 19),

because ``a + (1 - sigma_min) tau = 1``. The inverse needs no division:
``x_1 = a v + (1 - sigma_min) x_tau``. Near ``tau = 1`` the denominator falls to ``sigma_min``,
so an x-prediction's error is amplified by ``1 / a``; we divide by ``max(a, eps_guard)`` instead.

The network is called as ``net(x_tau, tau, cond)`` and outputs either the clean sample ``x_1``
(``prediction="x"``, FlowHOI eq. 18) or the velocity (``prediction="v"``, eq. 4).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.generative._common import TrainingLoss, TrainOutput, frame_mask_of, masked_mse, randn
from hoisynth.models.conditioning import Condition, Denoiser

FLOW_PREDICTIONS = ("x", "v")
TIME_SAMPLINGS = ("logit_normal", "uniform")


@dataclass
class FlowConfig:
    """Settings of a flow-matching process.

    FlowHOI states the OT path with a small ``sigma_min > 0`` (eq. 2), x-prediction (eq. 18), an
    x-space loss, logit-normal time sampling (supp. Sec. A) and 50 Euler steps, but gives no
    numbers for ``sigma_min``, the logit-normal parameters or a division guard; the defaults
    below are ours and say why.

    Attributes:
        prediction: network output, ``"x"`` (clean sample, FlowHOI) or ``"v"`` (velocity).
        loss_target: space of the MSE, ``"x"`` (FlowHOI eq. 18/25) or ``"v"`` (eq. 4); ``None``
            means "same as ``prediction``".
        sigma_min: residual noise width at ``tau = 1``; 1e-4 is small enough to be invisible in
            motion features while keeping the path invertible.
        time_sampling: ``"logit_normal"`` (``tau = sigmoid(m + s n)``, ``n ~ N(0, 1)``;
            Esser et al. 2024) or ``"uniform"`` (eq. 2).
        logit_mean, logit_std: ``m`` and ``s``; (0, 1) is the setting Esser et al. recommend.
        detail_share, detail_min: the share of training times drawn uniformly from
            ``[detail_min, 1)`` instead (0 = none, the default and FlowHOI's setting). Why: the
            last sampling steps return the network's clean estimate at ``tau`` >= 0.85, a regime
            logit-normal(0, 1) visits in ~8 % of the steps; measured on the shipped model
            (``hoisynth bench denoising``), its estimate there is 2-10x worse than the input
            itself and erases fast motion (a shake's oscillations) even when the input is
            the ground truth with 5 % noise.
        eps_guard: floor of ``a(tau)`` in x -> v conversions. 0.01 is below ``a`` at every
            evaluation point of a uniform Euler grid with up to 100 steps (last evaluation at
            ``tau = 1 - 1/K``), so default sampling is exact, while a v-space loss or a shifted grid
            cannot blow up by more than 100x.
    """

    prediction: Literal["x", "v"] = "x"
    loss_target: Literal["x", "v"] | None = None
    sigma_min: float = 1e-4
    time_sampling: Literal["logit_normal", "uniform"] = "logit_normal"
    logit_mean: float = 0.0
    logit_std: float = 1.0
    eps_guard: float = 1e-2
    detail_share: float = 0.0
    detail_min: float = 0.8

    def __post_init__(self) -> None:
        if self.prediction not in FLOW_PREDICTIONS:
            raise GenerativeConfigError(
                f"unknown flow prediction {self.prediction!r}; use one of {FLOW_PREDICTIONS}"
            )
        if self.loss_target is not None and self.loss_target not in FLOW_PREDICTIONS:
            raise GenerativeConfigError(
                f"unknown flow loss_target {self.loss_target!r}; use 'x', 'v' or None"
            )
        if self.time_sampling not in TIME_SAMPLINGS:
            raise GenerativeConfigError(
                f"unknown time sampling {self.time_sampling!r}; use one of {TIME_SAMPLINGS}"
            )
        if not 0.0 <= self.sigma_min < 1.0:
            raise GenerativeConfigError(f"sigma_min must be in [0, 1), got {self.sigma_min}")
        if not self.eps_guard > 0.0:
            raise GenerativeConfigError(f"eps_guard must be > 0, got {self.eps_guard}")
        if not self.logit_std > 0.0:
            raise GenerativeConfigError(f"logit_std must be > 0, got {self.logit_std}")
        if not 0.0 <= self.detail_share <= 1.0:
            raise GenerativeConfigError(f"detail_share must be in [0, 1], got {self.detail_share}")
        if not 0.0 < self.detail_min < 1.0:
            raise GenerativeConfigError(f"detail_min must be in (0, 1), got {self.detail_min}")


def _bc(tau: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
    """tau as float (0-d) or (B,) -> broadcastable (B, 1, ..., 1) in ``like``'s dtype."""
    tau = torch.as_tensor(tau, dtype=like.dtype, device=like.device)
    if tau.dim() == 0:
        return tau
    return tau.view(-1, *([1] * (like.dim() - 1)))


class FlowMatching(TrainingLoss):
    """OT probability path, target velocity, conversions, time sampling and training loss.

    Args:
        config: :class:`FlowConfig`.
    """

    name = "flow"

    def __init__(self, config: FlowConfig | None = None) -> None:
        self.config = config or FlowConfig()

    @property
    def loss_target(self) -> str:
        return self.config.loss_target or self.config.prediction

    # ------------------------------------------------------------------ path
    def noise_coef(self, tau: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor:
        """``a(tau) = 1 - (1 - sigma_min) tau``, broadcastable to ``like``."""
        return 1.0 - (1.0 - self.config.sigma_min) * _bc(tau, like)

    def path(self, x_noise: torch.Tensor, x_data: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """FlowHOI eq. 2: ``x_tau = a(tau) x_0 + tau x_1``; ``tau`` (B,) or float."""
        return self.noise_coef(tau, x_data) * x_noise + _bc(tau, x_data) * x_data

    def target_velocity(self, x_noise: torch.Tensor, x_data: torch.Tensor) -> torch.Tensor:
        """``u = x_1 - (1 - sigma_min) x_0`` (= eq. 3 evaluated on the path)."""
        return x_data - (1.0 - self.config.sigma_min) * x_noise

    # ------------------------------------------------------------------ conversions
    def velocity_from_x(
        self, x_hat: torch.Tensor, x_tau: torch.Tensor, tau: torch.Tensor | float
    ) -> torch.Tensor:
        """FlowHOI eq. 19 with the guard: ``(x_hat - (1 - s) x_tau) / max(a(tau), eps_guard)``."""
        a = self.noise_coef(tau, x_tau).clamp(min=self.config.eps_guard)
        return (x_hat - (1.0 - self.config.sigma_min) * x_tau) / a

    def x_from_velocity(
        self, v: torch.Tensor, x_tau: torch.Tensor, tau: torch.Tensor | float
    ) -> torch.Tensor:
        """Inverse of eq. 19: ``x_1 = a(tau) v + (1 - sigma_min) x_tau``."""
        return self.noise_coef(tau, x_tau) * v + (1.0 - self.config.sigma_min) * x_tau

    def split_prediction(
        self, out: torch.Tensor, x_tau: torch.Tensor, tau: torch.Tensor | float
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Network output -> ``(x1_hat, v_hat)`` according to ``config.prediction``."""
        if self.config.prediction == "x":
            return out, self.velocity_from_x(out, x_tau, tau)
        return self.x_from_velocity(out, x_tau, tau), out

    # ------------------------------------------------------------------ training
    def sample_time(
        self,
        batch: int,
        generator: torch.Generator | None = None,
        device: torch.device | None = None,
    ) -> torch.Tensor:
        """(B,) training times in (0, 1): logit-normal ``sigmoid(m + s n)`` or uniform, a
        ``detail_share`` of them uniform in ``[detail_min, 1)``."""
        gen_device = generator.device if generator is not None else device
        if self.config.time_sampling == "uniform":
            tau = torch.rand(batch, generator=generator, device=gen_device)
        else:
            n = torch.randn(batch, generator=generator, device=gen_device)
            tau = torch.sigmoid(self.config.logit_mean + self.config.logit_std * n)
        if self.config.detail_share > 0.0:  # no extra draws otherwise: old runs stay exact
            pick = torch.rand(batch, generator=generator, device=gen_device)
            low = self.config.detail_min
            u = torch.rand(batch, generator=generator, device=gen_device)
            detail = low + (1.0 - low) * u
            tau = torch.where(pick < self.config.detail_share, detail, tau)
        return tau.to(device) if device is not None else tau

    def training_step(
        self,
        net: Denoiser,
        x1: torch.Tensor,
        cond: Condition | None,
        frame_mask: torch.Tensor | None = None,
        *,
        feature_weights: torch.Tensor | None = None,
        known_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        tau: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> TrainOutput:
        """Flow-matching loss, FlowHOI eq. 18 (x-space) / eq. 4 (v-space) / eq. 25 (masked).

        ``x_tau`` is built from eq. 2. With ``known_mask`` (eq. 25) the known frames of the
        network input are replaced by the clean data, ``x_bar = M x_tau + (1 - M) x_1`` with
        ``M = ~known_mask``, and the loss only counts unknown real frames.

        Args:
            net: any :class:`Denoiser`.
            x1: (B, T, D) clean motions.
            cond: condition (apply :func:`.guidance.condition_dropout` first for CFG training).
            frame_mask: (B, T) bool, True on real frames; defaults to ``cond.frame_mask``.
            feature_weights: (D,) per-feature loss weights.
            known_mask: (B, T) bool, True on frames given as clean context (e.g. grasp prefix).
            generator: RNG for tau and noise.
            tau, noise: fix the times (B,) / noise (B, T, D).

        Returns:
            :class:`TrainOutput` (loss, logs, clean prediction ``x1_hat``, ``x_bar``, tau).
        """
        if x1.dim() != 3:
            raise GenerativeConfigError(f"x1 must be (B, T, D), got shape {tuple(x1.shape)}")
        b = x1.shape[0]
        if tau is None:
            tau = self.sample_time(b, generator, x1.device)
        tau = tau.to(device=x1.device, dtype=x1.dtype)
        if noise is None:
            noise = randn(x1.shape, x1, generator)
        x_tau = self.path(noise, x1, tau)
        mask = frame_mask_of(frame_mask, cond, x1)
        if known_mask is not None:
            known = known_mask.to(device=x1.device, dtype=torch.bool)
            if known.shape != x1.shape[:2]:
                raise GenerativeConfigError(
                    f"known_mask must be (B, T) = {tuple(x1.shape[:2])}, got {tuple(known.shape)}"
                )
            x_tau = torch.where(known.unsqueeze(-1), x1, x_tau)
            unknown = ~known
            mask = unknown if mask is None else (mask.to(torch.bool) & unknown)
        out = net(x_tau, tau, cond)
        if self.loss_target == self.config.prediction:
            pred = out
        elif self.loss_target == "x":  # v-prediction scored in x-space
            pred = self.x_from_velocity(out, x_tau, tau)
        else:  # x-prediction scored in v-space (guarded division)
            pred = self.velocity_from_x(out, x_tau, tau)
        target = x1 if self.loss_target == "x" else self.target_velocity(noise, x1)
        loss, logs = masked_mse(pred, target, mask, feature_weights)
        x1_hat, _ = self.split_prediction(out, x_tau, tau)
        return TrainOutput(loss, logs, x1_hat, x_tau, tau)

    # ------------------------------------------------------------------ sampling grid
    def time_grid(self, steps: int, shift: float = 1.0) -> list[float]:
        """Integration grid ``0 = tau_0 < ... < tau_K = 1`` (FlowHOI eq. 5: ``tau_k = k / K``).

        ``shift != 1`` warps the uniform grid in the noise level ``n = 1 - tau`` with the timestep
        shift of Esser et al. 2024: ``n' = shift n / (1 + (shift - 1) n)``; ``shift > 1`` puts more
        steps near the noise end, ``shift < 1`` near the data end.
        """
        if int(steps) < 1:
            raise GenerativeConfigError(f"flow steps must be >= 1, got {steps}")
        if not shift > 0:
            raise GenerativeConfigError(f"time shift must be > 0, got {shift}")
        k = int(steps)
        grid = []
        for i in range(k + 1):
            n = 1.0 - i / k
            n = shift * n / (1.0 + (shift - 1.0) * n)
            grid.append(1.0 - n)
        grid[0], grid[-1] = 0.0, 1.0
        return grid
