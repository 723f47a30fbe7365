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
from dataclasses import dataclass

import torch

from hoisynth.errors import GenerativeConfigError

VelocityFn = Callable[[torch.Tensor, float, int], torch.Tensor]


def _euler(
    velocity: VelocityFn, x: torch.Tensor, tau: float, tau_next: float, v0: torch.Tensor
) -> torch.Tensor:
    return x + (tau_next - tau) * v0


def _midpoint(
    velocity: VelocityFn, x: torch.Tensor, tau: float, tau_next: float, v0: torch.Tensor
) -> torch.Tensor:
    h = tau_next - tau
    x_mid = x + (0.5 * h) * v0
    return x + h * velocity(x_mid, tau + 0.5 * h, 1)


def _heun(
    velocity: VelocityFn, x: torch.Tensor, tau: float, tau_next: float, v0: torch.Tensor
) -> torch.Tensor:
    h = tau_next - tau
    v1 = velocity(x + h * v0, tau_next, 1)
    return x + (0.5 * h) * (v0 + v1)


@dataclass(frozen=True)
class Solver:
    """A fixed-grid solver: ``step(velocity, x, tau, tau_next, v0)`` given the first evaluation ``v0``,
    its evaluations per step, and whether its last step is an Euler step."""

    step: Callable[[VelocityFn, torch.Tensor, float, float, torch.Tensor], torch.Tensor]
    evaluations: int
    euler_last: bool = False


#: The solvers by name (the first is the default).
SOLVER_TABLE: dict[str, Solver] = {
    "euler": Solver(_euler, 1),
    "midpoint": Solver(_midpoint, 2),
    "heun": Solver(_heun, 2, euler_last=True),
}
SOLVERS = tuple(SOLVER_TABLE)


def _solver(name: str, is_last: bool) -> Solver:
    check_solver(name)
    solver = SOLVER_TABLE[name]
    return SOLVER_TABLE["euler"] if is_last and solver.euler_last else solver


def evaluations_per_step(solver: str, is_last: bool = False) -> int:
    """Network evaluations one step of ``solver`` makes (Heun's last step: 1)."""
    return _solver(solver, is_last).evaluations


def check_solver(solver: str) -> None:
    if solver not in SOLVER_TABLE:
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
    return _solver(solver, is_last).step(velocity, x, tau, tau_next, velocity(x, tau, 0))
