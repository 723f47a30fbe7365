"""MDM-style encoder-only transformer denoiser (DiffH2O's transformer backbone).

DiffH2O Sec. 5.4.1 / Supp. Sec. A evaluate "a transformer backbone as proposed in MDM [Tevet et
al. 2023]" next to the UNet. The layout here: per-frame linear input projection to width d, the
condition (time + pooled text + object code + extra) as prefix token(s), fixed sinusoidal
positional encoding over prefix + frames, a post-norm ``nn.TransformerEncoder`` with a key
padding mask from ``cond.frame_mask``, and a linear output projection of the frame tokens.
Default sizes are MDM's (d=512, d_ff=1024, 8 layers, 4 heads, dropout 0.1, GELU).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from hoisynth.errors import ModelConfigError
from hoisynth.models.conditioning import Condition
from hoisynth.models.embeddings import (
    ConditionEncoder,
    TimestepEmbedding,
    check_attention_config,
    check_motion,
    frame_mask_of,
    sinusoidal_positions,
)


@dataclass
class TransformerConfig:
    """Sizes of a :class:`TransformerDenoiser`.

    Attributes:
        feature_dim: D, per-frame motion feature width.
        text_dim: width of ``cond.text_pooled`` (0 = no text).
        object_dim: width of ``cond.object_code`` (0 = no object).
        extra_dim: width of ``cond.extra`` (0 = unused).
        dim: model width d.
        ff_dim: feed-forward width.
        num_layers: encoder layers.
        num_heads: attention heads.
        dropout: dropout inside the encoder and on the positional encoding.
        separate_prefix_tokens: one prefix token per stream (time, text, object, extra) instead
            of MDM's single token holding their sum.
        time_freq_dim: width of the sinusoidal time features.
    """

    feature_dim: int
    text_dim: int
    object_dim: int
    extra_dim: int = 0
    dim: int = 512
    ff_dim: int = 1024
    num_layers: int = 8
    num_heads: int = 4
    dropout: float = 0.1
    separate_prefix_tokens: bool = False
    time_freq_dim: int = 256

    def __post_init__(self) -> None:
        check_attention_config(
            "transformer", self.feature_dim, self.dim, self.ff_dim, self.num_layers, self.num_heads
        )


class TransformerDenoiser(nn.Module):
    """``net(x (B, T, D), t (B,), cond) -> (B, T, D)``; outputs on padded frames are 0.

    Uses ``cond.text_pooled``, ``cond.object_code``, ``cond.extra`` (each with a learned null),
    ``cond.frame_mask`` (key padding mask) and ``cond.drop``; text tokens are not used.
    """

    kind = "transformer"
    #: Real frames' outputs do not depend on padded frames (self-attention masks padded keys,
    #: every other layer is per frame), so a sampler may drop the padding altogether.
    padding_free = True

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.time_embed = TimestepEmbedding(cfg.dim, cfg.time_freq_dim)
        self.cond_encoder = ConditionEncoder(
            cfg.dim, cfg.text_dim, cfg.object_dim, cfg.extra_dim, use_pooled_text=True
        )
        self.input_proj = nn.Linear(cfg.feature_dim, cfg.dim)
        self.pos_dropout = nn.Dropout(cfg.dropout)
        layer = nn.TransformerEncoderLayer(
            cfg.dim,
            cfg.num_heads,
            cfg.ff_dim,
            cfg.dropout,
            activation="gelu",
            batch_first=True,
        )
        # Nested tensors would change numerics between masked and unmasked batches.
        self.encoder = nn.TransformerEncoder(layer, cfg.num_layers, enable_nested_tensor=False)
        self.output_proj = nn.Linear(cfg.dim, cfg.feature_dim)

    def prefix_tokens(self, t: torch.Tensor, cond: Condition | None) -> torch.Tensor:
        """(B, P, d) condition tokens: P = 1 (sum) or 1 + number of condition streams."""
        emb = self.time_embed(t)
        enc = self.cond_encoder(cond, t.shape[0], t.device)
        if self.config.separate_prefix_tokens:
            return torch.stack([emb, *enc.vectors.values()], dim=1)
        return (emb + enc.summed(emb))[:, None]

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: Condition | None = None):
        """x (B, T, D) noisy motion, t (B,) in [0, 1] -> (B, T, D)."""
        check_motion(x, self.config.feature_dim)
        b, length, _ = x.shape
        if t.shape != (b,):
            raise ModelConfigError(f"t has shape {tuple(t.shape)}, expected ({b},): one per sample")
        frame_mask = frame_mask_of(cond, b, length, x.device)
        prefix = self.prefix_tokens(t, cond).to(x.dtype)
        p = prefix.shape[1]
        seq = torch.cat([prefix, self.input_proj(x)], dim=1)
        seq = self.pos_dropout(seq + sinusoidal_positions(p + length, self.config.dim, x.device))
        pad = torch.cat([torch.zeros(b, p, dtype=torch.bool, device=x.device), ~frame_mask], dim=1)
        h = self.encoder(seq, src_key_padding_mask=pad)
        return self.output_proj(h[:, p:]) * frame_mask[..., None].to(x.dtype)
