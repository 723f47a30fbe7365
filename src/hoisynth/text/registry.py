"""The text encoders by name: one table from the name a config or model card gives to the
class that builds it."""

from __future__ import annotations

import os
from collections.abc import Callable

import torch

from hoisynth.errors import ModelConfigError
from hoisynth.text.encoders import CLIPTextEncoder, T5TextEncoder, TextEncoder
from hoisynth.text.minilm_native import NativeMiniLMEncoder

#: name -> ``builder(local_dir, device=...)``. MiniLM (the offline default) is the native
#: implementation: the same weights and outputs as ``MiniLMEncoder`` without importing
#: transformers (fast start).
TEXT_ENCODERS: dict[str, Callable[..., TextEncoder]] = {
    "minilm": NativeMiniLMEncoder,
    "clip": CLIPTextEncoder,
    "t5": T5TextEncoder,
}


def get_text_encoder(
    name: str = "minilm",
    local_dir: str | os.PathLike[str] | None = None,
    device: str | torch.device = "cpu",
) -> TextEncoder:
    """Build a text encoder by name: ``"minilm"`` (offline default), ``"clip"`` or ``"t5"``.

    ``local_dir`` is the weights directory (for MiniLM it overrides the bundled copy; for CLIP/T5
    it falls back to ``$HOISYNTH_CLIP_DIR`` / ``$HOISYNTH_T5_DIR``).
    """
    builder = TEXT_ENCODERS.get(name.lower())
    if builder is None:
        raise ModelConfigError(
            f"unknown text encoder {name!r}; choose one of: {', '.join(TEXT_ENCODERS)}"
        )
    return builder(local_dir, device=device)
