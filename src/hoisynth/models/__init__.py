"""Denoising backbones (UNet1D, MDM-style transformer, DiT) and their condition embeddings."""

from hoisynth.models.conditioning import Condition, Denoiser
from hoisynth.models.dit import DiT, DiTConfig
from hoisynth.models.embeddings import (
    ConditionEncoder,
    EncodedCondition,
    TimestepEmbedding,
    sinusoidal_embedding,
)
from hoisynth.models.registry import (
    PRESETS,
    backbone_spec,
    build_backbone,
    build_backbone_from_spec,
    count_parameters,
    list_backbones,
)
from hoisynth.models.transformer import TransformerConfig, TransformerDenoiser
from hoisynth.models.unet1d import UNet1D, UNet1DConfig

__all__ = [
    "PRESETS",
    "Condition",
    "ConditionEncoder",
    "Denoiser",
    "DiT",
    "DiTConfig",
    "EncodedCondition",
    "TimestepEmbedding",
    "TransformerConfig",
    "TransformerDenoiser",
    "UNet1D",
    "UNet1DConfig",
    "backbone_spec",
    "build_backbone",
    "build_backbone_from_spec",
    "count_parameters",
    "list_backbones",
    "sinusoidal_embedding",
]
