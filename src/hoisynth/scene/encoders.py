"""Swappable scene encoders: SceneBatch -> local tokens (cross-attention) + a global vector (AdaLN).

Three variants (:func:`build_scene_encoder`), all returning a :class:`SceneEncoding`:

- ``"none"``: no scene (no tokens, no vector): the model sees only its learned nulls;
- ``"pointnet"``: a PointNet (Qi et al. 2017): a shared per-point MLP on
  [xyz, geometric features, projected semantic features] and a masked max-pool, one vector used
  both as the single cross-attention token and as the AdaLN vector;
- ``"fused"``: FlowHOI's design (Sec. IV-C, Supp. A):

  * gated fusion ``F = Phi_e(E) + sigmoid(alpha) * Phi_u(U)`` with a learnable channel gate
    alpha (d_h), started at 0 so the gate opens at 0.5 (Eq. 12-13);
  * Fourier features ``gamma(X) = [X, sin(2^k pi X), cos(2^k pi X)]`` (k < ``fourier_bands``)
    projected to 64 dims, concatenated and projected, ``P = Psi([F, gamma(X)])`` (Eq. 14);
  * a Perceiver bottleneck: K learnable latent queries Q0 cross-attend to P (masked) and then run
    ``perceiver_layers`` self-attention blocks -> ``S_local`` (B, K, d_s) (Eq. 15);
  * the 48x48x24 occupancy grid cut into 8x8x4 patches (6x6x6 = 216), a class token and learned
    positions, ``vit_layers`` transformer blocks -> ``S_global`` = the class token (Eq. 16).

The paper's "bidirectional cross-attention" fusion (Supp. A) is not implemented; the gated fusion
of the main text is. Sizes are CPU-sized by default (d_s = 128, K = 32).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from hoisynth.scene.features import GEOM_DIM, VOXEL_SHAPE, SceneBatch, gather_labels
from hoisynth.scene.format import SceneError

ENCODERS = ("none", "pointnet", "fused")


@dataclass
class SceneEncoding:
    """tokens (B, K, token_dim) and mask (B, K) for cross-attention, vector (B, global_dim) for
    AdaLN; None where the encoder gives none."""

    tokens: torch.Tensor | None = None
    mask: torch.Tensor | None = None
    vector: torch.Tensor | None = None


@dataclass
class SceneEncoderConfig:
    """Sizes of a scene encoder (``kind`` picks the variant)."""

    kind: str = "fused"
    semantic_dim: int = 384
    geom_dim: int = GEOM_DIM
    hidden_dim: int = 128  # d_h
    token_dim: int = 128  # d_s
    num_tokens: int = 32  # K
    num_heads: int = 4
    fourier_bands: int = 6
    fourier_dim: int = 64
    perceiver_layers: int = 1
    vit_layers: int = 2
    patch: tuple[int, int, int] = (8, 8, 4)
    voxel_shape: tuple[int, int, int] = VOXEL_SHAPE

    def __post_init__(self) -> None:
        if self.kind not in ENCODERS:
            raise SceneError(
                f"unknown scene encoder {self.kind!r}; choose one of {', '.join(ENCODERS)}"
            )
        self.patch = tuple(int(v) for v in self.patch)
        self.voxel_shape = tuple(int(v) for v in self.voxel_shape)
        if any(s % p for s, p in zip(self.voxel_shape, self.patch, strict=True)):
            raise SceneError(
                f"voxel grid {self.voxel_shape} is not divisible into patches {self.patch}"
            )

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


class SceneEncoder(nn.Module):
    """Base: ``forward(batch) -> SceneEncoding``; ``token_dim`` / ``global_dim`` (0 = none)."""

    token_dim: int = 0
    global_dim: int = 0

    def __init__(self, config: SceneEncoderConfig) -> None:
        super().__init__()
        self.config = config


class NoSceneEncoder(SceneEncoder):
    def forward(self, batch: SceneBatch | None) -> SceneEncoding:  # no scene: batch unused
        return SceneEncoding()


def _masked_max(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return x.masked_fill(~mask[..., None], float("-inf")).max(dim=1).values


class PointNetSceneEncoder(SceneEncoder):
    def __init__(self, config: SceneEncoderConfig) -> None:
        super().__init__(config)
        c = config
        self.token_dim = self.global_dim = c.token_dim
        self.sem = nn.Linear(c.semantic_dim, 32)
        self.mlp = nn.Sequential(
            nn.Linear(3 + c.geom_dim + 32, c.hidden_dim),
            nn.ReLU(),
            nn.Linear(c.hidden_dim, c.hidden_dim),
            nn.ReLU(),
            nn.Linear(c.hidden_dim, c.token_dim),
        )
        self.out = nn.LayerNorm(c.token_dim)

    def forward(self, batch: SceneBatch) -> SceneEncoding:
        sem = gather_labels(self.sem(batch.label_emb), batch.label)
        feats = torch.cat([batch.xyz, batch.geom, sem], dim=-1)
        g = self.out(_masked_max(self.mlp(feats), batch.mask))
        return SceneEncoding(
            g[:, None], torch.ones(len(g), 1, dtype=torch.bool, device=g.device), g
        )


class FourierFeatures(nn.Module):
    """gamma(X): [X, sin(2^k pi X), cos(2^k pi X)], k < bands, projected to ``out_dim``."""

    def __init__(self, bands: int, out_dim: int) -> None:
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(bands)) * math.pi, persistent=False)
        self.proj = nn.Linear(3 + 6 * bands, out_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = x[..., None] * self.freqs
        return self.proj(torch.cat([x, a.sin().flatten(-2), a.cos().flatten(-2)], dim=-1))


class _Block(nn.Module):
    """Pre-norm attention block: queries attend to keys/values (self-attention when kv is None)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.ln_q, self.ln_kv, self.ln_ff = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))

    def forward(
        self, q: torch.Tensor, kv: torch.Tensor | None = None, key_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        y = self.ln_q(q)
        k = y if kv is None else self.ln_kv(kv)
        pad = None if key_mask is None else ~key_mask
        q = q + self.attn(y, k, k, key_padding_mask=pad, need_weights=False)[0]
        return q + self.ff(self.ln_ff(q))


class FusedSceneEncoder(SceneEncoder):
    def __init__(self, config: SceneEncoderConfig) -> None:
        super().__init__(config)
        c = config
        self.token_dim = self.global_dim = c.token_dim
        self.phi_e = nn.Linear(c.geom_dim, c.hidden_dim)
        self.phi_u = nn.Linear(c.semantic_dim, c.hidden_dim)
        self.alpha = nn.Parameter(torch.zeros(c.hidden_dim))
        self.fourier = FourierFeatures(c.fourier_bands, c.fourier_dim)
        self.psi = nn.Linear(c.hidden_dim + c.fourier_dim, c.token_dim)
        self.latents = nn.Parameter(torch.randn(c.num_tokens, c.token_dim) * 0.02)
        self.cross = _Block(c.token_dim, c.num_heads)
        self.self_blocks = nn.ModuleList(
            _Block(c.token_dim, c.num_heads) for _ in range(c.perceiver_layers)
        )
        # Patch embedding: a linear map of each 8x8x4 block (= Conv3d with stride = kernel,
        # written as reshape + Linear, which is several times faster on CPU, backward included).
        self.patch = nn.Linear(math.prod(c.patch), c.token_dim)
        n_patches = math.prod(s // p for s, p in zip(c.voxel_shape, c.patch, strict=True))
        self.cls = nn.Parameter(torch.zeros(1, 1, c.token_dim))
        self.pos = nn.Parameter(torch.randn(n_patches + 1, c.token_dim) * 0.02)
        self.vit = nn.ModuleList(_Block(c.token_dim, c.num_heads) for _ in range(c.vit_layers))
        self.out_local = nn.LayerNorm(c.token_dim)
        self.out_global = nn.LayerNorm(c.token_dim)

    def fuse(self, batch: SceneBatch) -> torch.Tensor:
        """F = Phi_e(E) + sigmoid(alpha) * Phi_u(U), (B, N, d_h)."""
        u = gather_labels(
            self.phi_u(batch.label_emb), batch.label
        )  # Phi_u per label, then gathered
        return self.phi_e(batch.geom) + torch.sigmoid(self.alpha) * u

    def patches(self, voxels: torch.Tensor) -> torch.Tensor:
        """(B, X, Y, Z) -> (B, P, px*py*pz) non-overlapping blocks, x-major."""
        (px, py, pz), (sx, sy, sz) = self.config.patch, self.config.voxel_shape
        b = voxels.shape[0]
        v = voxels.reshape(b, sx // px, px, sy // py, py, sz // pz, pz)
        return v.permute(0, 1, 3, 5, 2, 4, 6).reshape(b, -1, px * py * pz)

    def forward(self, batch: SceneBatch) -> SceneEncoding:
        if tuple(batch.voxels.shape[1:]) != self.config.voxel_shape:
            raise SceneError(
                f"voxel grid {tuple(batch.voxels.shape[1:])} does not fit the encoder's "
                f"{self.config.voxel_shape}; prepare the scene with the same grid"
            )
        p = self.psi(torch.cat([self.fuse(batch), self.fourier(batch.xyz)], dim=-1))
        lat = self.latents.expand(len(p), -1, -1)
        lat = self.cross(lat, p, batch.mask)
        for blk in self.self_blocks:
            lat = blk(lat)
        v = self.patch(self.patches(batch.voxels))
        v = torch.cat([self.cls.expand(len(v), -1, -1), v], dim=1) + self.pos
        for blk in self.vit:
            v = blk(v)
        tokens = self.out_local(lat)
        mask = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
        return SceneEncoding(tokens, mask, self.out_global(v[:, 0]))


def build_scene_encoder(kind: str | SceneEncoderConfig = "fused", **overrides: Any) -> SceneEncoder:
    """A scene encoder by name (``none``, ``pointnet``, ``fused``) or config."""
    config = (
        kind if isinstance(kind, SceneEncoderConfig) else SceneEncoderConfig(kind=kind, **overrides)
    )
    cls = {"none": NoSceneEncoder, "pointnet": PointNetSceneEncoder, "fused": FusedSceneEncoder}
    return cls[config.kind](config)
