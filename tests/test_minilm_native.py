"""The transformers-free MiniLM gives the same embeddings as the transformers one."""

from __future__ import annotations

import pytest
import torch

from hoisynth.text import get_text_encoder
from hoisynth.text.encoders import MiniLMEncoder
from hoisynth.text.minilm_native import NativeMiniLMEncoder

TEXTS = [
    "The person picks up the mug with their right hand and drinks from it.",
    "lift",
    "The person passes the small pyramid from the left hand to the right hand. "
    * 12,  # > 128 tokens
]


@pytest.fixture(scope="module")
def both():
    return NativeMiniLMEncoder(), MiniLMEncoder()


def test_native_matches_transformers(both) -> None:
    native, reference = both
    a, b = native.encode(TEXTS), reference.encode(TEXTS)
    assert a.tokens.shape == b.tokens.shape == (3, 128, 384)
    assert torch.equal(a.mask, b.mask)
    torch.testing.assert_close(a.tokens, b.tokens, rtol=0, atol=1e-4)
    torch.testing.assert_close(a.pooled, b.pooled, rtol=0, atol=1e-5)
    # Batching does not change a prompt's embedding (padding is masked).
    single = native.encode(TEXTS[1:2])
    torch.testing.assert_close(single.pooled[0], a.pooled[1], rtol=0, atol=1e-5)


def test_factory_returns_the_native_encoder() -> None:
    enc = get_text_encoder("minilm")
    assert isinstance(enc, NativeMiniLMEncoder) and enc.name == "minilm" and enc.dim == 384
