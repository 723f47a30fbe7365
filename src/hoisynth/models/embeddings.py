"""Time and condition embeddings shared by every backbone.

* :func:`sinusoidal_embedding` + :class:`TimestepEmbedding`: the diffusion-step encoding of
  DiffH2O Sec. 4.2 / Fig. 6 ("an MLP to encode the time step as in [Dhariwal and Nichol 2021]",
  "the time step is encoded using sinusoidal functions").
* :class:`ConditionEncoder`: turns a :class:`~hoisynth.models.conditioning.Condition` into
  per-stream vectors (pooled text, object code, extra) and a projected text-token sequence.
  Every stream has a learned *null* embedding that replaces it where ``cond.drop[b]`` is True or
  where the stream is absent (``None``), which is what classifier-free guidance needs: the
  unconditional pass is the same network fed the null condition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from hoisynth.errors import ModelConfigError
from hoisynth.models.conditioning import Condition

# Diffusion uses t = step / num_steps in [0, 1]; scaling by 1000 puts the sinusoid frequencies in
# the range they were designed for (integer steps 0..1000 in Dhariwal & Nichol), so neighbouring
# steps of a 50..1000-step schedule get distinguishable codes.
TIME_SCALE = 1000.0


def sinusoidal_embedding(
    t: torch.Tensor, dim: int, max_period: float = 10000.0, scale: float = TIME_SCALE
) -> torch.Tensor:
    """Sinusoidal features of scalar positions/times.

    Args:
        t: (B,) float; for time steps a value in [0, 1] (multiplied by ``scale`` first).
        dim: output width (even or odd; an odd width gets a zero last column).
        max_period: longest wavelength in units of ``scale * t``.
        scale: multiplier applied to ``t``.

    Returns:
        (B, dim) float32 ``[cos(w_k s), sin(w_k s)]`` with ``s = scale * t`` and
        ``w_k = max_period ** (-k / (dim // 2))``.
    """
    half = dim // 2
    freqs = torch.exp(
        -math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half
    )
    args = (t.float() * scale)[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


def sinusoidal_positions(length: int, dim: int, device: torch.device | None = None) -> torch.Tensor:
    """(length, dim) fixed positional encoding of frame indices 0..length-1 (Vaswani et al.)."""
    pos = torch.arange(length, dtype=torch.float32, device=device)
    return sinusoidal_embedding(pos, dim, scale=1.0)


class TimestepEmbedding(nn.Module):
    """t (B,) in [0, 1] -> (B, dim): sinusoidal features followed by Linear-SiLU-Linear."""

    def __init__(self, dim: int, freq_dim: int = 256) -> None:
        super().__init__()
        self.freq_dim = freq_dim
        self.mlp = nn.Sequential(nn.Linear(freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        if t.dim() != 1:
            raise ModelConfigError(
                f"time t must have shape (B,), got {tuple(t.shape)}; pass one value per sample"
            )
        return self.mlp(sinusoidal_embedding(t, self.freq_dim))


def _drop_mask(cond: Condition | None, batch: int, device: torch.device) -> torch.Tensor:
    """(B,) bool: True where the null condition is used (cond=None means all-null)."""
    if cond is None:
        return torch.ones(batch, dtype=torch.bool, device=device)
    if cond.drop is None:
        return torch.zeros(batch, dtype=torch.bool, device=device)
    drop = cond.drop.to(device=device, dtype=torch.bool).reshape(-1)
    if drop.shape[0] != batch:
        raise ModelConfigError(
            f"cond.drop has {drop.shape[0]} entries for a batch of {batch}; "
            "give one bool per sample"
        )
    return drop


def _check_vector(value: torch.Tensor, dim: int, batch: int, name: str) -> None:
    if value.dim() != 2 or value.shape[0] != batch or value.shape[1] != dim:
        raise ModelConfigError(
            f"cond.{name} has shape {tuple(value.shape)}, the network expects ({batch}, {dim}); "
            f"build the backbone with the matching {name} dimension"
        )


class NullableVector(nn.Module):
    """A Linear projection of a per-sample vector with a learned null replacement.

    forward(value (B, in_dim) | None, drop (B,) bool) -> (B, out_dim); rows with ``drop`` True
    (or all rows when ``value`` is None) are the learned null vector, independent of ``value``.
    """

    def __init__(self, in_dim: int, out_dim: int, name: str) -> None:
        super().__init__()
        self.in_dim, self.out_dim, self.name = in_dim, out_dim, name
        self.proj = nn.Linear(in_dim, out_dim)
        # Small random init (not zeros) so the null condition is distinguishable from "no signal".
        self.null = nn.Parameter(torch.randn(out_dim) * 0.02)

    def forward(self, value: torch.Tensor | None, drop: torch.Tensor) -> torch.Tensor:
        batch = drop.shape[0]
        null = self.null.expand(batch, -1)
        if value is None:
            return null
        _check_vector(value, self.in_dim, batch, self.name)
        # Zero the input of dropped rows before projecting so that NaN/inf placeholders in a
        # dropped row cannot leak through 0 * value arithmetic.
        value = torch.where(drop[:, None], torch.zeros_like(value), value)
        return torch.where(drop[:, None], null, self.proj(value.to(self.null.dtype)))


class NullableTokens(nn.Module):
    """Projects a token sequence (B, L, in_dim) to (B, L, out_dim) with a learned null token.

    Dropped rows (and every row when tokens are None) become the null token at position 0 with
    every other position masked out, so their attention output is independent of the text.
    """

    def __init__(self, in_dim: int, out_dim: int, name: str) -> None:
        super().__init__()
        self.in_dim, self.out_dim, self.name = in_dim, out_dim, name
        self.proj = nn.Linear(in_dim, out_dim)
        self.null = nn.Parameter(torch.randn(out_dim) * 0.02)

    def forward(
        self, tokens: torch.Tensor | None, mask: torch.Tensor | None, drop: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns tokens (B, L', out_dim) and mask (B, L') bool (True = attend)."""
        batch = drop.shape[0]
        device = self.null.device
        if tokens is None:
            return (
                self.null.expand(batch, 1, -1),
                torch.ones(batch, 1, dtype=torch.bool, device=device),
            )
        if tokens.dim() != 3 or tokens.shape[0] != batch or tokens.shape[2] != self.in_dim:
            raise ModelConfigError(
                f"cond.{self.name} has shape {tuple(tokens.shape)}, the network expects "
                f"({batch}, L, {self.in_dim}); build the backbone with the matching text dimension"
            )
        length = tokens.shape[1]
        if mask is None:
            mask = torch.ones(batch, length, dtype=torch.bool, device=tokens.device)
        elif mask.shape != tokens.shape[:2]:
            raise ModelConfigError(
                f"text mask has shape {tuple(mask.shape)} but tokens have "
                f"{tuple(tokens.shape[:2])}; "
                "give one bool per token"
            )
        mask = mask.to(torch.bool)
        # Trailing positions that no row attends to (tokenizer padding: MiniLM pads to 128,
        # prompts use ~25) change nothing but cost attention time: cut them. Position 0 stays
        # for the null token of dropped rows.
        used = torch.nonzero(mask.any(dim=0))
        keep = max(int(used[-1, 0]) + 1 if used.numel() else 1, 1)
        if keep < length:
            tokens, mask = tokens[:, :keep], mask[:, :keep]
        # A row whose mask is all False has no text: treat it as dropped (else attention is NaN).
        drop = drop | ~mask.any(dim=1)
        clean = torch.where(drop[:, None, None], torch.zeros_like(tokens), tokens)
        out = self.proj(clean.to(self.null.dtype))
        out = torch.where(drop[:, None, None], self.null.expand_as(out), out)
        first = torch.zeros_like(mask)
        first[:, 0] = True
        mask = torch.where(drop[:, None], first, mask)
        return out, mask


@dataclass
class EncodedCondition:
    """Output of :class:`ConditionEncoder`.

    Attributes:
        vectors: stream name -> (B, dim) embedding (null where dropped); names among
            ``"text_pooled"``, ``"object_code"``, ``"extra"``.
        tokens: (B, L, dim) projected text tokens or None when the token stream is disabled.
        token_mask: (B, L) bool, True where a token may be attended to.
        drop: (B,) bool, the drop mask actually used.
    """

    vectors: dict[str, torch.Tensor] = field(default_factory=dict)
    tokens: torch.Tensor | None = None
    token_mask: torch.Tensor | None = None
    drop: torch.Tensor | None = None

    def summed(self, like: torch.Tensor) -> torch.Tensor:
        """Sum of all vector streams, (B, dim); zeros shaped like ``like`` when there are none."""
        out = torch.zeros_like(like)
        for value in self.vectors.values():
            out = out + value
        return out


class ConditionEncoder(nn.Module):
    """Condition -> per-stream vectors and/or text tokens of width ``dim``, with learned nulls.

    Args:
        dim: output width of every stream.
        text_dim: width of ``cond.text_pooled`` / ``cond.text_tokens`` (0 disables text).
        object_dim: width of ``cond.object_code`` (0 disables it).
        extra_dim: width of ``cond.extra`` (0 disables it).
        use_pooled_text: embed ``cond.text_pooled`` as a vector stream.
        use_text_tokens: project ``cond.text_tokens`` as a token sequence.
        use_object: embed ``cond.object_code`` as a vector stream (a backbone may consume the
            object code its own way and switch this off).
    """

    def __init__(
        self,
        dim: int,
        text_dim: int,
        object_dim: int,
        extra_dim: int = 0,
        *,
        use_pooled_text: bool = True,
        use_text_tokens: bool = False,
        use_object: bool = True,
    ) -> None:
        super().__init__()
        self.dim = dim
        self.vector_streams = nn.ModuleDict()
        if use_pooled_text and text_dim > 0:
            self.vector_streams["text_pooled"] = NullableVector(text_dim, dim, "text_pooled")
        if use_object and object_dim > 0:
            self.vector_streams["object_code"] = NullableVector(object_dim, dim, "object_code")
        if extra_dim > 0:
            self.vector_streams["extra"] = NullableVector(extra_dim, dim, "extra")
        self.text_tokens = (
            NullableTokens(text_dim, dim, "text_tokens")
            if use_text_tokens and text_dim > 0
            else None
        )

    def forward(self, cond: Condition | None, batch: int, device: torch.device) -> EncodedCondition:
        drop = _drop_mask(cond, batch, device)
        out = EncodedCondition(drop=drop)
        for name, stream in self.vector_streams.items():
            value = None if cond is None else getattr(cond, name)
            out.vectors[name] = stream(value, drop)
        if self.text_tokens is not None:
            tokens = None if cond is None else cond.text_tokens
            mask = None if cond is None else cond.text_mask
            out.tokens, out.token_mask = self.text_tokens(tokens, mask, drop)
        return out


def frame_mask_of(cond: Condition | None, batch: int, length: int, device: torch.device):
    """(B, T) bool frame mask from ``cond.frame_mask`` (all True when absent)."""
    if cond is None or cond.frame_mask is None:
        return torch.ones(batch, length, dtype=torch.bool, device=device)
    mask = cond.frame_mask.to(device=device, dtype=torch.bool)
    if mask.shape != (batch, length):
        raise ModelConfigError(
            f"cond.frame_mask has shape {tuple(mask.shape)} for motions of shape ({batch}, "
            f"{length}, D); give one bool per frame"
        )
    return mask


def check_motion(x: torch.Tensor, feature_dim: int) -> None:
    """Raise ModelConfigError unless x has shape (B, T, feature_dim)."""
    if x.dim() != 3 or x.shape[2] != feature_dim:
        raise ModelConfigError(
            f"motion has shape {tuple(x.shape)}, the network expects (B, T, {feature_dim}); "
            "build the backbone with the dataset's feature dimension"
        )


def check_attention_config(
    name: str, feature_dim: int, dim: int, ff_dim: int, num_layers: int, num_heads: int
) -> None:
    """Raise ModelConfigError unless an attention backbone's sizes fit: the width divisible by
    the head count, and feature_dim, dim, ff_dim and num_layers positive."""
    if dim % num_heads:
        raise ModelConfigError(
            f"{name} width {dim} is not divisible by num_heads={num_heads}; "
            "choose a head count that divides the width"
        )
    if min(feature_dim, dim, ff_dim, num_layers) <= 0:
        raise ModelConfigError(f"{name} feature_dim, dim, ff_dim and num_layers must be positive")
