"""Gaussian diffusion: schedules, forward process, posterior, samplers, learning, callbacks."""

from __future__ import annotations

import math

import pytest
import scipy.stats
import torch
from torch import nn

from hoisynth.errors import GenerativeConfigError, HoisynthError
from hoisynth.generative import (
    DiffusionConfig,
    GaussianDiffusion,
    NoiseSchedule,
    StepUpdate,
    compose,
    gradient_guidance,
    hard_clamp,
    impute_clean,
    make_betas,
    respaced_timesteps,
    sample,
    sliced_wasserstein,
    wasserstein_1d,
)

MU = torch.tensor([1.5, -0.5, 0.0])
STD = torch.tensor([0.5, 1.0, 2.0])


def gaussian_oracle(process: GaussianDiffusion, mu=MU, std=STD):
    """Exact E[eps | x_t] or E[x0 | x_t] for data x0 ~ N(mu, std^2) (independent features).

    x_t = sqrt(ab) x0 + sqrt(1 - ab) eps is jointly Gaussian with x0 and eps, so
    E[x0 | x_t] = mu + sqrt(ab) std^2 / v (x_t - sqrt(ab) mu) and
    E[eps | x_t] = sqrt(1 - ab) / v (x_t - sqrt(ab) mu), v = ab std^2 + 1 - ab.
    """
    ab_all = process.schedule.alpha_bar
    big_t = process.num_steps

    def net(x, t, cond):
        t_int = torch.round(t.double() * big_t).long() - 1
        ab = ab_all[t_int].to(x.dtype).view(-1, 1, 1)
        var = ab * std**2 + 1 - ab
        dev = x - ab.sqrt() * mu
        if process.config.prediction == "x0":
            return mu + ab.sqrt() * std**2 / var * dev
        return (1 - ab).sqrt() / var * dev

    return net


# ---------------------------------------------------------------------------- schedules
def test_cosine_schedule_closed_form_and_monotone():
    big_t, s = 400, 0.008
    sched = NoiseSchedule.named("cosine", big_t)

    def f(u):
        return math.cos((u + s) / (1 + s) * math.pi / 2) ** 2

    for i in (0, 1, 10, 199, 350, 398):  # zero-based index i <-> paper step t = i + 1
        assert sched.alpha_bar[i].item() == pytest.approx(f((i + 1) / big_t) / f(0), rel=1e-9)
    ab = sched.alpha_bar
    assert bool((ab[1:] < ab[:-1]).all()) and 0 < ab[-1] < 1e-6 and ab[0] > 0.999
    betas = sched.betas
    assert betas.max().item() == pytest.approx(0.999)  # clip at 0.999 (last step)
    assert bool((betas > 0).all())
    lin = make_betas("linear", 1000)
    assert lin[0].item() == pytest.approx(1e-4) and lin[-1].item() == pytest.approx(0.02)
    assert bool((NoiseSchedule.named("linear", 400).alpha_bar.diff() < 0).all())


def test_default_config_is_diffh2o():
    cfg = DiffusionConfig()
    assert (cfg.num_train_steps, cfg.schedule, cfg.variance) == (400, "cosine", "fixed_small")
    with pytest.raises(GenerativeConfigError):
        DiffusionConfig(prediction="v")
    with pytest.raises(HoisynthError):
        DiffusionConfig(schedule="sigmoid")


# ---------------------------------------------------------------------------- forward / posterior
def test_q_sample_statistics():
    d = GaussianDiffusion()
    g = torch.Generator().manual_seed(0)
    x0 = torch.full((20000, 1, 1), 2.0)
    for t in (5, 200, 390):
        ti = torch.full((20000,), t, dtype=torch.long)
        xt = d.q_sample(x0, ti, torch.randn(x0.shape, generator=g))
        ab = d.schedule.alpha_bar[t].item()
        assert xt.mean().item() == pytest.approx(2.0 * math.sqrt(ab), abs=0.03)
        assert xt.var().item() == pytest.approx(1 - ab, rel=0.05, abs=2e-4)


def test_posterior_mean_variance_closed_form_scalar():
    d = GaussianDiffusion()
    s = d.schedule
    x0, xt, t = 1.0, 0.3, 57
    ab_prev, beta = s.alpha_bar[t - 1].item(), s.betas[t].item()
    # Bayes: q(x_{t-1}|x0) = N(sqrt(ab_prev) x0, 1-ab_prev), q(x_t|x_{t-1}) = N(sqrt(1-b) ., b)
    prec = 1 / (1 - ab_prev) + (1 - beta) / beta
    mean = (math.sqrt(ab_prev) * x0 / (1 - ab_prev) + math.sqrt(1 - beta) * xt / beta) / prec
    m, v, _ = d.posterior_mean_variance(
        torch.tensor([[[x0]]], dtype=torch.float64),
        torch.tensor([[[xt]]], dtype=torch.float64),
        torch.tensor([t]),
    )
    assert m.item() == pytest.approx(mean, rel=1e-9)
    assert v.item() == pytest.approx(1 / prec, rel=1e-9)
    assert s.posterior_variance[0].item() == 0.0


def test_eps_x0_conversions_round_trip():
    d = GaussianDiffusion()
    g = torch.Generator().manual_seed(1)
    x0, eps = torch.randn(4, 3, 2, generator=g), torch.randn(4, 3, 2, generator=g)
    t = torch.tensor([0, 10, 200, 398])
    xt = d.q_sample(x0, t, eps)
    assert torch.allclose(d.x0_from_eps(xt, t, eps), x0, atol=1e-4)
    assert torch.allclose(d.eps_from_x0(xt, t, x0), eps, atol=1e-4)


def test_respacing():
    assert respaced_timesteps(400, 400) == list(range(399, -1, -1))
    ts = respaced_timesteps(400, 50)
    assert ts[0] == 399 and ts[-1] == 7 and len(set(ts)) == 50
    assert all(a - b == 8 for a, b in zip(ts, ts[1:], strict=False))
    lin = respaced_timesteps(400, 50, "linspace")
    assert lin[0] == 399 and lin[-1] == 0 and len(set(lin)) == 50
    with pytest.raises(GenerativeConfigError):
        respaced_timesteps(400, 401)


def test_training_loss_mask_and_weights():
    d = GaussianDiffusion(DiffusionConfig(prediction="x0"))
    x0 = torch.randn(2, 3, 2)

    def net(x, t, cond):
        return torch.zeros_like(x)

    mask = torch.tensor([[True, True, False], [True, False, False]])
    loss, logs = d.training_loss(net, x0, None, mask)
    expected = (x0[mask] ** 2).mean()
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)
    w = torch.tensor([1.0, 3.0])
    loss_w, logs_w = d.training_loss(net, x0, None, mask, feature_weights=w)
    expected_w = ((x0**2) * w)[mask].sum() / (mask.sum() * 2)
    assert loss_w.item() == pytest.approx(expected_w.item(), rel=1e-6)
    assert logs_w["mse"] == pytest.approx(expected.item(), rel=1e-6)


# ---------------------------------------------------------------------------- samplers (oracle)
def _std_ratio(x, noise):
    """Per-feature sample std / data std, normalised by the realised std of the start noise."""
    return (x.reshape(-1, 3).std(0) / STD) / noise.reshape(-1, 3).std(0)


@pytest.mark.parametrize("prediction", ["epsilon", "x0"])
@pytest.mark.parametrize("sampler,steps,tol", [("ddpm", None, 0.02), ("ddim", 50, 0.05)])
def test_oracle_sampler_matches_gaussian(prediction, sampler, steps, tol):
    d = GaussianDiffusion(DiffusionConfig(prediction=prediction))
    shape = (3000, 4, 3)
    noise = torch.randn(shape, generator=torch.Generator().manual_seed(0))
    x = sample(
        d,
        gaussian_oracle(d),
        shape,
        sampler=sampler,
        steps=steps,
        generator=torch.Generator().manual_seed(1),
        x_init=noise,
    )
    mean = x.reshape(-1, 3).mean(0)
    assert torch.allclose(mean, MU, atol=0.04 * STD.max().item())
    ratio = _std_ratio(x, noise)
    assert bool(((ratio - 1).abs() < tol).all()), ratio


def test_wrong_oracle_is_detected():
    """Guard against a vacuous sampler test: a mismatched oracle must give the wrong std."""
    d = GaussianDiffusion(DiffusionConfig(prediction="x0"))
    wrong = gaussian_oracle(d, std=STD * 0.5)
    shape = (3000, 4, 3)
    noise = torch.randn(shape, generator=torch.Generator().manual_seed(0))
    x = sample(d, wrong, shape, sampler="ddim", steps=50, x_init=noise)
    assert bool((_std_ratio(x, noise) < 0.7).all())


def test_ddim_eta_one_all_steps_equals_ddpm():
    d = GaussianDiffusion(DiffusionConfig(prediction="epsilon", num_train_steps=100))
    net = gaussian_oracle(d)
    a = sample(d, net, (64, 2, 3), sampler="ddpm", generator=torch.Generator().manual_seed(3))
    b = sample(
        d,
        net,
        (64, 2, 3),
        sampler="ddim",
        steps=100,
        eta=1.0,
        generator=torch.Generator().manual_seed(3),
    )
    assert torch.allclose(a, b, atol=1e-4)


def test_determinism_same_seed_same_samples():
    d = GaussianDiffusion(DiffusionConfig(num_train_steps=50))
    net = gaussian_oracle(d)
    a = sample(d, net, (8, 3, 3), generator=torch.Generator().manual_seed(7))
    b = sample(d, net, (8, 3, 3), generator=torch.Generator().manual_seed(7))
    c = sample(d, net, (8, 3, 3), generator=torch.Generator().manual_seed(8))
    assert torch.equal(a, b) and not torch.allclose(a, c)


def test_sample_rejects_bad_arguments():
    d = GaussianDiffusion(DiffusionConfig(num_train_steps=50))
    net = gaussian_oracle(d)
    with pytest.raises(GenerativeConfigError):
        sample(d, net, (2, 3, 3), sampler="euler")
    with pytest.raises(GenerativeConfigError):
        sample(d, net, (2, 3, 3), sampler="ddim", steps=51)
    with pytest.raises(GenerativeConfigError):
        sample(d, net, (2, 3, 3), x_init=torch.zeros(2, 3, 4))


# ---------------------------------------------------------------------------- callbacks
def test_impute_clean_and_clamp_keep_prefix():
    d = GaussianDiffusion(DiffusionConfig(prediction="x0", num_train_steps=100))
    net = gaussian_oracle(d)
    values = torch.full((1, 6, 3), 5.0)
    known = torch.zeros(1, 6, 1, dtype=torch.bool)
    known[:, :2] = True
    x = sample(
        d,
        net,
        (16, 6, 3),
        sampler="ddpm",
        callback=impute_clean(values, known),
        generator=torch.Generator().manual_seed(0),
    )
    # DiffH2O eq. 5: last step returns the imputed x0 estimate (up to float rounding)
    assert torch.allclose(x[:, :2], torch.full_like(x[:, :2], 5.0), atol=1e-4)
    assert (x[:, 2:] - 5.0).abs().min() > 0  # the rest is generated
    x = sample(
        d,
        net,
        (16, 6, 3),
        sampler="ddim",
        steps=20,
        callback=hard_clamp(values, known),
        generator=torch.Generator().manual_seed(0),
    )
    assert torch.equal(x[:, :2], torch.full_like(x[:, :2], 5.0))


def test_callback_sees_every_step_in_order():
    d = GaussianDiffusion(DiffusionConfig(num_train_steps=100))
    seen = []

    def cb(state):
        seen.append((state.phase, state.step, state.info.get("t_int")))
        if state.phase == "post":
            assert state.x_clean is not None and "eps" in state.info
        return None

    sample(d, gaussian_oracle(d), (2, 2, 3), sampler="ddim", steps=10, callback=cb)
    ts = respaced_timesteps(100, 10, "leading")  # default for epsilon models
    assert ts[0] == 90 and ts[-1] == 0
    expected = [(p, i, t) for i, t in enumerate(ts) for p in ("pre", "post")]
    assert seen == expected + [("final", 10, None)]


def test_bad_callback_return_raises():
    d = GaussianDiffusion(DiffusionConfig(num_train_steps=20))

    def cb(state):
        return StepUpdate(x=state.x) if state.phase == "post" else None

    with pytest.raises(GenerativeConfigError):
        sample(d, gaussian_oracle(d), (2, 2, 3), callback=cb)


@pytest.mark.parametrize("through_network", [True, False])
def test_gradient_guidance_pulls_towards_goal(through_network):
    """DiffH2O eqs. 2/6: guiding the last frame to a target moves samples there."""
    d = GaussianDiffusion(DiffusionConfig(prediction="epsilon", num_train_steps=100))
    net = gaussian_oracle(d)
    target = torch.tensor([3.0, 2.0, -4.0])

    def goal(x_clean):
        return ((x_clean[:, -1] - target) ** 2).sum(-1)

    shape = (256, 4, 3)
    plain = sample(d, net, shape, sampler="ddpm", generator=torch.Generator().manual_seed(0))
    cb = gradient_guidance(goal, scale=2.0, through_network=through_network)
    guided = sample(
        d, net, shape, sampler="ddpm", callback=cb, generator=torch.Generator().manual_seed(0)
    )
    err_plain = goal(plain).mean().item()
    err_guided = goal(guided).mean().item()
    assert err_guided < 0.3 * err_plain
    # frames without a goal stay (close to) the data distribution: guidance is local here
    assert guided[:, 0].mean(0).sub(MU).abs().max() < 0.3
    # composing with an identity callback gives the same result
    again = sample(
        d,
        net,
        shape,
        sampler="ddpm",
        callback=compose(cb, lambda s: None),
        generator=torch.Generator().manual_seed(0),
    )
    assert torch.allclose(again, guided, atol=1e-5)


# ---------------------------------------------------------------------------- learning
class ToyDenoiser(nn.Module):
    """Tiny MLP for (B, 1, 2) states; time enters as (t, sin, cos) features."""

    def __init__(self, width: int = 128) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(2 + 7, width),
            nn.SiLU(),
            nn.Linear(width, width),
            nn.SiLU(),
            nn.Linear(width, width),
            nn.SiLU(),
            nn.Linear(width, 2),
        )

    def forward(self, x, t, cond):
        f = torch.tensor([1.0, 2.0, 4.0]) * math.pi
        tt = t.view(-1, 1).to(x.dtype)
        feats = torch.cat([tt, torch.sin(tt * f), torch.cos(tt * f)], dim=1)
        return self.net(torch.cat([x[:, 0], feats], dim=1)).unsqueeze(1)


def four_blobs(n: int, generator: torch.Generator) -> torch.Tensor:
    centers = torch.tensor([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])
    idx = torch.randint(0, 4, (n,), generator=generator)
    return (centers[idx] + 0.15 * torch.randn(n, 2, generator=generator)).unsqueeze(1)


@pytest.mark.parametrize(
    "prediction,sampler,steps",
    [("epsilon", "ddpm", None), ("x0", "ddim", 50)],  # DiffH2O grasp / interaction settings
)
def test_tiny_denoiser_learns_four_blobs(prediction, sampler, steps):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    d = GaussianDiffusion(DiffusionConfig(prediction=prediction))
    net = ToyDenoiser()
    data = four_blobs(2000, torch.Generator().manual_seed(123))

    def swd():
        with torch.no_grad():
            x = sample(
                d,
                net,
                (2000, 1, 2),
                sampler=sampler,
                steps=steps,
                generator=torch.Generator().manual_seed(5),
            )
        return sliced_wasserstein(x, data, generator=torch.Generator().manual_seed(0))

    before = swd()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(600):
        loss, _ = d.training_loss(net, four_blobs(512, g), None, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = swd()
    # data vs. data is ~0.02; untrained: ~6e3 (eps) / ~0.9 (x0); trained: ~0.09 for both
    assert after < 0.35 * before and after < 0.25, (before, after)


# ---------------------------------------------------------------------------- metrics
def test_wasserstein_1d_matches_scipy():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(500, 1, generator=g), 0.5 + 2 * torch.randn(500, 1, generator=g)
    ours = wasserstein_1d(a.double(), b.double()).item()
    assert ours == pytest.approx(scipy.stats.wasserstein_distance(a[:, 0], b[:, 0]), rel=1e-9)
    c = torch.randn(300, 1, generator=g).double()
    approx = wasserstein_1d(a.double(), c).item()
    assert approx == pytest.approx(scipy.stats.wasserstein_distance(a[:, 0], c[:, 0]), abs=0.02)
    assert sliced_wasserstein(a, a) == 0.0
