"""Fixed-grid ODE solvers for ``dx / dtau = v(x, tau)`` (FlowHOI eq. 1).

A solver step maps ``x`` at ``tau`` to ``x`` at ``tau_next`` using a velocity function
``velocity(x, tau, stage) -> v``; ``stage`` numbers the evaluations inside one step (0, 1, ...)
so the sampling loop can run its callbacks on every state the network sees.

- ``"euler"`` (FlowHOI eq. 5): ``x' = x + h v(x, tau)``; 1 evaluation, order 1.
- ``"midpoint"``: ``x' = x + h v(x + h/2 v(x, tau), tau + h/2)``; 2 evaluations, order 2.
- ``"heun"`` (explicit trapezoid): ``x~ = x + h v0``, ``x' = x + h/2 (v0 + v(x~, tau_next))``;
  2 evaluations, order 2. When ``tau_next`` is the end of the grid (``tau = 1``) the step falls
  back to Euler, as in Karras et al. 2022 (Alg. 1): at ``tau = 1`` the velocity of an
  x-prediction is ``(x_hat - x) / sigma_min``, which turns any network error into a huge jump.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from hoisynth.errors import GenerativeConfigError

SOLVERS = ("euler", "midpoint", "heun")
VelocityFn = Callable[[torch.Tensor, float, int], torch.Tensor]


def evaluations_per_step(solver: str, is_last: bool = False) -> int:
    """Network evaluations one step of ``solver`` makes (Heun's last step: 1)."""
    check_solver(solver)
    if solver == "euler" or (solver == "heun" and is_last):
        return 1
    return 2


def check_solver(solver: str) -> None:
    if solver not in SOLVERS:
        raise GenerativeConfigError(f"unknown ODE solver {solver!r}; use one of {SOLVERS}")


def solver_step(
    solver: str,
    velocity: VelocityFn,
    x: torch.Tensor,
    tau: float,
    tau_next: float,
    is_last: bool = False,
) -> torch.Tensor:
    """One step of ``solver`` from ``tau`` to ``tau_next``.

    Args:
        solver: ``"euler"``, ``"midpoint"`` or ``"heun"``.
        velocity: ``velocity(x, tau, stage) -> v`` (same shape as ``x``).
        x: state at ``tau``, any shape.
        tau, tau_next: start and end time of the step.
        is_last: ``tau_next`` is the end of the grid (Heun then takes an Euler step).

    Returns:
        state at ``tau_next``.
    """
    check_solver(solver)
    h = tau_next - tau
    v0 = velocity(x, tau, 0)
    if solver == "euler" or (solver == "heun" and is_last):
        return x + h * v0
    if solver == "midpoint":
        x_mid = x + (0.5 * h) * v0
        return x + h * velocity(x_mid, tau + 0.5 * h, 1)
    x_pred = x + h * v0
    v1 = velocity(x_pred, tau_next, 1)
    return x + (0.5 * h) * (v0 + v1)
