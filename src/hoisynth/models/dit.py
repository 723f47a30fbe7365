"""Diffusion Transformer with AdaLN-Zero and text cross-attention (FlowHOI's backbone).

FlowHOI Supp. Sec. A: "Both models use a DiT [Peebles & Xie] backbone with pre-norm. The
manipulation model uses d=512, d_ff=1024; the grasping model uses d=256, d_ff=512. Both use L=8
layers and dropout 0.1. Text is encoded by a frozen T5-Large, projected to d and injected via
cross-attention. Object geometry uses BPS encoding, projected to 256-dim and concatenated
per-frame." The global scene token is "injected via AdaLN" and the local scene tokens "via
cross-attention" (Sec. IV-C); here extra token sequences (scene tokens) join the cross-attention
context and a scene vector (``scene_dim``) joins the AdaLN vector (see :class:`ContextTokens` and
:mod:`hoisynth.scene`); ``cond.extra`` (the prompt code) joins the AdaLN vector too.

Each block (pre-norm, AdaLN-Zero)::

    (s1, a1, g1, s2, a2, g2, s3, a3, g3) = Linear(SiLU(c))        # zero-initialised
    h = h + g1 * SelfAttn(LN(h) * (1 + a1) + s1, key mask = frame_mask)
    h = h + g2 * CrossAttn(LN(h) * (1 + a2) + s2, context, key mask = context mask)
    h = h + g3 * MLP(LN(h) * (1 + a3) + s3)

with ``c = TimeEmbed(t) + Linear(extra) [+ Linear(text_pooled)]``. Because every gate starts
at zero, each block is the identity at initialisation, and the zero-initialised final projection
makes the network output exactly 0 (the DiT "AdaLN-Zero" initialisation). The cross-attention is
gated too (PixArt-style blocks leave it ungated) so that the identity property holds for the
whole block.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from hoisynth.errors import ModelConfigError
from hoisynth.models.conditioning import Condition
from hoisynth.models.embeddings import (
    ConditionEncoder,
    NullableTokens,
    NullableVector,
    TimestepEmbedding,
    check_attention_config,
    check_motion,
    frame_mask_of,
    sinusoidal_positions,
)


@dataclass
class DiTConfig:
    """Sizes of a :class:`DiT` (defaults: FlowHOI manipulation model, Supp. Sec. A).

    Attributes:
        feature_dim: D, per-frame motion feature width.
        text_dim: width of the text tokens / pooled text (0 = no text).
        object_dim: width of the object code (BPS distances; 0 = no object).
        extra_dim: width of ``cond.extra`` (0 = unused).
        dim: transformer width d.
        ff_dim: MLP hidden width d_ff.
        num_layers: number of blocks L.
        num_heads: attention heads (d must be divisible by it).
        dropout: dropout on attention weights and MLP/residual branches.
        object_proj_dim: width the object code is projected to before per-frame concatenation.
        time_freq_dim: width of the sinusoidal time features.
        use_pooled_text: also add the pooled text embedding to the AdaLN vector.
        context_dim: width of extra context token sequences (e.g. scene tokens); 0 = none.
        scene_dim: width of a per-sample vector added to the AdaLN vector through its own
            learned projection (FlowHOI's global scene token, ``ContextTokens.vector``);
            0 = none (no parameters, so models without a scene keep their checkpoint keys).
    """

    feature_dim: int
    text_dim: int
    object_dim: int
    extra_dim: int = 0
    dim: int = 512
    ff_dim: int = 1024
    num_layers: int = 8
    num_heads: int = 8
    dropout: float = 0.1
    object_proj_dim: int = 256
    time_freq_dim: int = 256
    use_pooled_text: bool = False
    context_dim: int = 0
    scene_dim: int = 0

    def __post_init__(self) -> None:
        check_attention_config(
            "DiT", self.feature_dim, self.dim, self.ff_dim, self.num_layers, self.num_heads
        )


@dataclass
class ContextTokens:
    """Extra cross-attention tokens (the hook for FlowHOI's scene tokens).

    Attributes:
        tokens: (B, K, context_dim) float, or None for no tokens (the learned null token).
        mask: (B, K) bool, True on real tokens; None means all real.
        vector: (B, scene_dim) float added to the AdaLN vector (the global scene token) or None
            (its learned null).
    """

    tokens: torch.Tensor | None
    mask: torch.Tensor | None = None
    vector: torch.Tensor | None = None


class Attention(nn.Module):
    """Multi-head attention of queries (B, N, dim) over keys/values (B, S, kv_dim).

    ``key_mask`` (B, S) bool marks the keys that may be attended to (True = attend). A row with no
    valid key would produce NaN, so such rows attend to every key instead; their output belongs
    to padding and is discarded by the caller.
    """

    def __init__(self, dim: int, num_heads: int, kv_dim: int | None = None, dropout: float = 0.0):
        super().__init__()
        kv_dim = dim if kv_dim is None else kv_dim
        self.num_heads, self.dropout = num_heads, dropout
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(kv_dim, dim)
        self.v = nn.Linear(kv_dim, dim)
        self.out = nn.Linear(dim, dim)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, -1).transpose(1, 2)

    def forward(
        self, x: torch.Tensor, context: torch.Tensor, key_mask: torch.Tensor | None
    ) -> torch.Tensor:
        q, k, v = self._heads(self.q(x)), self._heads(self.k(context)), self._heads(self.v(context))
        attn_mask = None
        if key_mask is not None:
            key_mask = key_mask | ~key_mask.any(dim=1, keepdim=True)
            attn_mask = key_mask[:, None, None, :]
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=attn_mask, dropout_p=self.dropout if self.training else 0.0
        )
        b, h, n, c = out.shape
        return self.out(out.transpose(1, 2).reshape(b, n, h * c))


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """x (B, N, d) * (1 + scale) + shift with (B, d) modulation."""
    return x * (1.0 + scale[:, None]) + shift[:, None]


class DiTBlock(nn.Module):
    """Pre-norm block: gated self-attention, cross-attention and MLP, all AdaLN-Zero modulated."""

    def __init__(self, dim: int, ff_dim: int, num_heads: int, dropout: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.self_attn = Attention(dim, num_heads, dropout=dropout)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.cross_attn = Attention(dim, num_heads, dropout=dropout)
        self.norm3 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(
            nn.Linear(dim, ff_dim),
            nn.GELU(approximate="tanh"),
            nn.Dropout(dropout),
            nn.Linear(ff_dim, dim),
        )
        self.drop = nn.Dropout(dropout)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 9 * dim))
        # AdaLN-Zero: all shifts, scales and gates start at 0, so the block is the identity.
        nn.init.zeros_(self.modulation[1].weight)
        nn.init.zeros_(self.modulation[1].bias)

    def forward(
        self,
        h: torch.Tensor,
        c: torch.Tensor,
        frame_mask: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
    ) -> torch.Tensor:
        """h (B, T, d), c (B, d), frame_mask (B, T), context (B, S, d), context_mask (B, S)."""
        s1, a1, g1, s2, a2, g2, s3, a3, g3 = self.modulation(c).chunk(9, dim=-1)
        y = _modulate(self.norm1(h), s1, a1)
        h = h + g1[:, None] * self.drop(self.self_attn(y, y, frame_mask))
        y = _modulate(self.norm2(h), s2, a2)
        h = h + g2[:, None] * self.drop(self.cross_attn(y, context, context_mask))
        y = _modulate(self.norm3(h), s3, a3)
        return h + g3[:, None] * self.drop(self.mlp(y))


class FinalLayer(nn.Module):
    """AdaLN-modulated LayerNorm and a zero-initialised projection d -> D."""

    def __init__(self, dim: int, out_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 2 * dim))
        self.proj = nn.Linear(dim, out_dim)
        for layer in (self.modulation[1], self.proj):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, h: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift, scale = self.modulation(c).chunk(2, dim=-1)
        return self.proj(_modulate(self.norm(h), shift, scale))


class DiT(nn.Module):
    """DiT denoiser: ``net(x (B, T, D), t (B,), cond) -> (B, T, D)``.

    Inputs used from ``cond``: ``text_tokens``/``text_mask`` (cross-attention), ``object_code``
    (projected to ``object_proj_dim`` and concatenated to every frame), ``extra`` (AdaLN vector),
    ``text_pooled`` (AdaLN vector, only with ``use_pooled_text``), ``frame_mask`` (self-attention
    key mask; outputs on padded frames are set to 0), ``drop`` (learned null for every stream).
    Extra context tokens come from the ``context`` argument or, when the Condition gains one, a
    ``cond.extra_tokens`` / ``cond.extra_tokens_mask`` pair.
    """

    kind = "dit"
    #: Real frames' outputs do not depend on padded frames (self-attention masks padded keys,
    #: every other layer is per frame), so a sampler may drop the padding altogether.
    padding_free = True

    def __init__(self, config: DiTConfig) -> None:
        super().__init__()
        self.config = cfg = config
        self.time_embed = TimestepEmbedding(cfg.dim, cfg.time_freq_dim)
        self.cond_encoder = ConditionEncoder(
            cfg.dim,
            cfg.text_dim,
            cfg.object_dim,
            cfg.extra_dim,
            use_pooled_text=cfg.use_pooled_text,
            use_text_tokens=True,
            use_object=False,
        )
        # Without any text stream the cross-attention still needs one key: a learned token.
        self.no_text_token = (
            nn.Parameter(torch.randn(cfg.dim) * 0.02)
            if self.cond_encoder.text_tokens is None
            else None
        )
        self.object_embed = (
            NullableVector(cfg.object_dim, cfg.object_proj_dim, "object_code")
            if cfg.object_dim > 0
            else None
        )
        self.context_tokens = (
            NullableTokens(cfg.context_dim, cfg.dim, "extra_tokens")
            if cfg.context_dim > 0
            else None
        )
        self.scene_vector = (
            NullableVector(cfg.scene_dim, cfg.dim, "scene_vector") if cfg.scene_dim > 0 else None
        )
        in_dim = cfg.feature_dim + (cfg.object_proj_dim if self.object_embed is not None else 0)
        self.input_proj = nn.Linear(in_dim, cfg.dim)
        self.blocks = nn.ModuleList(
            DiTBlock(cfg.dim, cfg.ff_dim, cfg.num_heads, cfg.dropout) for _ in range(cfg.num_layers)
        )
        self.final = FinalLayer(cfg.dim, cfg.feature_dim)

    def embed(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        cond: Condition | None,
        context: ContextTokens | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Everything before the blocks.

        Returns h (B, T, d) frame tokens, c (B, d) AdaLN vector, frame_mask (B, T),
        context (B, S, d) cross-attention tokens and context_mask (B, S).
        """
        check_motion(x, self.config.feature_dim)
        b, length, _ = x.shape
        if t.shape != (b,):
            raise ModelConfigError(f"t has shape {tuple(t.shape)}, expected ({b},): one per sample")
        device = x.device
        frame_mask = frame_mask_of(cond, b, length, device)
        enc = self.cond_encoder(cond, b, device)
        c = self.time_embed(t).to(x.dtype)
        c = c + enc.summed(c)
        if self.scene_vector is not None:
            vec = None if context is None else context.vector
            c = c + self.scene_vector(vec, enc.drop).to(c.dtype)
        elif context is not None and context.vector is not None:
            raise ModelConfigError(
                "a scene vector was given but the DiT was built with scene_dim=0; "
                "build it with scene_dim set to the vector width"
            )
        if enc.tokens is not None:
            ctx, ctx_mask = enc.tokens, enc.token_mask
        else:
            ctx = self.no_text_token.expand(b, 1, -1)
            ctx_mask = torch.ones(b, 1, dtype=torch.bool, device=device)
        if self.context_tokens is not None:
            if (
                context is None
                and cond is not None
                and getattr(cond, "extra_tokens", None) is not None
            ):
                context = ContextTokens(cond.extra_tokens, getattr(cond, "extra_tokens_mask", None))
            extra, extra_mask = self.context_tokens(
                None if context is None else context.tokens,
                None if context is None else context.mask,
                enc.drop,
            )
            ctx = torch.cat([ctx, extra], dim=1)
            ctx_mask = torch.cat([ctx_mask, extra_mask], dim=1)
        elif context is not None and context.tokens is not None:
            raise ModelConfigError(
                "context tokens were given but the DiT was built with context_dim=0; "
                "build it with context_dim set to the token width"
            )
        frames = x
        if self.object_embed is not None:
            obj = self.object_embed(None if cond is None else cond.object_code, enc.drop)
            frames = torch.cat([x, obj[:, None, :].expand(b, length, -1).to(x.dtype)], dim=-1)
        h = self.input_proj(frames) + sinusoidal_positions(length, self.config.dim, device)
        return h, c, frame_mask, ctx, ctx_mask

    def forward_blocks(
        self,
        h: torch.Tensor,
        c: torch.Tensor,
        frame_mask: torch.Tensor,
        context: torch.Tensor,
        context_mask: torch.Tensor,
    ) -> torch.Tensor:
        """Run the L blocks on frame tokens h (B, T, d); returns (B, T, d)."""
        for block in self.blocks:
            h = block(h, c, frame_mask, context, context_mask)
        return h

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        cond: Condition | None = None,
        context: ContextTokens | None = None,
    ) -> torch.Tensor:
        """x (B, T, D) noisy motion, t (B,) in [0, 1] -> (B, T, D) (0 on padded frames)."""
        h, c, frame_mask, ctx, ctx_mask = self.embed(x, t, cond, context)
        h = self.forward_blocks(h, c, frame_mask, ctx, ctx_mask)
        return self.final(h, c) * frame_mask[..., None].to(h.dtype)
