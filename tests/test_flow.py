"""Flow matching: OT path, x/v conversions, guard, time sampling, solvers, learning, callbacks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.generative import (
    FlowConfig,
    FlowMatching,
    StepState,
    compose,
    gradient_guidance,
    hard_clamp,
    sample,
    sliced_wasserstein,
    soft_inpaint,
    solver_step,
)
from test_diffusion import MU, STD, ToyDenoiser, four_blobs


def flow_oracle(process: FlowMatching, mu=MU, std=STD):
    """Exact E[x1 | x_tau] (x-prediction) or marginal velocity (v) for data N(mu, std^2).

    x_tau = a x0 + tau x1, a = 1 - (1 - s) tau, is jointly Gaussian with x1:
    E[x1 | x_tau] = mu + tau std^2 / (a^2 + tau^2 std^2) (x_tau - tau mu), and the marginal
    velocity is E[u | x_tau] = (E[x1 | x_tau] - (1 - s) x_tau) / a (eq. 3 is affine in x1).
    """
    sig = process.config.sigma_min

    def net(x, t, cond):
        tau = t.view(-1, 1, 1).to(x.dtype)
        a = 1 - (1 - sig) * tau
        x1 = mu + tau * std**2 / (a**2 + tau**2 * std**2) * (x - tau * mu)
        if process.config.prediction == "x":
            return x1
        return (x1 - (1 - sig) * x) / a

    return net


def test_path_derivative_is_target_velocity_and_conversions():
    f = FlowMatching(FlowConfig(sigma_min=0.05))
    g = torch.Generator().manual_seed(0)
    x0, x1 = torch.randn(3, 4, 2, generator=g), torch.randn(3, 4, 2, generator=g)
    tau = torch.tensor([0.1, 0.5, 0.8], dtype=torch.float64)
    x0, x1 = x0.double(), x1.double()
    h = 1e-6
    fd = (f.path(x0, x1, tau + h) - f.path(x0, x1, tau - h)) / (2 * h)
    u = f.target_velocity(x0, x1)
    assert torch.allclose(fd, u, atol=1e-7)
    assert torch.equal(f.path(x0, x1, torch.zeros(3, dtype=torch.float64)), x0)  # noise at 0
    assert torch.allclose(f.path(x0, x1, torch.ones(3, dtype=torch.float64)), 0.05 * x0 + x1)
    x_tau = f.path(x0, x1, tau)
    # eq. 19: the velocity derived from the true x1 is the conditional target velocity
    assert torch.allclose(f.velocity_from_x(x1, x_tau, tau), u, atol=1e-10)
    assert torch.allclose(f.x_from_velocity(u, x_tau, tau), x1, atol=1e-10)


def test_eps_guard_bounds_division_near_one():
    f = FlowMatching(FlowConfig(sigma_min=1e-4, eps_guard=1e-2))
    x = torch.zeros(1, 1, 1)
    x_hat = torch.ones(1, 1, 1)
    v = f.velocity_from_x(x_hat, x, 1.0)  # a = 1e-4 < guard
    assert v.item() == pytest.approx(100.0)
    v_mid = f.velocity_from_x(x_hat, x, 0.5)  # guard inactive
    assert v_mid.item() == pytest.approx(1 / (1 - (1 - 1e-4) * 0.5))


def test_logit_normal_time_sampling():
    f = FlowMatching(FlowConfig())
    tau = f.sample_time(20000, torch.Generator().manual_seed(0)).double()
    assert bool(((tau > 0) & (tau < 1)).all())
    logit = torch.log(tau / (1 - tau))
    assert scipy.stats.kstest(logit.numpy(), "norm").pvalue > 0.01
    u = FlowMatching(FlowConfig(time_sampling="uniform")).sample_time(
        20000, torch.Generator().manual_seed(0)
    )
    assert scipy.stats.kstest(u.double().numpy(), "uniform").pvalue > 0.01
    with pytest.raises(GenerativeConfigError):
        FlowConfig(time_sampling="beta")


def test_detail_share_mixes_in_uniform_low_noise_times():
    """A share ``s`` of the times uniform on [m, 1): the distribution function above m is
    ``(1 - s) P_ln(tau <= x) + s (x - m) / (1 - m)`` (closed form of the mixture)."""
    share, low = 0.3, 0.8
    f = FlowMatching(FlowConfig(detail_share=share, detail_min=low))
    tau = f.sample_time(40000, torch.Generator().manual_seed(1)).double().numpy()
    assert ((tau > 0) & (tau < 1)).all()

    def logit_normal_cdf(x):
        return scipy.stats.norm.cdf(np.log(x / (1 - x)))

    for x in (0.5, 0.85, 0.9, 0.95):
        want = (1 - share) * logit_normal_cdf(x) + share * max(0.0, (x - low) / (1 - low))
        assert abs(np.mean(tau <= x) - want) < 0.01, x
    # detail_share 0 draws nothing extra: the same times as the plain logit-normal
    plain = FlowMatching(FlowConfig()).sample_time(64, torch.Generator().manual_seed(2))
    zero = FlowMatching(FlowConfig(detail_share=0.0)).sample_time(
        64, torch.Generator().manual_seed(2)
    )
    assert torch.equal(plain, zero)
    for bad in ({"detail_share": 1.5}, {"detail_share": -0.1}, {"detail_min": 1.0}):
        with pytest.raises(GenerativeConfigError):
            FlowConfig(**bad)


def test_time_grid_uniform_and_shifted():
    f = FlowMatching()
    assert f.time_grid(4) == [0.0, 0.25, 0.5, 0.75, 1.0]  # FlowHOI eq. 5
    shifted = f.time_grid(10, shift=3.0)
    assert shifted[0] == 0.0 and shifted[-1] == 1.0
    assert all(b > a for a, b in zip(shifted, shifted[1:], strict=False))
    assert shifted[1] < 0.1  # shift > 1: finer steps near the noise end
    assert f.time_grid(10, shift=3.0)[5] == pytest.approx(1 - 1.5 / 2.0)


@pytest.mark.parametrize("solver,order", [("euler", 1), ("midpoint", 2), ("heun", 2)])
def test_solver_convergence_order(solver, order):
    """dx/dtau = -2 tau x has x(1) = x(0) exp(-1); the error must shrink like h^order."""

    def vel(x, tau, stage):
        return -2.0 * tau * x

    def solve(k):
        x = torch.ones(1, dtype=torch.float64)
        for i in range(k):
            x = solver_step(solver, vel, x, i / k, (i + 1) / k, is_last=i == k - 1)
        return abs(x.item() - math.exp(-1.0))

    ratio = solve(20) / solve(40)
    assert ratio == pytest.approx(2.0**order, rel=0.15)


def _std_ratio(x, noise):
    return (x.reshape(-1, 3).std(0) / STD) / noise.reshape(-1, 3).std(0)


@pytest.mark.parametrize("prediction", ["x", "v"])
@pytest.mark.parametrize(
    "solver,steps,tol", [("euler", 50, 0.05), ("heun", 10, 0.03), ("midpoint", 10, 0.02)]
)
def test_oracle_flow_matches_gaussian(prediction, solver, steps, tol):
    f = FlowMatching(FlowConfig(prediction=prediction))
    shape = (3000, 4, 3)
    noise = torch.randn(shape, generator=torch.Generator().manual_seed(0))
    x = sample(f, flow_oracle(f), shape, sampler=solver, steps=steps, x_init=noise)
    assert torch.allclose(x.reshape(-1, 3).mean(0), MU, atol=0.04 * STD.max().item())
    ratio = _std_ratio(x, noise)
    assert bool(((ratio - 1).abs() < tol).all()), ratio


def test_euler_matches_closed_form_discretisation():
    """Euler on an affine velocity is an affine map whose slope we can multiply out by hand."""
    f = FlowMatching(FlowConfig(prediction="x"))
    s, sig, k = 0.5, f.config.sigma_min, 20
    slope = 1.0
    for i in range(k):
        tau = i / k
        a = 1 - (1 - sig) * tau
        slope *= 1 + (tau * s**2 / (a**2 + tau**2 * s**2) - (1 - sig)) / a / k
    mu, std = torch.tensor([0.0]), torch.tensor([s])
    z = torch.linspace(-2, 2, 5, dtype=torch.float64).view(5, 1, 1)
    x = sample(
        f,
        flow_oracle(f, mu, std),
        (5, 1, 1),
        sampler="euler",
        steps=k,
        x_init=z,
        dtype=torch.float64,
    )
    assert torch.allclose(x, slope * z, atol=1e-9)


def test_training_loss_x_and_v_targets_and_known_mask():
    g = torch.Generator().manual_seed(0)
    x1 = torch.randn(2, 5, 3, generator=g)
    noise = torch.randn(2, 5, 3, generator=g)
    tau = torch.tensor([0.3, 0.7])
    seen = {}

    def net(x, t, cond):
        seen["x"] = x
        return torch.zeros_like(x)

    fx = FlowMatching(FlowConfig(prediction="x"))
    loss, _ = fx.training_loss(net, x1, None, tau=tau, noise=noise)
    assert loss.item() == pytest.approx((x1**2).mean().item(), rel=1e-6)  # eq. 18
    fv = FlowMatching(FlowConfig(prediction="v"))
    loss, _ = fv.training_loss(net, x1, None, tau=tau, noise=noise)
    u = x1 - (1 - 1e-4) * noise
    assert loss.item() == pytest.approx((u**2).mean().item(), rel=1e-6)  # eq. 4
    known = torch.zeros(2, 5, dtype=torch.bool)
    known[:, :2] = True
    loss, _ = fx.training_loss(net, x1, None, tau=tau, noise=noise, known_mask=known)
    assert torch.equal(seen["x"][:, :2], x1[:, :2])  # eq. 25: known prefix given clean
    assert loss.item() == pytest.approx((x1[:, 2:] ** 2).mean().item(), rel=1e-6)


def test_determinism_same_seed_same_samples():
    f = FlowMatching()
    net = flow_oracle(f)
    a = sample(
        f, net, (8, 3, 3), sampler="heun", steps=5, generator=torch.Generator().manual_seed(4)
    )
    b = sample(
        f, net, (8, 3, 3), sampler="heun", steps=5, generator=torch.Generator().manual_seed(4)
    )
    c = sample(
        f, net, (8, 3, 3), sampler="heun", steps=5, generator=torch.Generator().manual_seed(5)
    )
    assert torch.equal(a, b) and not torch.allclose(a, c)


# ---------------------------------------------------------------------------- callbacks
@pytest.mark.parametrize("solver", ["euler", "heun", "midpoint"])
def test_hard_clamp_keeps_prefix_exactly(solver):
    f = FlowMatching()
    values = torch.arange(9, dtype=torch.float32).view(1, 3, 3)
    known = torch.zeros(1, 6, 1, dtype=torch.bool)
    known[:, :3] = True
    values = torch.cat([values, torch.zeros(1, 3, 3)], dim=1)
    x = sample(
        f,
        flow_oracle(f),
        (4, 6, 3),
        sampler=solver,
        steps=8,
        callback=hard_clamp(values, known),
        generator=torch.Generator().manual_seed(0),
    )
    assert torch.equal(x[:, :3], values[:, :3].expand(4, -1, -1))


def test_soft_inpaint_stops_at_tau_09_and_network_sees_context():
    f = FlowMatching()
    values = torch.full((1, 4, 3), 3.0)
    known = torch.zeros(1, 4, 1, dtype=torch.bool)
    known[:, :2] = True
    seen = []

    def spy(state: StepState):
        if state.phase == "post":
            seen.append((state.t, bool((state.x[:, :2] == 3.0).all())))

    cb = compose(soft_inpaint(values, known, until=0.9), spy)
    x = sample(
        f,
        flow_oracle(f),
        (4, 4, 3),
        sampler="euler",
        steps=20,
        callback=cb,
        generator=torch.Generator().manual_seed(0),
    )
    assert all(inpainted == (t < 0.9) for t, inpainted in seen)
    assert len(seen) == 20
    # after tau = 0.9 the model refines the prefix freely, so it is close to but not exactly 3
    assert not torch.equal(x[:, :2], torch.full_like(x[:, :2], 3.0))


def test_flow_gradient_guidance_pulls_towards_goal():
    f = FlowMatching()
    net = flow_oracle(f)
    target = torch.tensor([3.0, 2.0, -4.0])

    def goal(x_clean):
        return ((x_clean[:, -1] - target) ** 2).sum(-1)

    plain = sample(f, net, (256, 4, 3), generator=torch.Generator().manual_seed(0))
    guided = sample(
        f,
        net,
        (256, 4, 3),
        callback=gradient_guidance(goal, scale=1.0),
        generator=torch.Generator().manual_seed(0),
    )
    assert goal(guided).mean() < 0.3 * goal(plain).mean()


# ---------------------------------------------------------------------------- learning
@pytest.mark.parametrize("prediction", ["x", "v"])
def test_tiny_network_learns_four_blobs(prediction):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    f = FlowMatching(FlowConfig(prediction=prediction))
    net = ToyDenoiser()
    data = four_blobs(2000, torch.Generator().manual_seed(123))

    def swd():
        with torch.no_grad():
            x = sample(
                f,
                net,
                (2000, 1, 2),
                sampler="euler",
                steps=50,
                generator=torch.Generator().manual_seed(5),
            )
        return sliced_wasserstein(x, data, generator=torch.Generator().manual_seed(0))

    before = swd()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(600):
        loss, _ = f.training_loss(net, four_blobs(512, g), None, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = swd()
    # data vs. data is ~0.02; an untrained net gives ~0.3 (v) / ~0.9 (x); trained: ~0.07 / ~0.19
    assert after < 0.35 * before and after < 0.3, (before, after)
