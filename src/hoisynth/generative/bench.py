"""Sampling-speed benchmark: network evaluations and seconds per sequence per sampler.

``hoisynth bench sampling`` runs the same backbone (random weights: speed does not depend on
training) under DDPM-1000, DDIM-50, flow Euler-50 and flow Heun-10, with classifier-free
guidance (conditional and unconditional passes batched), for batch sizes 1 and 32.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from hoisynth.generative.diffusion import DiffusionConfig, GaussianDiffusion
from hoisynth.generative.flow import FlowConfig, FlowMatching
from hoisynth.generative.sampling import sample
from hoisynth.models.conditioning import Condition

#: (label, process kind, sampler, steps)
SAMPLERS: tuple[tuple[str, str, str, int], ...] = (
    ("DDPM-1000", "diffusion", "ddpm", 1000),
    ("DDIM-50", "diffusion", "ddim", 50),
    ("flow Euler-50", "flow", "euler", 50),
    ("flow Heun-10", "flow", "heun", 10),
)


@dataclass
class SamplingRow:
    sampler: str
    batch: int
    network_evaluations: int
    seconds_per_batch: float
    seconds_per_sequence: float
    device: str


class _Counting(torch.nn.Module):
    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net
        self.calls = 0

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: Condition | None) -> torch.Tensor:
        self.calls += 1
        return self.net(x, t, cond)


def run_sampling_benchmark(
    backbone: str = "dit-tiny",
    frames: int = 200,
    feature_dim: int = 117,
    batches: tuple[int, ...] = (1, 32),
    device: str = "cpu",
    samplers: tuple[tuple[str, str, str, int], ...] = SAMPLERS,
) -> list[SamplingRow]:
    """Time each sampler on ``backbone`` (see the module docstring)."""
    from hoisynth.models.registry import build_backbone

    torch.manual_seed(0)
    net = build_backbone(backbone, feature_dim=feature_dim, text_dim=384, object_dim=1024)
    counted = _Counting(net.to(device).eval())
    rows = []
    for label, kind, sampler, steps in samplers:
        process = (
            GaussianDiffusion(
                DiffusionConfig(num_train_steps=max(steps, 1000) if sampler == "ddpm" else 1000)
            )
            if kind == "diffusion"
            else FlowMatching(FlowConfig())
        )
        for batch in batches:
            cond = Condition(
                text_tokens=torch.randn(batch, 16, 384, device=device),
                text_mask=torch.ones(batch, 16, dtype=torch.bool, device=device),
                text_pooled=torch.randn(batch, 384, device=device),
                object_code=torch.rand(batch, 1024, device=device),
                frame_mask=torch.ones(batch, frames, dtype=torch.bool, device=device),
            )
            counted.calls = 0
            gen = torch.Generator(device=device).manual_seed(0)
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            with torch.no_grad():
                sample(
                    process,
                    counted,
                    (batch, frames, feature_dim),
                    cond,
                    sampler=sampler,
                    steps=steps,
                    generator=gen,
                    device=device,
                )
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            seconds = time.perf_counter() - t0
            rows.append(SamplingRow(label, batch, counted.calls, seconds, seconds / batch, device))
    return rows


def format_sampling_table(rows: list[SamplingRow], backbone: str) -> str:
    head = f"backbone {backbone}; NFE = network evaluations (each on the CFG-doubled batch)"
    lines = [
        head,
        f"{'sampler':<15}{'batch':>6}{'NFE':>6}{'s/batch':>10}{'s/sequence':>12}  device",
    ]
    for r in rows:
        lines.append(
            f"{r.sampler:<15}{r.batch:>6}{r.network_evaluations:>6}{r.seconds_per_batch:>10.3f}"
            f"{r.seconds_per_sequence:>12.4f}  {r.device}"
        )
    return "\n".join(lines)
