"""One sampling entry point for diffusion and flow matching, with a per-step callback API.

:func:`sample` runs DDPM / DDIM for a :class:`~.diffusion.GaussianDiffusion` and Euler / midpoint /
Heun for a :class:`~.flow.FlowMatching`, with optional classifier-free guidance, and calls a
``callback(state: StepState) -> StepUpdate | Tensor | None`` at fixed points of every step.

When the callback runs and what it may change (``state.phase``):

``"pre"``
    Before each network evaluation, with the state ``x`` the network is about to see (stage 0 is
    the state at the start of the step; stage 1 the intermediate state of a 2nd-order solver).
    May return ``StepUpdate(x=...)`` (or a bare tensor): the replacement is what the network sees
    and, at stage 0, also the base of the update (FlowHOI eq. 23 soft inpainting, eq. 24 hard
    clamp).
``"post"``
    After the (guided) network evaluation, with the same ``x`` and the clean estimate
    ``x_clean`` (diffusion: ``x0_hat``; flow: ``x1_hat``) plus process details in ``info``.
    May return ``StepUpdate(x_clean=...)`` (or a bare tensor), which replaces the estimate used
    for the update (diffusion: the posterior / DDIM mean is computed from it, DiffH2O eq. 5
    subsequence imputing; flow: the velocity is re-derived from it with FlowHOI eq. 19), and at
    stage 0 ``mean_shift``, added to the deterministic part of the next state (diffusion: the
    mean of ``p(x_{t-1} | x_t)``, DiffH2O eq. 2; flow: the state after the solver step). If the
    callback has ``needs_grad = True``, ``x`` requires grad and ``x_clean`` carries the autograd
    graph of the network, so ``d goal(x_clean) / d x`` can be taken (DiffH2O eq. 6).
``"final"``
    Once, on the finished sample (``x_clean is x``); may return ``StepUpdate(x=...)``.

Returned tensors must have the state's shape. Randomness comes only from ``generator``: the same
seed gives identical samples on CPU.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.generative._common import randn
from hoisynth.generative.diffusion import DIFFUSION_SAMPLERS, DiffusionStep, GaussianDiffusion
from hoisynth.generative.flow import FlowMatching
from hoisynth.generative.guidance import DEFAULT_GUIDANCE_SCALE, cfg_denoise
from hoisynth.generative.solvers import SOLVERS, solver_step
from hoisynth.models.conditioning import Condition, Denoiser

Phase = Literal["pre", "post", "final"]


@dataclass
class StepState:
    """What a callback sees.

    Attributes:
        phase: ``"pre"``, ``"post"`` or ``"final"`` (see the module docstring).
        process: ``"diffusion"`` or ``"flow"``.
        step: index of the sampling step, 0 = first (noisiest); ``num_steps`` in ``"final"``.
        num_steps: number of sampling steps.
        stage: network evaluation inside the step (0; 1 for the 2nd one of midpoint / Heun).
        t: network time of ``x`` (diffusion ``(t_int + 1) / T``, 1 = noise; flow ``tau``).
        t_next: time reached at the end of the step.
        progress: how far ``x`` is from noise (0) to data (1): flow ``tau``, diffusion ``1 - t``.
        x: (B, T, D) current state (requires grad in ``"post"`` when a callback needs it).
        x_clean: (B, T, D) clean estimate (``"post"``, ``"final"``), else None.
        info: process details. Diffusion: ``t_int``, ``t_int_prev``, ``alpha_bar``,
            ``alpha_bar_prev``, ``beta`` (effective beta of the step), ``variance`` (noise
            variance added), ``sampler``; in ``"post"`` also ``eps`` (noise estimate) and
            ``guidance_weight`` (= ``beta``, DiffH2O eq. 2). Flow: ``tau``, ``tau_next``, ``dt``,
            ``solver``; in ``"post"`` also ``velocity`` and ``guidance_weight`` (= ``dt``).
    """

    phase: Phase
    process: str
    step: int
    num_steps: int
    stage: int
    t: float
    t_next: float
    progress: float
    x: torch.Tensor
    x_clean: torch.Tensor | None = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class StepUpdate:
    """What a callback may return; unset fields leave the sampler untouched.

    Attributes:
        x: replacement state (``"pre"`` / ``"final"`` only).
        x_clean: replacement clean estimate (``"post"`` only).
        mean_shift: added to the next state's mean (``"post"``, stage 0 only).
    """

    x: torch.Tensor | None = None
    x_clean: torch.Tensor | None = None
    mean_shift: torch.Tensor | None = None


StepCallback = Callable[[StepState], "StepUpdate | torch.Tensor | None"]


def _normalize(out: StepUpdate | torch.Tensor | None, state: StepState) -> StepUpdate:
    """Turn a callback's return value into a checked :class:`StepUpdate`."""
    if out is None:
        return StepUpdate()
    if isinstance(out, torch.Tensor):
        out = StepUpdate(x_clean=out) if state.phase == "post" else StepUpdate(x=out)
    if not isinstance(out, StepUpdate):
        raise GenerativeConfigError(
            f"a sampling callback returned {type(out).__name__}; "
            "return StepUpdate, a tensor or None"
        )
    if state.phase == "post" and out.x is not None:
        raise GenerativeConfigError(
            "a callback replaced the state in phase 'post'; replace it in phase 'pre' instead"
        )
    if state.phase != "post" and (out.x_clean is not None or out.mean_shift is not None):
        raise GenerativeConfigError(
            f"a callback returned x_clean/mean_shift in phase {state.phase!r}; do so in 'post'"
        )
    if out.mean_shift is not None and state.stage != 0:
        raise GenerativeConfigError(
            "a callback returned mean_shift at solver stage > 0; return it only when stage == 0"
        )
    for name in ("x", "x_clean", "mean_shift"):
        value = getattr(out, name)
        if value is not None and value.shape != state.x.shape:
            raise GenerativeConfigError(
                f"callback {name} has shape {tuple(value.shape)}, expected {tuple(state.x.shape)}"
            )
    return out


def _call(callback: StepCallback | None, state: StepState) -> StepUpdate:
    return StepUpdate() if callback is None else _normalize(callback(state), state)


def _final(
    callback: StepCallback | None,
    process: str,
    num_steps: int,
    t: float,
    x: torch.Tensor,
    info: dict[str, Any],
) -> torch.Tensor:
    """The callback's ``"final"`` state at time ``t`` (the clean end of the path); the sample,
    or what the callback replaces it with."""
    final = StepState(
        phase="final",
        process=process,
        step=num_steps,
        num_steps=num_steps,
        stage=0,
        t=t,
        t_next=t,
        progress=1.0,
        x=x,
        x_clean=x,
        info=info,
    )
    upd = _call(callback, final)
    return x if upd.x is None else upd.x.detach()


class _Evaluator:
    """Guided network call at a scalar time, optionally recording the autograd graph."""

    def __init__(
        self, net: Denoiser, cond: Condition | None, scale: float, needs_grad: bool
    ) -> None:
        self.net, self.cond, self.scale, self.needs_grad = net, cond, scale, needs_grad

    def __call__(
        self,
        x: torch.Tensor,
        t: float,
        split: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns ``(x_in, clean, other) = (x_in, *split(net_out, x_in))``.

        ``x_in`` is ``x``, or a grad-requiring copy whose graph reaches ``clean`` if needed.
        """
        tt = torch.full((x.shape[0],), float(t), dtype=x.dtype, device=x.device)
        if not self.needs_grad:
            return x, *split(cfg_denoise(self.net, x, tt, self.cond, self.scale), x)
        x_in = x.detach().requires_grad_(True)
        with torch.enable_grad():
            out = cfg_denoise(self.net, x_in, tt, self.cond, self.scale)
            return x_in, *split(out, x_in)


@torch.no_grad()
def sample(
    process: GaussianDiffusion | FlowMatching,
    net: Denoiser,
    shape: tuple[int, int, int],
    cond: Condition | None = None,
    *,
    sampler: str | None = None,
    steps: int | None = None,
    guidance_scale: float = DEFAULT_GUIDANCE_SCALE,
    generator: torch.Generator | None = None,
    callback: StepCallback | None = None,
    x_init: torch.Tensor | None = None,
    eta: float = 0.0,
    timestep_spacing: str | None = None,
    time_shift: float = 1.0,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Draw samples from ``process`` with network ``net``.

    Args:
        process: a :class:`GaussianDiffusion` or a :class:`FlowMatching`.
        net: the :class:`Denoiser` (put modules in eval mode first).
        shape: ``(B, T, D)`` of the output.
        cond: condition of the batch, or None for an unconditional network.
        sampler: diffusion ``"ddpm"`` (default) / ``"ddim"``; flow ``"euler"`` (default, FlowHOI)
            / ``"midpoint"`` / ``"heun"``.
        steps: diffusion: default all ``T`` for DDPM, 50 for DDIM (respaced with
            ``timestep_spacing``); flow: default 50 (FlowHOI).
        guidance_scale: classifier-free guidance scale ``s`` (default 2.5, FlowHOI); ignored
            when ``cond`` is None; 1 disables guidance.
        generator: RNG for the initial noise and the DDPM / DDIM(eta > 0) noise.
        callback: see the module docstring; combine several with :func:`compose`.
        x_init: (B, T, D) initial state instead of fresh noise.
        eta: DDIM stochasticity (0 = deterministic, 1 = DDPM-like).
        timestep_spacing: diffusion respacing, ``"trailing"``, ``"linspace"`` or ``"leading"``;
            default ``"leading"`` for epsilon models and ``"trailing"`` for x0 models (see
            :func:`~.diffusion.respaced_timesteps`).
        time_shift: flow grid warp (1 = uniform ``tau_k = k / K``), see ``FlowMatching.time_grid``.
        device, dtype: of the state (default: ``x_init``'s, else CPU float32).

    Returns:
        (B, T, D) samples (clean data).
    """
    if len(tuple(shape)) != 3:
        raise GenerativeConfigError(f"shape must be (B, T, D), got {tuple(shape)}")
    shape = tuple(int(s) for s in shape)
    if x_init is not None:
        if tuple(x_init.shape) != shape:
            raise GenerativeConfigError(
                f"x_init has shape {tuple(x_init.shape)}, expected {shape}; pass matching shapes"
            )
        x = x_init.detach().to(device=device or x_init.device, dtype=dtype)
    else:
        like = torch.empty(0, device=device or "cpu", dtype=dtype)
        x = randn(shape, like, generator)
    evaluate = _Evaluator(net, cond, guidance_scale, bool(getattr(callback, "needs_grad", False)))
    sampler, steps = resolve_sampler(process, sampler, steps)
    if isinstance(process, GaussianDiffusion):
        return _sample_diffusion(
            process,
            evaluate,
            x,
            sampler,
            steps,
            eta,
            timestep_spacing,
            generator,
            callback,
        )
    if isinstance(process, FlowMatching):
        return _sample_flow(process, evaluate, x, sampler, steps, time_shift, callback)
    raise AssertionError("resolve_sampler accepts only diffusion and flow processes")


#: Sampler names per process kind (``process.name``), the defaults first.
SAMPLERS: dict[str, tuple[str, ...]] = {
    GaussianDiffusion.name: DIFFUSION_SAMPLERS,
    FlowMatching.name: SOLVERS,
}


def resolve_sampler(
    process: GaussianDiffusion | FlowMatching, sampler: str | None = None, steps: int | None = None
) -> tuple[str, int]:
    """The sampler and number of steps :func:`sample` runs for ``process`` given ``sampler`` and
    ``steps`` (None: the defaults, DDPM over all ``T`` steps / DDIM over ``min(50, T)`` for
    diffusion, 50 Euler steps for flow); raises on a name the process has no sampler for."""
    if not isinstance(process, GaussianDiffusion | FlowMatching):
        raise GenerativeConfigError(
            f"cannot sample from {type(process).__name__}; pass a GaussianDiffusion or FlowMatching"
        )
    names = SAMPLERS[process.name]
    name = sampler or names[0]
    if name not in names:
        kind = "diffusion sampler" if isinstance(process, GaussianDiffusion) else "flow solver"
        raise GenerativeConfigError(f"unknown {kind} {name!r}; use one of {names}")
    if steps is None:
        if isinstance(process, GaussianDiffusion):
            steps = process.num_steps if name == "ddpm" else min(50, process.num_steps)
        else:
            steps = 50
    return name, int(steps)


def _diffusion_info(
    process: GaussianDiffusion, st: DiffusionStep, sampler: str, eta: float
) -> dict[str, Any]:
    return {
        "t_int": st.t_int,
        "t_int_prev": st.t_int_prev,
        "alpha_bar": st.alpha_bar,
        "alpha_bar_prev": st.alpha_bar_prev,
        "beta": st.beta,
        "variance": process.step_variance(st, sampler, eta),
        "sampler": sampler,
    }


def _sample_diffusion(
    process: GaussianDiffusion,
    evaluate: _Evaluator,
    x: torch.Tensor,
    sampler: str,
    steps: int | None,
    eta: float,
    spacing: str | None,
    generator: torch.Generator | None,
    callback: StepCallback | None,
) -> torch.Tensor:
    if sampler not in DIFFUSION_SAMPLERS:
        raise GenerativeConfigError(
            f"unknown diffusion sampler {sampler!r}; use one of {DIFFUSION_SAMPLERS}"
        )
    if eta < 0:
        raise GenerativeConfigError(f"DDIM eta must be >= 0, got {eta}")
    plan = process.sampling_steps(sampler, steps, spacing)
    n = len(plan)
    for st in plan:
        t_next = (st.t_int_prev + 1) / process.num_steps
        info = _diffusion_info(process, st, sampler, eta)
        common = dict(
            process="diffusion",
            step=st.index,
            num_steps=n,
            stage=0,
            t=st.net_time,
            t_next=t_next,
            progress=1.0 - st.net_time,
        )
        upd = _call(callback, StepState(phase="pre", x=x, info=dict(info), **common))
        if upd.x is not None:
            x = upd.x.detach()
        x_in, x0_hat, eps_hat = evaluate(
            x,
            st.net_time,
            lambda out, xi, t_int=st.t_int: process.split_prediction(out, xi, t_int),
        )
        clip = process.config.clip_x0
        if clip is not None:
            x0_hat = x0_hat.clamp(-clip, clip)
        post_info = dict(info, eps=eps_hat, guidance_weight=st.beta)
        upd = _call(
            callback, StepState(phase="post", x=x_in, x_clean=x0_hat, info=post_info, **common)
        )
        if upd.x_clean is not None:
            x0_hat = upd.x_clean
        mean = process.reverse_mean(x, x0_hat.detach(), st, sampler, eta)
        if upd.mean_shift is not None:
            mean = mean + upd.mean_shift.detach()
        var = info["variance"]
        if not st.is_last and (sampler == "ddpm" or eta > 0):
            x = mean + var**0.5 * randn(x.shape, x, generator)
        else:
            x = mean
    return _final(callback, "diffusion", n, 0.0, x, {"sampler": sampler})


class _FlowVelocity:
    """Velocity function of one solver step: callbacks around each (guided) evaluation."""

    def __init__(
        self,
        process: FlowMatching,
        evaluate: _Evaluator,
        callback: StepCallback | None,
        step: int,
        num_steps: int,
        info: dict[str, Any],
    ) -> None:
        self.process, self.evaluate, self.callback = process, evaluate, callback
        self.step, self.num_steps, self.info = step, num_steps, info
        self.shifts: list[torch.Tensor] = []

    def state(self, phase: Phase, stage: int, t: float, x: torch.Tensor, **kw: Any) -> StepState:
        return StepState(
            phase=phase,
            process="flow",
            step=self.step,
            num_steps=self.num_steps,
            stage=stage,
            t=t,
            t_next=self.info["tau_next"],
            progress=t,
            x=x,
            **kw,
        )

    def pre(self, x: torch.Tensor, t: float, stage: int) -> torch.Tensor:
        upd = _call(self.callback, self.state("pre", stage, t, x, info=dict(self.info)))
        return x if upd.x is None else upd.x.detach()

    def __call__(self, x: torch.Tensor, t: float, stage: int) -> torch.Tensor:
        if stage > 0:  # the stage-0 "pre" call already ran on the step's start state
            x = self.pre(x, t, stage)
        x_in, x1_hat, v = self.evaluate(
            x, t, lambda out, xi: self.process.split_prediction(out, xi, t)
        )
        info = dict(self.info, velocity=v, guidance_weight=self.info["dt"])
        upd = _call(self.callback, self.state("post", stage, t, x_in, x_clean=x1_hat, info=info))
        if upd.x_clean is not None:
            v = self.process.velocity_from_x(upd.x_clean.detach(), x, t)
        if upd.mean_shift is not None:
            self.shifts.append(upd.mean_shift.detach())
        return v.detach()


def _sample_flow(
    process: FlowMatching,
    evaluate: _Evaluator,
    x: torch.Tensor,
    solver: str,
    steps: int | None,
    shift: float,
    callback: StepCallback | None,
) -> torch.Tensor:
    if solver not in SOLVERS:
        raise GenerativeConfigError(f"unknown flow solver {solver!r}; use one of {SOLVERS}")
    grid = process.time_grid(50 if steps is None else int(steps), shift)
    n = len(grid) - 1
    for k in range(n):
        tau, tau_next = grid[k], grid[k + 1]
        info = {"tau": tau, "tau_next": tau_next, "dt": tau_next - tau, "solver": solver}
        velocity = _FlowVelocity(process, evaluate, callback, k, n, info)
        x = velocity.pre(x, tau, 0)
        x = solver_step(solver, velocity, x, tau, tau_next, is_last=k == n - 1)
        for s in velocity.shifts:
            x = x + s
    return _final(callback, "flow", n, 1.0, x, {"solver": solver})


# ---------------------------------------------------------------------- ready-made callbacks
def _expand(values: torch.Tensor, mask: torch.Tensor, x: torch.Tensor):
    m = torch.as_tensor(mask, device=x.device).to(torch.bool)
    v = torch.as_tensor(values, device=x.device, dtype=x.dtype)
    try:
        return torch.broadcast_to(v, x.shape), torch.broadcast_to(m, x.shape)
    except RuntimeError as exc:
        raise GenerativeConfigError(
            f"values {tuple(v.shape)} / mask {tuple(m.shape)} do not broadcast to the state "
            f"{tuple(x.shape)}; give (B, T, D)-broadcastable tensors"
        ) from exc


class _Replace:
    """Replace masked entries of the state (``target="x"``) or of the clean estimate."""

    needs_grad = False

    def __init__(
        self,
        values: torch.Tensor,
        mask: torch.Tensor,
        phases: tuple[str, ...],
        until: float | None,
    ) -> None:
        self.values, self.mask, self.phases, self.until = values, mask, phases, until

    def __call__(self, state: StepState) -> StepUpdate | None:
        if state.phase not in self.phases:
            return None
        if self.until is not None and not state.progress < self.until:
            return None
        if state.phase == "post":
            v, m = _expand(self.values, self.mask, state.x_clean)
            return StepUpdate(x_clean=torch.where(m, v, state.x_clean))
        v, m = _expand(self.values, self.mask, state.x)
        return StepUpdate(x=torch.where(m, v, state.x))


def soft_inpaint(values: torch.Tensor, known: torch.Tensor, until: float = 0.9) -> StepCallback:
    """FlowHOI eq. 23: ``x_bar = M x + (1 - M) values`` while ``progress < until`` (0.9).

    Runs in phase ``"pre"`` (every stage), so the network always sees the known context;
    disabled from ``progress >= until`` on so the last steps can refine the whole sequence.

    Args:
        values: known clean values, broadcastable to (B, T, D) (e.g. the grasp prefix).
        known: bool mask broadcastable to (B, T, D), True where ``values`` are imposed
            (``1 - M`` in eq. 23).
        until: progress (flow ``tau``; diffusion ``1 - t``) from which inpainting stops.
    """
    return _Replace(values, known, ("pre",), until)


def hard_clamp(values: torch.Tensor, known: torch.Tensor) -> StepCallback:
    """FlowHOI eq. 24: ``x[known] <- values`` before every evaluation and on the final sample.

    Meant for flow matching, whose state approaches the data. In diffusion the state is noisy, so
    use :func:`impute_clean` for the steps and this only to make the final sample exact.
    """
    return _Replace(values, known, ("pre", "final"), None)


def impute_clean(
    values: torch.Tensor, known: torch.Tensor, until: float | None = None
) -> StepCallback:
    """DiffH2O eq. 5 subsequence imputing: ``x0_tilde = (1 - M) x0_hat + M P x0^g``.

    Runs in phase ``"post"``: the imputed clean estimate is what ``x_{t-1}`` is computed from.

    Args:
        values: ``P x0^g``, broadcastable to (B, T, D).
        known: ``M``, bool mask broadcastable to (B, T, D).
        until: optional progress from which imputing stops (None = every step).
    """
    return _Replace(values, known, ("post",), until)


class _GradientGuidance:
    def __init__(
        self,
        goal_fn: Callable[[torch.Tensor], torch.Tensor],
        scale: float,
        through_network: bool,
        weight: str,
        max_grad_norm: float | None,
        active: Callable[[StepState], bool] | None,
    ) -> None:
        if weight not in ("process", "unit"):
            raise GenerativeConfigError(f"unknown guidance weight {weight!r}; use 'process'/'unit'")
        self.goal_fn, self.scale, self.weight = goal_fn, float(scale), weight
        self.through_network, self.max_grad_norm, self.active = (
            through_network,
            max_grad_norm,
            active,
        )
        self.needs_grad = bool(through_network)

    def __call__(self, state: StepState) -> StepUpdate | None:
        if state.phase != "post" or state.stage != 0:
            return None
        if self.active is not None and not self.active(state):
            return None
        with torch.enable_grad():
            if self.through_network:
                if not state.x.requires_grad:
                    raise GenerativeConfigError(
                        "gradient guidance through the network needs the sampler to track "
                        "gradients; pass it to sample() directly or via compose()"
                    )
                wrt, clean = state.x, state.x_clean
            else:
                wrt = state.x_clean.detach().requires_grad_(True)
                clean = wrt
            goal = self.goal_fn(clean).sum()  # samples are independent: sum -> per-sample grads
            (grad,) = torch.autograd.grad(goal, wrt, retain_graph=True, allow_unused=True)
        if grad is None:
            grad = torch.zeros_like(state.x)
        if self.max_grad_norm is not None:
            norm = grad.flatten(1).norm(dim=1).clamp(min=1e-12)
            factor = (self.max_grad_norm / norm).clamp(max=1.0)
            grad = grad * factor.view(-1, *([1] * (grad.dim() - 1)))
        w = float(state.info["guidance_weight"]) if self.weight == "process" else 1.0
        return StepUpdate(mean_shift=(-self.scale * w) * grad.detach())


def gradient_guidance(
    goal_fn: Callable[[torch.Tensor], torch.Tensor],
    scale: float,
    *,
    through_network: bool = True,
    weight: str = "process",
    max_grad_norm: float | None = None,
    active: Callable[[StepState], bool] | None = None,
) -> StepCallback:
    """Goal-function guidance, DiffH2O eqs. 2 and 6: ``mu <- mu - s w grad_x G(x_clean(x))``.

    With ``log p(c | x_t) = -G`` (eq. 6) the mean of the next state is shifted by
    ``-scale * w * grad``. ``w`` is ``beta_t`` of the step for diffusion (eq. 2) and ``dtau`` for
    flow (an extra Euler step along ``-scale * grad``); ``weight="unit"`` uses ``w = 1``.

    Args:
        goal_fn: ``G(x_clean (B, T, D)) -> (B,)`` or scalar, to be minimised, e.g.
            ``lambda x: ((x[:, -1, hand] - target) ** 2).sum(-1)`` for grasp guidance.
        scale: ``s``.
        through_network: take the gradient w.r.t. the state ``x_t`` by backpropagating through
            the network (eq. 6, dense signal for all frames); False: w.r.t. the clean estimate
            (no backprop through the network, cheaper).
        weight: ``"process"`` or ``"unit"``.
        max_grad_norm: optional per-sample clip of the gradient norm.
        active: optional predicate on the :class:`StepState` (e.g. only for ``progress < 0.8``).
    """
    return _GradientGuidance(goal_fn, scale, through_network, weight, max_grad_norm, active)


class _Composed:
    def __init__(self, callbacks: tuple[StepCallback, ...]) -> None:
        self.callbacks = callbacks
        self.needs_grad = any(bool(getattr(c, "needs_grad", False)) for c in callbacks)

    def __call__(self, state: StepState) -> StepUpdate:
        total = StepUpdate()
        for cb in self.callbacks:
            upd = _normalize(cb(state), state)
            if upd.x is not None:
                state = replace(state, x=upd.x)
                total.x = upd.x
            if upd.x_clean is not None:
                state = replace(state, x_clean=upd.x_clean)
                total.x_clean = upd.x_clean
            if upd.mean_shift is not None:
                total.mean_shift = (
                    upd.mean_shift
                    if total.mean_shift is None
                    else total.mean_shift + upd.mean_shift
                )
        return total


def compose(*callbacks: StepCallback | None) -> StepCallback:
    """Run several callbacks in order; each sees the previous ones' replacements, shifts add up."""
    return _Composed(tuple(c for c in callbacks if c is not None))
