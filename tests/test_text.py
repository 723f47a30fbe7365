"""Tests for the text encoders (MiniLM, CLIP, T5) and the text-embedding caches."""

from __future__ import annotations

import hashlib

import pytest
import torch

from hoisynth.errors import MissingAssetError, ModelConfigError
from hoisynth.text import (
    CachedTextEncoder,
    CLIPTextEncoder,
    MiniLMEncoder,
    T5TextEncoder,
    TextEmbedding,
    TextEncoder,
    encode_to_cache,
    get_text_encoder,
    load_text_cache,
    minilm_model_dir,
)

PROMPTS = [
    "The person grasps the mug.",
    "pass the apple to the other hand",
    "someone drinks from a cup",
]


@pytest.fixture(scope="module")
def minilm() -> MiniLMEncoder:
    return MiniLMEncoder()


class CountingEncoder(TextEncoder):
    """Wraps an encoder and records which texts reached it."""

    def __init__(self, inner: TextEncoder) -> None:
        self.inner = inner
        self.name, self.dim, self.max_length = inner.name, inner.dim, inner.max_length
        self.seen: list[str] = []

    def encode(self, texts: list[str]) -> TextEmbedding:
        self.seen.extend(texts)
        return self.inner.encode(texts)


class HashEncoder(TextEncoder):
    """Cheap deterministic fake: token j of text s is seeded by (s, j)."""

    name, dim, max_length = "hash", 4, 6

    def encode(self, texts: list[str]) -> TextEmbedding:
        rows = []
        for s in texts:
            seed = int(hashlib.sha256(s.encode()).hexdigest()[:8], 16)
            rows.append(
                torch.randn(
                    self.max_length, self.dim, generator=torch.Generator().manual_seed(seed)
                )
            )
        tokens = torch.stack(rows) if rows else torch.zeros(0, self.max_length, self.dim)
        mask = torch.ones(len(texts), self.max_length, dtype=torch.bool)
        return TextEmbedding(tokens, mask, tokens.mean(dim=1))


# ----------------------------------------------------------------------------- MiniLM


def test_minilm_shapes_mask_and_pooling(minilm: MiniLMEncoder) -> None:
    emb = minilm.encode(PROMPTS)
    assert (minilm.dim, minilm.max_length, minilm.name) == (384, 128, "minilm")
    assert emb.tokens.shape == (3, 128, 384) and emb.mask.shape == (3, 128)
    assert emb.pooled.shape == (3, 384)
    lengths = [len(minilm.tokenizer(p)["input_ids"]) for p in PROMPTS]  # [CLS] ... [SEP]
    assert emb.mask.sum(dim=1).tolist() == lengths
    assert emb.mask[:, 0].all() and torch.all(emb.tokens[~emb.mask] == 0)
    manual = emb.tokens.sum(dim=1) / emb.mask.sum(dim=1, keepdim=True)
    torch.testing.assert_close(emb.pooled, manual / manual.norm(dim=-1, keepdim=True))
    torch.testing.assert_close(emb.pooled.norm(dim=-1), torch.ones(3))
    long = minilm.encode([" ".join(["grasp"] * 300)])
    assert long.mask.sum().item() == 128


def test_minilm_matches_sentence_transformers(minilm: MiniLMEncoder) -> None:
    from sentence_transformers import SentenceTransformer

    reference = SentenceTransformer(str(minilm_model_dir()), device="cpu")
    expected = torch.as_tensor(reference.encode(PROMPTS, convert_to_numpy=True))
    cosine = torch.nn.functional.cosine_similarity(minilm.encode(PROMPTS).pooled, expected)
    assert cosine.min() > 0.999, cosine


def test_minilm_embeddings_are_semantic(minilm: MiniLMEncoder) -> None:
    pooled = minilm.encode(
        ["a person picks up a mug", "someone lifts a cup", "stocks fell sharply"]
    )
    sim = pooled.pooled @ pooled.pooled.T
    assert sim[0, 1] > sim[0, 2] + 0.2


# ----------------------------------------------------------------------------- caches


def test_cached_encoder_lru_and_equality(minilm: MiniLMEncoder) -> None:
    counting = CountingEncoder(minilm)
    cached = CachedTextEncoder(counting, max_entries=2)
    texts = [PROMPTS[0], PROMPTS[1], PROMPTS[0]]
    out = cached.encode(texts)
    direct = minilm.encode(texts)
    torch.testing.assert_close(out.tokens, direct.tokens)
    assert torch.equal(out.mask, direct.mask)
    torch.testing.assert_close(out.pooled, direct.pooled)
    assert counting.seen == [PROMPTS[0], PROMPTS[1]]  # each distinct text once
    cached.encode([PROMPTS[0]])  # hit; PROMPTS[1] is now least recently used
    cached.encode([PROMPTS[2]])  # evicts PROMPTS[1]
    assert len(cached) == 2
    cached.encode([PROMPTS[0], PROMPTS[2]])
    assert counting.seen == [PROMPTS[0], PROMPTS[1], PROMPTS[2]]
    cached.encode([PROMPTS[1]])
    assert counting.seen[-1] == PROMPTS[1]
    assert cached.encode([]).tokens.shape == (0, 128, 384)
    with pytest.raises(ModelConfigError):
        cached.encode("not a list")


def test_disk_cache_roundtrip_extend_and_corruption(tmp_path, minilm: MiniLMEncoder) -> None:
    path = tmp_path / "texts.safetensors"
    counting = CountingEncoder(minilm)
    cache = encode_to_cache(counting, [PROMPTS[0], PROMPTS[1], PROMPTS[0]], path)
    assert counting.seen == PROMPTS[:2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["texts.json", "texts.safetensors"]
    direct = minilm.encode(PROMPTS[:2])
    got = load_text_cache(path).encode([PROMPTS[1], PROMPTS[0]])
    assert torch.equal(got.mask, direct.mask[[1, 0]])
    torch.testing.assert_close(got.tokens, direct.tokens[[1, 0]], atol=2e-3, rtol=2e-3)  # float16
    torch.testing.assert_close(got.pooled, direct.pooled[[1, 0]])
    assert cache.dim == 384 and cache.max_length == 128 and cache.name == "minilm"
    # Extending encodes only the new text.
    encode_to_cache(counting, PROMPTS, path)
    assert counting.seen == PROMPTS[:2] + [PROMPTS[2]]
    assert load_text_cache(path).texts == PROMPTS
    with pytest.raises(ModelConfigError, match="not in the embedding cache"):
        load_text_cache(path).encode(["unseen prompt"])
    with_fallback = load_text_cache(path, fallback=minilm).encode(["unseen prompt", PROMPTS[2]])
    torch.testing.assert_close(with_fallback.pooled[0], minilm.encode(["unseen prompt"]).pooled[0])
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ModelConfigError, match="rebuild"):
        load_text_cache(path)
    with pytest.raises(MissingAssetError):
        load_text_cache(tmp_path / "absent.safetensors")


def test_disk_cache_with_fake_encoder(tmp_path) -> None:
    enc = HashEncoder()
    texts = [f"prompt {i}" for i in range(10)]
    cache = encode_to_cache(enc, texts, tmp_path / "c.safetensors", batch_size=3)
    torch.testing.assert_close(cache.encode(texts).pooled, enc.encode(texts).pooled)


# ----------------------------------------------------------------------------- CLIP / T5

WORDS = [
    "[PAD]",
    "[UNK]",
    "<s>",
    "</s>",
    "the",
    "person",
    "picks",
    "up",
    "mug",
    "a",
    "cup",
    "lifts",
]


def _save_tokenizer(directory) -> None:
    from tokenizers import Tokenizer, models, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.WordLevel(vocab={w: i for i, w in enumerate(WORDS)}, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.post_processor = processors.TemplateProcessing(
        single="<s> $A </s>", special_tokens=[("<s>", 2), ("</s>", 3)]
    )
    PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token="[PAD]",
        unk_token="[UNK]",
        bos_token="<s>",
        eos_token="</s>",
    ).save_pretrained(str(directory))


@pytest.fixture(scope="module")
def tiny_clip_dir(tmp_path_factory):
    from transformers import CLIPTextConfig, CLIPTextModelWithProjection

    directory = tmp_path_factory.mktemp("tiny_clip")
    _save_tokenizer(directory)
    config = CLIPTextConfig(
        vocab_size=len(WORDS),
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        max_position_embeddings=77,
        projection_dim=32,
        pad_token_id=0,
        bos_token_id=2,
        eos_token_id=3,
    )
    torch.manual_seed(0)
    CLIPTextModelWithProjection(config).save_pretrained(str(directory))
    return directory


@pytest.fixture(scope="module")
def tiny_t5_dir(tmp_path_factory):
    from transformers import T5Config, T5EncoderModel

    directory = tmp_path_factory.mktemp("tiny_t5")
    _save_tokenizer(directory)
    config = T5Config(
        vocab_size=len(WORDS),
        d_model=32,
        d_kv=8,
        d_ff=64,
        num_layers=2,
        num_heads=4,
        pad_token_id=0,
        eos_token_id=3,
        decoder_start_token_id=0,
    )
    torch.manual_seed(0)
    T5EncoderModel(config).save_pretrained(str(directory))
    return directory


def test_clip_and_t5_require_local_directory(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv("HOISYNTH_CLIP_DIR", raising=False)
    monkeypatch.delenv("HOISYNTH_T5_DIR", raising=False)
    with pytest.raises(MissingAssetError, match="--text-encoder-dir.*openai/clip-vit-base-patch32"):
        CLIPTextEncoder()
    with pytest.raises(MissingAssetError, match="does not exist"):
        get_text_encoder("clip", tmp_path / "nowhere")
    with pytest.raises(MissingAssetError, match="config.json"):
        T5TextEncoder(tmp_path)
    with pytest.raises(MissingAssetError, match="t5-large"):
        get_text_encoder("t5")
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "pytorch_model.bin").write_bytes(b"")
    with pytest.raises(MissingAssetError, match="safetensors"):
        T5TextEncoder(tmp_path)
    with pytest.raises(ModelConfigError, match="minilm, clip, t5"):
        get_text_encoder("bert")


def test_tiny_clip_loads_from_local_dir(tiny_clip_dir, monkeypatch) -> None:
    from safetensors.torch import load_file

    monkeypatch.setenv("HOISYNTH_CLIP_DIR", str(tiny_clip_dir))
    enc = get_text_encoder("clip")
    assert isinstance(enc, CLIPTextEncoder) and enc.dim == 32 and enc.max_length == 77
    texts = ["the person picks up the mug", "a cup"]
    emb = enc.encode(texts)
    assert emb.tokens.shape == (2, 77, 32)
    assert emb.mask.sum(dim=1).tolist() == [8, 4]  # <s> words </s>
    assert torch.all(emb.tokens[~emb.mask] == 0)
    # CLIP's sentence embedding: the projected hidden state of the EOS (last real) token, with the
    # projection read straight from the saved weights file.
    weights = load_file(str(tiny_clip_dir / "model.safetensors"))
    proj = weights["text_projection.weight"]
    last = emb.mask.sum(dim=1) - 1
    expected = emb.tokens[torch.arange(2), last] @ proj.T
    torch.testing.assert_close(emb.pooled, expected, atol=1e-5, rtol=1e-5)
    # Causal text tower: a prompt's tokens do not depend on which batch it is encoded in.
    torch.testing.assert_close(enc.encode(texts[1:]).tokens[0], emb.tokens[1])


def test_tiny_t5_loads_from_local_dir(tiny_t5_dir) -> None:
    from transformers import T5EncoderModel

    enc = T5TextEncoder(tiny_t5_dir, max_length=16)
    texts = ["the person lifts a cup", "mug"]
    emb = enc.encode(texts)
    assert emb.tokens.shape == (2, 16, 32) and enc.dim == 32
    assert emb.mask.sum(dim=1).tolist() == [7, 3]
    m = emb.mask[..., None].float()
    torch.testing.assert_close(emb.pooled, (emb.tokens * m).sum(1) / m.sum(1))
    # Padding is invisible: the unpadded sequence through a separately loaded model agrees.
    model = T5EncoderModel.from_pretrained(str(tiny_t5_dir), local_files_only=True).eval()
    ids = torch.tensor([[2, 4, 5, 11, 9, 10, 3]])
    with torch.no_grad():
        ref = model(input_ids=ids).last_hidden_state[0]
    torch.testing.assert_close(emb.tokens[0, :7], ref, atol=1e-5, rtol=1e-5)
    assert enc.encode([]).tokens.shape == (0, 16, 32)
