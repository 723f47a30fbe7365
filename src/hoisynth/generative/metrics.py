"""Distances between two sample sets, used to check that a generative model learned something."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from hoisynth.errors import GenerativeConfigError


def _flat(a: torch.Tensor) -> torch.Tensor:
    a = torch.as_tensor(a)
    if a.dim() < 2:
        raise GenerativeConfigError(f"samples must be (N, ...), got shape {tuple(a.shape)}")
    return a.reshape(a.shape[0], -1).to(torch.float64)


def wasserstein_1d(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """W1 distance between empirical 1-D distributions along dim 0.

    ``a``: (N, P), ``b``: (M, P) -> (P,). Equal sizes compare sorted samples; otherwise both
    quantile functions are evaluated at ``(i + 0.5) / max(N, M)``.
    """
    n, m = a.shape[0], b.shape[0]
    if n == m:
        return (a.sort(dim=0).values - b.sort(dim=0).values).abs().mean(dim=0)
    k = max(n, m)
    q = (torch.arange(k, dtype=a.dtype, device=a.device) + 0.5) / k
    return (torch.quantile(a, q, dim=0) - torch.quantile(b, q, dim=0)).abs().mean(dim=0)


def sliced_wasserstein(
    a: torch.Tensor,
    b: torch.Tensor,
    num_projections: int = 256,
    generator: torch.Generator | None = None,
) -> float:
    """Sliced W1 distance: mean over random unit directions of the 1-D W1 of the projections.

    Args:
        a: (N, ...) samples; b: (M, ...) samples with the same trailing size.
        num_projections: number of random directions.
        generator: RNG for the directions (fix it for reproducible numbers).
    """
    fa, fb = _flat(a), _flat(b)
    if fa.shape[1] != fb.shape[1]:
        raise GenerativeConfigError(f"sample sizes differ: {fa.shape[1]} vs {fb.shape[1]} features")
    dirs = torch.randn(fa.shape[1], num_projections, generator=generator, dtype=torch.float64)
    dirs = dirs / dirs.norm(dim=0, keepdim=True)
    return float(wasserstein_1d(fa @ dirs, fb @ dirs).mean())


def mmd_rbf(
    a: torch.Tensor, b: torch.Tensor, bandwidths: Sequence[float] = (0.1, 0.3, 1.0, 3.0)
) -> float:
    """Biased squared MMD with a sum of Gaussian kernels ``exp(-|x - y|^2 / (2 h^2))``."""
    fa, fb = _flat(a), _flat(b)
    x = torch.cat([fa, fb])
    d2 = torch.cdist(x, x).pow(2)
    k = sum(torch.exp(-d2 / (2.0 * h * h)) for h in bandwidths)
    n = fa.shape[0]
    return float(k[:n, :n].mean() + k[n:, n:].mean() - 2.0 * k[:n, n:].mean())


def frame_and_motion(
    x: torch.Tensor, frame_mask: torch.Tensor | None = None, motion_weight: float = 1.0
) -> torch.Tensor:
    """Per pair of consecutive real frames: the frame and its weighted change to the next one.

    A per-frame distance cannot tell smooth motion from noise with the same marginals; the
    frame-to-frame change can, so distances on these pairs score both pose and motion.

    Args:
        x: (B, T, D) motions.
        frame_mask: (B, T) bool, True on real frames (None: all real). A pair counts when both
            of its frames are real.
        motion_weight: factor on the change ``x[t + 1] - x[t]`` (e.g. ~1 / its typical size, so
            that pose and motion weigh alike).

    Returns:
        (N, 2 D): ``[x[b, t], motion_weight * (x[b, t + 1] - x[b, t])]`` for every real pair, in
        batch-major order.
    """
    x = torch.as_tensor(x)
    if x.dim() != 3 or x.shape[1] < 2:
        raise GenerativeConfigError(
            f"motions must be (B, T, D) with T >= 2, got shape {tuple(x.shape)}"
        )
    if frame_mask is None:
        frame_mask = torch.ones(x.shape[:2], dtype=torch.bool, device=x.device)
    if tuple(frame_mask.shape) != tuple(x.shape[:2]):
        raise GenerativeConfigError(
            f"frame_mask must be (B, T) = {tuple(x.shape[:2])}, got {tuple(frame_mask.shape)}"
        )
    m = frame_mask.to(device=x.device, dtype=torch.bool)
    both = m[:, 1:] & m[:, :-1]
    pairs = torch.cat([x[:, :-1], float(motion_weight) * (x[:, 1:] - x[:, :-1])], dim=-1)
    return pairs[both]
