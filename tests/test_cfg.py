"""Classifier-free guidance: formula, one doubled-batch call per step, condition dropout."""

from __future__ import annotations

import pytest
import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.generative import (
    DEFAULT_GUIDANCE_SCALE,
    DiffusionConfig,
    FlowMatching,
    GaussianDiffusion,
    GuidedDenoiser,
    cfg_denoise,
    condition_dropout,
    sample,
)
from hoisynth.models.conditioning import Condition


class ToyCondNet:
    """Output = x + 1 for conditional rows, x - 2 for dropped rows; records every call."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, torch.Tensor]] = []

    def __call__(self, x, t, cond):
        drop = cond.drop if cond is not None and cond.drop is not None else None
        self.calls.append((x.shape[0], None if drop is None else drop.clone()))
        if drop is None:
            return x + 1.0
        return torch.where(drop.view(-1, 1, 1), x - 2.0, x + 1.0)


def _cond(b: int) -> Condition:
    return Condition(text_pooled=torch.randn(b, 4, generator=torch.Generator().manual_seed(0)))


def test_default_scale_is_flowhoi():
    assert DEFAULT_GUIDANCE_SCALE == 2.5


@pytest.mark.parametrize("scale", [2.5, 0.5, 4.0])
def test_cfg_formula_single_doubled_call(scale):
    net = ToyCondNet()
    x = torch.randn(3, 5, 2)
    t = torch.full((3,), 0.4)
    out = cfg_denoise(net, x, t, _cond(3), scale)
    c, u = x + 1.0, x - 2.0
    assert torch.allclose(out, u + scale * (c - u))
    assert len(net.calls) == 1
    batch, drop = net.calls[0]
    assert batch == 6 and drop.tolist() == [False] * 3 + [True] * 3


def test_cfg_scale_one_zero_and_none_use_single_batch():
    x = torch.randn(2, 3, 2)
    t = torch.full((2,), 0.1)
    for scale, expected in ((1.0, x + 1.0), (0.0, x - 2.0)):
        net = ToyCondNet()
        assert torch.allclose(cfg_denoise(net, x, t, _cond(2), scale), expected)
        assert [b for b, _ in net.calls] == [2]
    net = ToyCondNet()
    assert torch.allclose(GuidedDenoiser(net)(x, t, None), x + 1.0)
    assert [b for b, _ in net.calls] == [2]


@pytest.mark.parametrize(
    "process,sampler,steps",
    [
        (GaussianDiffusion(DiffusionConfig(num_train_steps=40, prediction="x0")), "ddim", 7),
        (GaussianDiffusion(DiffusionConfig(num_train_steps=40, prediction="x0")), "ddpm", None),
        (FlowMatching(), "euler", 9),
    ],
)
def test_sampler_calls_network_once_per_step_with_doubled_batch(process, sampler, steps):
    net = ToyCondNet()
    sample(
        process,
        net,
        (3, 4, 2),
        _cond(3),
        sampler=sampler,
        steps=steps,
        generator=torch.Generator().manual_seed(0),
    )
    expected_steps = steps if steps is not None else 40
    assert len(net.calls) == expected_steps
    assert all(b == 6 for b, _ in net.calls)


def test_sampler_uses_guided_output():
    """One Euler step of an x-prediction flow from tau = 0 lands on the guided clean estimate."""
    f = FlowMatching()
    net = ToyCondNet()
    z = torch.randn(2, 3, 2, generator=torch.Generator().manual_seed(1))
    x = sample(f, net, (2, 3, 2), _cond(2), sampler="euler", steps=1, x_init=z, guidance_scale=2.5)
    guided = (z - 2.0) + 2.5 * 3.0  # uncond + s (cond - uncond)
    # Euler from tau = 0 to 1: x + (x_hat - (1 - s) x) / 1 = x_hat + s x
    assert torch.allclose(x, guided + 1e-4 * z, atol=1e-6)


def test_condition_dropout_rate_determinism_and_or():
    b = 20000
    cond = _cond(b)
    a = condition_dropout(cond, 0.1, torch.Generator().manual_seed(3))
    again = condition_dropout(cond, 0.1, torch.Generator().manual_seed(3))
    assert a.drop.dtype == torch.bool and a.drop.shape == (b,)
    assert torch.equal(a.drop, again.drop)
    assert abs(a.drop.float().mean().item() - 0.1) < 0.01
    assert torch.equal(a.text_pooled, cond.text_pooled)  # other fields untouched
    pre = torch.zeros(b, dtype=torch.bool)
    pre[:5] = True
    kept = condition_dropout(cond.with_drop(pre), 0.0)
    assert torch.equal(kept.drop, pre)
    assert bool(condition_dropout(cond, 1.0).drop.all())
    with pytest.raises(GenerativeConfigError):
        condition_dropout(cond, 1.5)
    with pytest.raises(GenerativeConfigError):
        condition_dropout(Condition(), 0.1)
