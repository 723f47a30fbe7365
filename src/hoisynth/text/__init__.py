"""Frozen text encoders (MiniLM default, CLIP, T5) and text-embedding caches."""

from hoisynth.text.cache import (
    CachedTextEncoder,
    TextEmbeddingCache,
    encode_to_cache,
    load_text_cache,
)
from hoisynth.text.encoders import (
    CLIP_DIR_ENV,
    T5_DIR_ENV,
    CLIPTextEncoder,
    MiniLMEncoder,
    T5TextEncoder,
    TextEmbedding,
    TextEncoder,
    masked_mean,
    minilm_model_dir,
)
from hoisynth.text.registry import TEXT_ENCODERS, get_text_encoder

__all__ = [
    "CLIP_DIR_ENV",
    "T5_DIR_ENV",
    "TEXT_ENCODERS",
    "CLIPTextEncoder",
    "CachedTextEncoder",
    "MiniLMEncoder",
    "T5TextEncoder",
    "TextEmbedding",
    "TextEmbeddingCache",
    "TextEncoder",
    "encode_to_cache",
    "get_text_encoder",
    "load_text_cache",
    "masked_mean",
    "minilm_model_dir",
]
