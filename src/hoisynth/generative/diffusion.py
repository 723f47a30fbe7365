"""Discrete Gaussian diffusion (DDPM / DDIM), independent of any network.

Follows DiffH2O (Christen et al. 2024) Sec. 3 and Tab. 6: ``T = 400`` training steps, cosine beta
schedule (Nichol & Dhariwal 2021), fixed-small posterior variance
``beta_tilde_t = (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t) * beta_t``, an epsilon-predicting
grasping model (eq. 3) and an x0-predicting interaction model (eq. 4).

Conventions: ``t_int`` is the zero-based step index (see :mod:`.schedules`); the forward process is
``x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps`` and the network is called as
``net(x_t, (t_int + 1) / T, cond)``. Sampling loops live in :mod:`.sampling`; this module gives the
per-step updates they use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.generative._common import TrainingLoss, TrainOutput, frame_mask_of, masked_mse, randn
from hoisynth.generative.schedules import SCHEDULES, NoiseSchedule
from hoisynth.models.conditioning import Condition, Denoiser

PREDICTIONS = ("epsilon", "x0")
VARIANCES = ("fixed_small", "fixed_large")
SPACINGS = ("trailing", "linspace", "leading")
DIFFUSION_SAMPLERS = ("ddpm", "ddim")


@dataclass
class DiffusionConfig:
    """Settings of a Gaussian diffusion process.

    Attributes:
        num_train_steps: ``T``; DiffH2O Tab. 6 trains with 400.
        prediction: what the network outputs: ``"epsilon"`` (DiffH2O grasping, eq. 3) or ``"x0"``
            (DiffH2O interaction, eq. 4). The loss is the MSE on that quantity.
        schedule: ``"cosine"`` (DiffH2O) or ``"linear"``.
        variance: reverse-process variance: ``"fixed_small"`` = ``beta_tilde_t`` (DiffH2O) or
            ``"fixed_large"`` = ``beta_t`` (Ho et al. 2020).
        clip_x0: while sampling, clamp the clean estimate to ``[-clip_x0, clip_x0]`` (None: no
            clamp). With the cosine schedule the first reverse steps divide the noise estimate by
            ``sqrt(alpha_bar) ~ 0.03``, so an epsilon model's small errors become huge ``x0``
            estimates; on normalised features a clamp of a few standard deviations removes that
            (Ho et al. clip images to [-1, 1] for the same reason).
    """

    num_train_steps: int = 400
    prediction: Literal["epsilon", "x0"] = "epsilon"
    schedule: Literal["cosine", "linear"] = "cosine"
    variance: Literal["fixed_small", "fixed_large"] = "fixed_small"
    clip_x0: float | None = None

    def __post_init__(self) -> None:
        if self.prediction not in PREDICTIONS:
            raise GenerativeConfigError(
                f"unknown diffusion prediction {self.prediction!r}; use one of {PREDICTIONS}"
            )
        if self.schedule not in SCHEDULES:
            raise GenerativeConfigError(
                f"unknown noise schedule {self.schedule!r}; use one of {SCHEDULES}"
            )
        if self.variance not in VARIANCES:
            raise GenerativeConfigError(
                f"unknown diffusion variance {self.variance!r}; use one of {VARIANCES}"
            )
        if int(self.num_train_steps) < 2:
            raise GenerativeConfigError(
                f"num_train_steps must be >= 2, got {self.num_train_steps}; DiffH2O uses 400"
            )


@dataclass(frozen=True)
class DiffusionStep:
    """One reverse step ``x_{t_int} -> x_{t_int_prev}`` of a (possibly respaced) sampler.

    Attributes:
        index: position of this step in the sampling loop (0 = noisiest).
        t_int: zero-based training step of the current state.
        t_int_prev: training step reached after the update (-1 = clean data).
        alpha_bar: ``alpha_bar`` at ``t_int``.
        alpha_bar_prev: ``alpha_bar`` at ``t_int_prev`` (1 at -1).
        beta: effective beta of the (respaced) step ``1 - alpha_bar / alpha_bar_prev``.
        net_time: float time passed to the network, ``(t_int + 1) / T``.
    """

    index: int
    t_int: int
    t_int_prev: int
    alpha_bar: float
    alpha_bar_prev: float
    beta: float
    net_time: float

    @property
    def is_last(self) -> bool:
        return self.t_int_prev < 0


def respaced_timesteps(num_train_steps: int, steps: int, spacing: str = "trailing") -> list[int]:
    """Descending zero-based training steps visited by a sampler with ``steps`` steps.

    - ``"trailing"`` (default; Lin et al. 2024, "Common diffusion noise schedules and sample steps
      are flawed", Tab. 2): ``t_k = round(k * T / steps) - 1`` for ``k = steps, ..., 1``. Always
      starts at the noisiest step ``T - 1`` and spaces steps evenly down to ``T / steps - 1``.
    - ``"linspace"``: ``round(linspace(T - 1, 0, steps))``; starts at ``T - 1`` and ends at ``0``.
    - ``"leading"`` (Song et al. 2021's DDIM grid): ``t_k = k * (T // steps)`` for
      ``k = steps - 1, ..., 0``; ends at ``0`` and starts below ``T - 1``, which keeps an
      epsilon-predicting model away from the last cosine step, where
      ``x0 = (x - sqrt(1 - ab) eps) / sqrt(ab)`` multiplies eps errors by
      ``1 / sqrt(ab_T)`` (~4e4 for T = 400).

    With ``steps == T`` both give every step ``T-1, ..., 0``.

    Returns:
        list of ``steps`` distinct ints, strictly decreasing.
    """
    if not 1 <= steps <= num_train_steps:
        raise GenerativeConfigError(
            f"sampling steps must be in [1, {num_train_steps}], got {steps}; "
            "pass fewer steps or train with more"
        )
    if spacing == "trailing":
        ks = torch.arange(steps, 0, -1, dtype=torch.float64)
        ts = torch.round(ks * num_train_steps / steps).long() - 1
    elif spacing == "leading":
        ts = torch.arange(steps - 1, -1, -1) * (num_train_steps // steps)
    elif spacing == "linspace":
        ts = torch.round(torch.linspace(num_train_steps - 1, 0, steps, dtype=torch.float64)).long()
    else:
        raise GenerativeConfigError(f"unknown timestep spacing {spacing!r}; use one of {SPACINGS}")
    return [int(v) for v in ts]


def _coef(values: torch.Tensor, t_int: torch.Tensor | int, like: torch.Tensor) -> torch.Tensor:
    """Gather float64 ``values`` at ``t_int`` ((B,) or int) as (B, 1, ..., 1) in x's dtype."""
    if isinstance(t_int, int):
        return values[t_int].to(device=like.device, dtype=like.dtype)
    out = values.to(t_int.device)[t_int.long()].to(like.dtype)
    return out.view(-1, *([1] * (like.dim() - 1)))


class GaussianDiffusion(TrainingLoss):
    """Forward noising, training loss, conversions and per-step reverse updates.

    Args:
        config: :class:`DiffusionConfig`.
    """

    name = "diffusion"

    def __init__(self, config: DiffusionConfig | None = None) -> None:
        self.config = config or DiffusionConfig()
        self.schedule = NoiseSchedule.named(self.config.schedule, int(self.config.num_train_steps))

    @property
    def num_steps(self) -> int:
        return self.schedule.num_steps

    # ------------------------------------------------------------------ forward process
    def net_time(self, t_int: torch.Tensor) -> torch.Tensor:
        """(B,) long step indices -> (B,) float network time ``(t_int + 1) / T`` (1 = noise)."""
        return (t_int.to(torch.float32) + 1.0) / self.num_steps

    def sample_timesteps(
        self,
        batch: int,
        generator: torch.Generator | None = None,
        device: torch.device | None = None,
    ) -> torch.Tensor:
        """Uniform training steps, (B,) long in [0, T-1] (DiffH2O eq. 1: ``t ~ U``)."""
        gen_device = generator.device if generator is not None else device
        t = torch.randint(0, self.num_steps, (batch,), generator=generator, device=gen_device)
        return t.to(device) if device is not None else t

    def q_sample(self, x0: torch.Tensor, t_int: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps`` (Ho et al. 2020, eq. 4).

        Args:
            x0: (B, ...) clean data.
            t_int: (B,) long zero-based steps.
            noise: like ``x0``, standard normal.
        """
        ab = _coef(self.schedule.alpha_bar, t_int, x0)
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    # ------------------------------------------------------------------ conversions
    def x0_from_eps(
        self, x_t: torch.Tensor, t_int: torch.Tensor | int, eps: torch.Tensor
    ) -> torch.Tensor:
        """``x_0 = (x_t - sqrt(1 - alpha_bar) eps) / sqrt(alpha_bar)``."""
        ab = _coef(self.schedule.alpha_bar, t_int, x_t)
        return (x_t - (1.0 - ab).sqrt() * eps) / ab.sqrt()

    def eps_from_x0(
        self, x_t: torch.Tensor, t_int: torch.Tensor | int, x0: torch.Tensor
    ) -> torch.Tensor:
        """``eps = (x_t - sqrt(alpha_bar) x_0) / sqrt(1 - alpha_bar)``."""
        ab = _coef(self.schedule.alpha_bar, t_int, x_t)
        return (x_t - ab.sqrt() * x0) / (1.0 - ab).sqrt()

    def split_prediction(
        self, out: torch.Tensor, x_t: torch.Tensor, t_int: torch.Tensor | int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Network output -> ``(x0_hat, eps_hat)`` according to ``config.prediction``."""
        if self.config.prediction == "epsilon":
            return self.x0_from_eps(x_t, t_int, out), out
        return out, self.eps_from_x0(x_t, t_int, out)

    def posterior_mean_variance(
        self, x0: torch.Tensor, x_t: torch.Tensor, t_int: torch.Tensor | int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean, variance and clipped log-variance of ``q(x_{t-1} | x_t, x_0)`` (Ho et al. eq. 7).

        ``mu = sqrt(ab_prev) beta / (1 - ab) x_0 + sqrt(alpha) (1 - ab_prev) / (1 - ab) x_t`` and
        ``var = beta_tilde``. Variance tensors are (B, 1, ..., 1) (or 0-d for an int step).
        """
        s = self.schedule
        mean = (
            _coef(s.posterior_mean_coef_x0, t_int, x_t) * x0
            + _coef(s.posterior_mean_coef_xt, t_int, x_t) * x_t
        )
        var = _coef(s.posterior_variance, t_int, x_t)
        log_var = _coef(s.posterior_log_variance_clipped, t_int, x_t)
        return mean, var, log_var

    # ------------------------------------------------------------------ training
    def training_step(
        self,
        net: Denoiser,
        x0: torch.Tensor,
        cond: Condition | None,
        frame_mask: torch.Tensor | None = None,
        *,
        feature_weights: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        t_int: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> TrainOutput:
        """Simple diffusion loss, DiffH2O eqs. 1, 3, 4 (MSE on eps or on x0).

        ``loss = sum_{b,f,d} m_{bf} w_d (pred - target)^2 / (D * sum_{b,f} m_{bf})`` where ``m`` is
        the frame mask (padding frames do not count) and ``w`` the optional per-feature weights.

        Args:
            net: any :class:`Denoiser`.
            x0: (B, T, D) clean motions.
            cond: condition for the batch (apply :func:`.guidance.condition_dropout` beforehand
                for classifier-free guidance training).
            frame_mask: (B, T) bool, True on real frames; defaults to ``cond.frame_mask``.
            feature_weights: (D,) non-negative weights per feature.
            generator: RNG for the step and noise draws.
            t_int, noise: fix the step indices (B,) / the noise (B, T, D) instead of drawing them.

        Returns:
            :class:`TrainOutput` (loss, logs, clean prediction ``x0_hat``, ``x_t``, time).
        """
        if x0.dim() != 3:
            raise GenerativeConfigError(f"x0 must be (B, T, D), got shape {tuple(x0.shape)}")
        b = x0.shape[0]
        if t_int is None:
            t_int = self.sample_timesteps(b, generator, x0.device)
        if noise is None:
            noise = randn(x0.shape, x0, generator)
        x_t = self.q_sample(x0, t_int, noise)
        t = self.net_time(t_int).to(x0.dtype)
        out = net(x_t, t, cond)
        target = noise if self.config.prediction == "epsilon" else x0
        loss, logs = masked_mse(out, target, frame_mask_of(frame_mask, cond, x0), feature_weights)
        x0_hat, _ = self.split_prediction(out, x_t, t_int)
        return TrainOutput(loss, logs, x0_hat, x_t, t)

    # ------------------------------------------------------------------ sampling steps
    def default_spacing(self) -> str:
        """``"leading"`` for epsilon models (see :func:`respaced_timesteps`), else trailing."""
        return "leading" if self.config.prediction == "epsilon" else "trailing"

    def sampling_steps(
        self, sampler: str = "ddpm", steps: int | None = None, spacing: str | None = None
    ) -> list[DiffusionStep]:
        """Plan of a DDPM / DDIM run: one :class:`DiffusionStep` per network evaluation.

        Args:
            sampler: ``"ddpm"`` (ancestral) or ``"ddim"``.
            steps: number of steps; default all ``T`` for DDPM and 50 for DDIM.
            spacing: how a subset is chosen, see :func:`respaced_timesteps`; default
                :meth:`default_spacing`. Irrelevant when all ``T`` steps are used.
        """
        if sampler not in DIFFUSION_SAMPLERS:
            raise GenerativeConfigError(
                f"unknown diffusion sampler {sampler!r}; use one of {DIFFUSION_SAMPLERS}"
            )
        if steps is None:
            steps = self.num_steps if sampler == "ddpm" else min(50, self.num_steps)
        ts = respaced_timesteps(self.num_steps, int(steps), spacing or self.default_spacing())
        ab = self.schedule.alpha_bar
        plan = []
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else -1
            a = float(ab[t])
            a_prev = float(ab[t_prev]) if t_prev >= 0 else 1.0
            plan.append(
                DiffusionStep(
                    index=i,
                    t_int=t,
                    t_int_prev=t_prev,
                    alpha_bar=a,
                    alpha_bar_prev=a_prev,
                    beta=1.0 - a / a_prev,
                    net_time=(t + 1) / self.num_steps,
                )
            )
        return plan

    def step_variance(self, step: DiffusionStep, sampler: str, eta: float = 0.0) -> float:
        """Variance of the noise added by one reverse step (0 on the last step).

        - DDPM: ``beta_tilde = (1 - ab_prev) / (1 - ab) * beta`` (fixed small) or ``beta``
          (fixed large), with ``beta`` the respaced step's effective beta.
        - DDIM (Song et al. 2021, eq. 16): ``sigma^2 = eta^2 (1 - ab_prev) / (1 - ab)
          (1 - ab / ab_prev)``; ``eta = 1`` gives DDPM's fixed-small variance.
        """
        if step.is_last:
            return 0.0
        small = (1.0 - step.alpha_bar_prev) / (1.0 - step.alpha_bar) * step.beta
        if sampler == "ddim":
            return float(eta) ** 2 * small
        return small if self.config.variance == "fixed_small" else step.beta

    def reverse_mean(
        self,
        x_t: torch.Tensor,
        x0_hat: torch.Tensor,
        step: DiffusionStep,
        sampler: str,
        eta: float = 0.0,
    ) -> torch.Tensor:
        """Deterministic part of ``x_{t_prev}`` given ``x_t`` and the clean estimate ``x0_hat``.

        - DDPM: the posterior mean ``mu_tilde(x_t, x0_hat)`` of the respaced step (Ho eq. 7).
        - DDIM (Song et al. eq. 12): ``sqrt(ab_prev) x0_hat + sqrt(1 - ab_prev - sigma^2) eps_hat``
          with ``eps_hat`` recomputed from ``(x_t, x0_hat)``, so an edited ``x0_hat`` (DiffH2O
          eq. 5 imputing) is honoured by both samplers.
        """
        a, a_prev, beta = step.alpha_bar, step.alpha_bar_prev, step.beta
        if sampler == "ddpm":
            c0 = a_prev**0.5 * beta / (1.0 - a)
            ct = (1.0 - beta) ** 0.5 * (1.0 - a_prev) / (1.0 - a)
            return c0 * x0_hat + ct * x_t
        eps = (x_t - a**0.5 * x0_hat) / (1.0 - a) ** 0.5
        var = self.step_variance(step, "ddim", eta)
        return a_prev**0.5 * x0_hat + max(1.0 - a_prev - var, 0.0) ** 0.5 * eps
