"""Extras of the generative core: clean-estimate clamping and the sampling benchmark."""

from __future__ import annotations

import torch

from hoisynth.generative.diffusion import DiffusionConfig, GaussianDiffusion
from hoisynth.generative.sampling import sample


def test_clip_x0_bounds_the_clean_estimate() -> None:
    def net(x, t, cond):  # an x0 model that always predicts 100
        return torch.full_like(x, 100.0)

    shape = (2, 5, 3)
    gen = torch.Generator().manual_seed(0)
    free = GaussianDiffusion(DiffusionConfig(num_train_steps=50, prediction="x0"))
    clipped = GaussianDiffusion(DiffusionConfig(num_train_steps=50, prediction="x0", clip_x0=2.0))
    a = sample(free, net, shape, sampler="ddim", steps=10, generator=gen)
    b = sample(
        clipped, net, shape, sampler="ddim", steps=10, generator=torch.Generator().manual_seed(0)
    )
    # Deterministic DDIM ends on the clean estimate: 100 without the clamp, exactly 2 with it.
    torch.testing.assert_close(a, torch.full(shape, 100.0), rtol=0, atol=1e-3)
    torch.testing.assert_close(b, torch.full(shape, 2.0), rtol=0, atol=1e-4)


def test_sampling_benchmark_counts_network_evaluations() -> None:
    from hoisynth.generative.bench import run_sampling_benchmark

    samplers = (("DDIM-5", "diffusion", "ddim", 5), ("Heun-3", "flow", "heun", 3))
    rows = run_sampling_benchmark("transformer-tiny", frames=8, batches=(1, 2), samplers=samplers)
    nfe = {(r.sampler, r.batch): r.network_evaluations for r in rows}
    # One (CFG-batched) call per DDIM step; Heun: 2 per step except the last (Euler).
    assert nfe[("DDIM-5", 1)] == nfe[("DDIM-5", 2)] == 5
    assert nfe[("Heun-3", 1)] == 5
    assert all(r.seconds_per_sequence > 0 for r in rows)
