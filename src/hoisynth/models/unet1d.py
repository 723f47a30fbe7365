"""1D temporal UNet with adaptive group normalisation (DiffH2O's main backbone).

DiffH2O Supp. Sec. A: "DiffH2O's main architecture is based on UNet with Adaptive Group
Normalization (AdaGN) which was originally proposed in [Dhariwal and Nichol 2021] and also adapted
in [Karunratanakul et al. 2023] for sequence prediction tasks"; Fig. 6: time step (sinusoidal +
MLP), CLIP text embedding and BPS object code condition the 1D blocks. Table 6 gives the sizes:
grasping model base channels 256, latent dimension 256, channel multipliers (1, 1, 1);
interaction model 512 / 512 / (2, 2, 2, 2).

Layout (our reading of those sizes): level ``i`` has ``base_channels * channel_mults[i]``
channels and ``res_blocks`` residual blocks; levels are separated by stride-2 downsampling, so
the temporal downsampling factor is ``2 ** (len(channel_mults) - 1)``; the decoder mirrors the
encoder with skip connections. "Latent dimension" is the width of the condition embedding
``emb = TimeMLP(t) + Linear(text_pooled) + Linear(object_code) + Linear(extra)`` that produces the
per-block AdaGN scale/shift: ``GN(h) * (1 + scale) + shift``.

Padding: sequences are zero-padded internally to a multiple of the downsampling factor and the
output is cropped back. ``cond.frame_mask`` is honoured exactly: features are zeroed on padded
frames before every convolution and group-norm statistics are taken over real frames only, so the
values on padded frames never reach real frames (and right-padding a sequence does not change its
real outputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from hoisynth.errors import ModelConfigError
from hoisynth.models.conditioning import Condition
from hoisynth.models.embeddings import (
    ConditionEncoder,
    TimestepEmbedding,
    check_motion,
    frame_mask_of,
)


@dataclass
class UNet1DConfig:
    """Sizes of a :class:`UNet1D` (defaults: DiffH2O interaction model, Table 6).

    Attributes:
        feature_dim: D, per-frame motion feature width (the UNet's in/out channels).
        text_dim: width of ``cond.text_pooled`` (0 = no text).
        object_dim: width of ``cond.object_code`` (0 = no object).
        extra_dim: width of ``cond.extra`` (0 = unused).
        base_channels: Table 6 "base channels".
        channel_mults: Table 6 "channel multipliers"; one entry per resolution level.
        emb_dim: Table 6 "latent dimension", width of the time + condition embedding.
        res_blocks: residual blocks per level (encoder and decoder each).
        kernel_size: temporal convolution kernel (odd).
        norm_groups: group-norm groups (reduced to gcd(channels, norm_groups) per layer).
        dropout: dropout inside residual blocks.
        time_freq_dim: width of the sinusoidal time features.
    """

    feature_dim: int
    text_dim: int
    object_dim: int
    extra_dim: int = 0
    base_channels: int = 512
    channel_mults: tuple[int, ...] = (2, 2, 2, 2)
    emb_dim: int = 512
    res_blocks: int = 2
    kernel_size: int = 5
    norm_groups: int = 32
    dropout: float = 0.0
    time_freq_dim: int = 256

    def __post_init__(self) -> None:
        self.channel_mults = tuple(int(m) for m in self.channel_mults)
        if not self.channel_mults or min(self.channel_mults) <= 0:
            raise ModelConfigError("UNet channel_mults must be a non-empty list of positive ints")
        if self.kernel_size % 2 == 0:
            raise ModelConfigError(f"UNet kernel_size must be odd, got {self.kernel_size}")
        if min(self.feature_dim, self.base_channels, self.emb_dim, self.res_blocks) <= 0:
            raise ModelConfigError(
                "UNet feature_dim, base_channels, emb_dim, res_blocks must be > 0"
            )

    @property
    def downsample_factor(self) -> int:
        return 2 ** (len(self.channel_mults) - 1)


class MaskedGroupNorm(nn.Module):
    """Group norm over (channels in group x real frames) of h (B, C, T); mask (B, 1, T) float.

    Padded frames neither contribute to the statistics nor keep a value (output 0 there).
    """

    def __init__(self, channels: int, groups: int, affine: bool = True, eps: float = 1e-5):
        super().__init__()
        self.groups, self.eps = math.gcd(channels, groups), eps
        self.weight = nn.Parameter(torch.ones(channels)) if affine else None
        self.bias = nn.Parameter(torch.zeros(channels)) if affine else None

    def forward(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, c, length = h.shape
        hg = h.view(b, self.groups, c // self.groups, length)
        m = mask.view(b, 1, 1, length)
        count = (m.sum(dim=(2, 3), keepdim=True) * (c // self.groups)).clamp_min(1.0)
        mean = (hg * m).sum(dim=(2, 3), keepdim=True) / count
        var = (((hg - mean) * m) ** 2).sum(dim=(2, 3), keepdim=True) / count
        out = ((hg - mean) * torch.rsqrt(var + self.eps)).view(b, c, length)
        if self.weight is not None:
            out = out * self.weight[:, None] + self.bias[:, None]
        return out * mask


class AdaGNResBlock(nn.Module):
    """Residual block: GN-SiLU-Conv, AdaGN(emb)-SiLU-Dropout-Conv(zero init), plus skip.

    x (B, Cin, T), emb (B, E), mask (B, 1, T) -> (B, Cout, T).
    """

    def __init__(
        self, cin: int, cout: int, emb_dim: int, kernel: int, groups: int, dropout: float
    ) -> None:
        super().__init__()
        self.norm_in = MaskedGroupNorm(cin, groups)
        self.conv_in = nn.Conv1d(cin, cout, kernel, padding=kernel // 2)
        self.emb = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * cout))
        self.norm_out = MaskedGroupNorm(cout, groups, affine=False)
        self.dropout = nn.Dropout(dropout)
        self.conv_out = nn.Conv1d(cout, cout, kernel, padding=kernel // 2)
        # Zero init (Dhariwal & Nichol): each residual block starts as its skip path.
        nn.init.zeros_(self.conv_out.weight)
        nn.init.zeros_(self.conv_out.bias)
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.conv_in(F.silu(self.norm_in(x, mask)) * mask)
        scale, shift = self.emb(emb).chunk(2, dim=-1)
        h = self.norm_out(h, mask) * (1.0 + scale[..., None]) + shift[..., None]
        h = self.conv_out(self.dropout(F.silu(h)) * mask)
        return (self.skip(x * mask) + h) * mask


class Downsample(nn.Module):
    """Stride-2 convolution: (B, C, T) -> (B, C, T/2); T must be even."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.conv(x * mask)


class Upsample(nn.Module):
    """Nearest-neighbour x2 followed by a convolution: (B, C, T) -> (B, C, 2T)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``mask`` is the (B, 1, 2T) mask of the finer level."""
        return self.conv(F.interpolate(x, scale_factor=2, mode="nearest") * mask)


class UNet1D(nn.Module):
    """``net(x (B, T, D), t (B,), cond) -> (B, T, D)`` for any T >= 1; padded frames output 0.

    Uses ``cond.text_pooled``, ``cond.object_code``, ``cond.extra`` (each with a learned null),
    ``cond.frame_mask`` and ``cond.drop``; text tokens are not used (DiffH2O uses the pooled
    CLIP embedding).
    """

    kind = "unet1d"

    def __init__(self, config: UNet1DConfig) -> None:
        super().__init__()
        self.config = cfg = config
        k, g, e = cfg.kernel_size, cfg.norm_groups, cfg.emb_dim
        chans = [cfg.base_channels * m for m in cfg.channel_mults]
        self.time_embed = TimestepEmbedding(e, cfg.time_freq_dim)
        self.cond_encoder = ConditionEncoder(e, cfg.text_dim, cfg.object_dim, cfg.extra_dim)
        self.input_conv = nn.Conv1d(cfg.feature_dim, chans[0], k, padding=k // 2)

        def block(cin: int, cout: int) -> AdaGNResBlock:
            return AdaGNResBlock(cin, cout, e, k, g, cfg.dropout)

        self.down = nn.ModuleList()
        self.downsamplers = nn.ModuleList()
        prev = chans[0]
        for i, ch in enumerate(chans):
            self.down.append(
                nn.ModuleList(block(prev if j == 0 else ch, ch) for j in range(cfg.res_blocks))
            )
            prev = ch
            if i < len(chans) - 1:
                self.downsamplers.append(Downsample(ch))
        self.mid = nn.ModuleList([block(prev, prev), block(prev, prev)])
        self.up = nn.ModuleList()
        self.upsamplers = nn.ModuleList()
        for i in reversed(range(len(chans))):
            ch = chans[i]
            blocks = [block(prev + ch, ch)] + [block(ch, ch) for _ in range(cfg.res_blocks - 1)]
            self.up.append(nn.ModuleList(blocks))
            prev = ch
            if i > 0:
                self.upsamplers.append(Upsample(ch))
        self.out_norm = MaskedGroupNorm(chans[0], g)
        self.output_conv = nn.Conv1d(chans[0], cfg.feature_dim, k, padding=k // 2)

    def embedding(self, t: torch.Tensor, cond: Condition | None) -> torch.Tensor:
        """(B, emb_dim) time + condition embedding that drives every AdaGN layer."""
        emb = self.time_embed(t)
        return emb + self.cond_encoder(cond, t.shape[0], t.device).summed(emb)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: Condition | None = None):
        """x (B, T, D) noisy motion, t (B,) in [0, 1] -> (B, T, D)."""
        check_motion(x, self.config.feature_dim)
        b, length, _ = x.shape
        if t.shape != (b,):
            raise ModelConfigError(f"t has shape {tuple(t.shape)}, expected ({b},): one per sample")
        frame_mask = frame_mask_of(cond, b, length, x.device)
        emb = self.embedding(t, cond).to(x.dtype)

        factor = self.config.downsample_factor
        padded = -(-length // factor) * factor
        h = F.pad(x.transpose(1, 2), (0, padded - length))
        mask = F.pad(frame_mask, (0, padded - length))[:, None].to(x.dtype)

        masks = [mask]
        h = self.input_conv(h * mask)
        skips = []
        for i, blocks in enumerate(self.down):
            for blk in blocks:
                h = blk(h, emb, mask)
            skips.append(h)
            if i < len(self.downsamplers):
                h = self.downsamplers[i](h, mask)
                # A coarse frame is real when any of the frames it summarises is real.
                mask = F.max_pool1d(mask, 2)
                masks.append(mask)
        for blk in self.mid:
            h = blk(h, emb, mask)
        for j, blocks in enumerate(self.up):
            level = len(self.down) - 1 - j
            h = torch.cat([h, skips[level]], dim=1)
            for blk in blocks:
                h = blk(h, emb, masks[level])
            if level > 0:
                h = self.upsamplers[j](h, masks[level - 1])
        h = self.output_conv(F.silu(self.out_norm(h, masks[0])) * masks[0])
        return (h * masks[0])[..., :length].transpose(1, 2)
