"""Motion-text contrastive alignment loss (FlowHOI eq. 20, supp. Sec. A; after TMR).

``L_align = (L_t2m + L_m2t) / 2`` with symmetric InfoNCE over a batch: motion and text are
embedded in a shared space (512-d in FlowHOI), L2-normalised, and the cosine-similarity matrix
``S_ij = <m_i, t_j> / temperature`` is scored with cross-entropy against the diagonal, row-wise
(motion -> text) and column-wise (text -> motion).

FlowHOI's components, all reproduced here: a 4-layer transformer motion encoder with a learnable
[CLS] token; a text head that mean-pools frozen token embeddings and projects them with a
two-layer MLP; a learnable temperature initialised at 0.7 and clamped to [0.01, 100] (we learn
``log temperature`` so it stays positive); loss weight ``lambda_align = 0.1``. The components are
used only in training. To shape the generator, feed the network's clean prediction
(``TrainOutput.prediction`` of the process) as the motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from hoisynth.errors import GenerativeConfigError
from hoisynth.models.conditioning import Condition


@dataclass
class AlignmentConfig:
    """Settings of the alignment head.

    Attributes:
        enabled: switch; when False the loss is a constant 0 and no parameters are used.
        embed_dim: shared latent size (FlowHOI: 512).
        d_model, num_layers, num_heads, ff_dim, dropout: motion transformer (FlowHOI: 4 layers).
        text_hidden: hidden width of the two-layer text MLP.
        init_temperature, min_temperature, max_temperature: FlowHOI: 0.7 in [0.01, 100].
        weight: ``lambda_align`` for the total loss (FlowHOI eqs. 21, 26: 0.1).
    """

    enabled: bool = True
    embed_dim: int = 512
    d_model: int = 256
    num_layers: int = 4
    num_heads: int = 4
    ff_dim: int = 512
    dropout: float = 0.1
    text_hidden: int = 512
    init_temperature: float = 0.7
    min_temperature: float = 0.01
    max_temperature: float = 100.0
    weight: float = 0.1

    def __post_init__(self) -> None:
        if not 0 < self.min_temperature <= self.init_temperature <= self.max_temperature:
            raise GenerativeConfigError(
                "alignment temperatures must satisfy 0 < min <= init <= max, got "
                f"{self.min_temperature}, {self.init_temperature}, {self.max_temperature}"
            )
        if self.d_model % self.num_heads != 0:
            raise GenerativeConfigError(
                f"d_model {self.d_model} must be divisible by num_heads {self.num_heads}"
            )


def sinusoidal_positions(length: int, dim: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(length, dim) fixed sinusoidal position codes (Vaswani et al. 2017)."""
    pos = torch.arange(length, device=device, dtype=torch.float32).unsqueeze(1)
    half = dim // 2
    freq = torch.exp(-math.log(10000.0) * torch.arange(half, device=device) / max(half, 1))
    ang = pos * freq
    out = torch.zeros(length, dim, device=device)
    out[:, 0 : 2 * half : 2] = torch.sin(ang)
    out[:, 1 : 2 * half : 2] = torch.cos(ang)
    return out.to(dtype)


class MotionEncoder(nn.Module):
    """Transformer encoder with a learnable [CLS] token: (B, T, D) motion -> (B, E) embedding."""

    def __init__(self, motion_dim: int, config: AlignmentConfig) -> None:
        super().__init__()
        self.inp = nn.Linear(motion_dim, config.d_model)
        self.cls = nn.Parameter(torch.randn(1, 1, config.d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(
            config.d_model,
            config.num_heads,
            config.ff_dim,
            config.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, config.num_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(config.d_model)
        self.proj = nn.Linear(config.d_model, config.embed_dim)

    def forward(self, motion: torch.Tensor, frame_mask: torch.Tensor | None = None) -> torch.Tensor:
        """motion: (B, T, D); frame_mask: (B, T) bool, True on real frames. Returns (B, E)."""
        b, t, _ = motion.shape
        h = self.inp(motion) + sinusoidal_positions(
            t, self.inp.out_features, motion.device, motion.dtype
        )
        h = torch.cat([self.cls.expand(b, -1, -1).to(h.dtype), h], dim=1)
        pad = None
        if frame_mask is not None:
            real = torch.cat(
                [
                    torch.ones(b, 1, dtype=torch.bool, device=motion.device),
                    frame_mask.to(device=motion.device, dtype=torch.bool),
                ],
                dim=1,
            )
            pad = ~real  # PyTorch convention: True = ignore
        h = self.encoder(h, src_key_padding_mask=pad)
        return self.proj(self.norm(h[:, 0]))


class TextProjector(nn.Module):
    """Mean-pool token embeddings (or take a pooled vector) and apply a two-layer MLP."""

    def __init__(self, text_dim: int, config: AlignmentConfig) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(text_dim, config.text_hidden),
            nn.GELU(),
            nn.Linear(config.text_hidden, config.embed_dim),
        )

    def forward(
        self,
        tokens: torch.Tensor | None = None,
        mask: torch.Tensor | None = None,
        pooled: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """tokens: (B, L, Dt) with mask (B, L) True on real tokens, or pooled (B, Dt) -> (B, E)."""
        if tokens is not None:
            if mask is None:
                pooled = tokens.mean(dim=1)
            else:
                m = mask.to(tokens.dtype).unsqueeze(-1)
                pooled = (tokens * m).sum(1) / m.sum(1).clamp(min=1.0)
        if pooled is None:
            raise GenerativeConfigError(
                "alignment needs text_tokens or text_pooled in the condition"
            )
        return self.mlp(pooled)


def info_nce(
    motion_emb: torch.Tensor, text_emb: torch.Tensor, temperature: torch.Tensor | float
) -> tuple[torch.Tensor, dict[str, float]]:
    """Symmetric InfoNCE, FlowHOI eq. 20: ``(L_t2m + L_m2t) / 2``.

    Args:
        motion_emb, text_emb: (B, E) paired embeddings (normalised here).
        temperature: scalar ``> 0``; logits are ``cos_sim / temperature``.

    Returns:
        ``(loss, {"loss_m2t", "loss_t2m"})``.
    """
    m = F.normalize(motion_emb, dim=-1)
    t = F.normalize(text_emb, dim=-1)
    logits = m @ t.T / temperature
    target = torch.arange(logits.shape[0], device=logits.device)
    l_m2t = F.cross_entropy(logits, target)
    l_t2m = F.cross_entropy(logits.T, target)
    loss = 0.5 * (l_t2m + l_m2t)
    return loss, {"loss_m2t": float(l_m2t.detach()), "loss_t2m": float(l_t2m.detach())}


@dataclass
class AlignmentOutput:
    """loss: scalar; logs: floats; motion_emb / text_emb: (B, E) (None when disabled)."""

    loss: torch.Tensor
    logs: dict[str, float]
    motion_emb: torch.Tensor | None = None
    text_emb: torch.Tensor | None = None


class MotionTextAlignment(nn.Module):
    """Motion encoder + text head + learnable temperature; ``forward`` gives ``L_align``.

    Args:
        motion_dim: per-frame feature size D of the motions.
        text_dim: size of the text token / pooled embeddings.
        config: :class:`AlignmentConfig`.
    """

    def __init__(self, motion_dim: int, text_dim: int, config: AlignmentConfig | None = None):
        super().__init__()
        self.config = config or AlignmentConfig()
        self.motion_encoder = MotionEncoder(motion_dim, self.config)
        self.text_projector = TextProjector(text_dim, self.config)
        self.log_temperature = nn.Parameter(
            torch.tensor(math.log(self.config.init_temperature), dtype=torch.float32)
        )

    @property
    def temperature(self) -> torch.Tensor:
        """``exp(log_temperature)`` clamped to ``[min_temperature, max_temperature]``."""
        c = self.config
        return self.log_temperature.exp().clamp(c.min_temperature, c.max_temperature)

    def embed_motion(self, motion: torch.Tensor, frame_mask: torch.Tensor | None = None):
        return self.motion_encoder(motion, frame_mask)

    def embed_text(self, cond: Condition) -> torch.Tensor:
        return self.text_projector(cond.text_tokens, cond.text_mask, cond.text_pooled)

    def forward(self, motion: torch.Tensor, cond: Condition) -> AlignmentOutput:
        """motion: (B, T, D) (prediction or data); cond: its text (and frame_mask)."""
        if not self.config.enabled:
            zero = torch.zeros((), device=motion.device, dtype=motion.dtype)
            return AlignmentOutput(zero, {"loss_align": 0.0})
        m = self.embed_motion(motion, cond.frame_mask)
        t = self.embed_text(cond)
        loss, logs = info_nce(m, t, self.temperature)
        logs = dict(
            logs, loss_align=float(loss.detach()), temperature=float(self.temperature.detach())
        )
        return AlignmentOutput(loss, logs, m, t)
