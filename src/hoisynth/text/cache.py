"""Text-embedding caches: an in-memory LRU wrapper and a disk cache for whole datasets.

Disk format (written by :func:`encode_to_cache`, read by :func:`load_text_cache`):

* ``<name>.safetensors``: ``tokens`` (N_real_tokens, D) float16, the real (unpadded) token
  embeddings of all texts packed row after row; ``mask`` (N, L) bool; ``pooled`` (N, D) float32.
* ``<name>.json``: the index - encoder name, dim, max_length, the list of texts (row i = text i),
  the byte size and SHA-256 of the safetensors file (to detect a stale or torn pair).

Both files are written atomically, the index last, so a crash leaves the previous cache intact.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections import OrderedDict
from pathlib import Path

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from hoisynth._io import atomic_write_bytes, atomic_write_text, read_json
from hoisynth.errors import MissingAssetError, ModelConfigError
from hoisynth.text.encoders import TextEmbedding, TextEncoder, _check_texts

CACHE_FORMAT = "hoisynth-text-cache"
CACHE_VERSION = 1


class CachedTextEncoder(TextEncoder):
    """Memoises ``encoder.encode`` per distinct text, keeping the ``max_entries`` most recent.

    A call encodes only the texts it has not seen (once each, in one batch) and returns exactly
    what the wrapped encoder would. ``hits`` / ``misses`` count looked-up texts.
    """

    def __init__(self, encoder: TextEncoder, max_entries: int = 4096) -> None:
        if max_entries < 1:
            raise ModelConfigError(f"max_entries must be >= 1, got {max_entries}")
        self.encoder = encoder
        self.max_entries = max_entries
        self.name, self.dim, self.max_length = encoder.name, encoder.dim, encoder.max_length
        self._store: OrderedDict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = (
            OrderedDict()
        )
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._store)

    def clear(self) -> None:
        self._store.clear()

    def encode(self, texts: list[str]) -> TextEmbedding:
        texts = _check_texts(texts)
        if not texts:
            return self.encoder.empty()
        found: dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
        missing: list[str] = []
        for text in texts:
            if text in found or text in missing:
                continue
            entry = self._store.get(text)
            if entry is None:
                missing.append(text)
            else:
                self._store.move_to_end(text)
                found[text] = entry
        self.misses += sum(text in missing for text in texts)
        self.hits += len(texts) - sum(text in missing for text in texts)
        if missing:
            emb = self.encoder.encode(missing)
            for i, text in enumerate(missing):
                entry = (emb.tokens[i].clone(), emb.mask[i].clone(), emb.pooled[i].clone())
                found[text] = entry
                self._store[text] = entry
                self._store.move_to_end(text)
            while len(self._store) > self.max_entries:
                self._store.popitem(last=False)
        rows = [found[text] for text in texts]
        return TextEmbedding(
            torch.stack([r[0] for r in rows]),
            torch.stack([r[1] for r in rows]),
            torch.stack([r[2] for r in rows]),
        )


def _index_path(path: Path) -> Path:
    return path.with_suffix(".json")


class TextEmbeddingCache(TextEncoder):
    """Embeddings loaded from disk; ``encode`` looks texts up (or uses ``fallback`` if given)."""

    def __init__(
        self,
        texts: list[str],
        embedding: TextEmbedding,
        name: str,
        fallback: TextEncoder | None = None,
    ) -> None:
        self.texts = list(texts)
        self.embedding = embedding
        self.name = name
        self.dim = int(embedding.tokens.shape[2])
        self.max_length = int(embedding.tokens.shape[1])
        self.rows = {text: i for i, text in enumerate(self.texts)}
        self.fallback = fallback

    def __contains__(self, text: str) -> bool:
        return text in self.rows

    def encode(self, texts: list[str]) -> TextEmbedding:
        texts = _check_texts(texts)
        if not texts:
            return self.empty()
        unknown = [t for t in texts if t not in self.rows]
        if not unknown:
            return self.embedding.index([self.rows[t] for t in texts])
        if self.fallback is None:
            raise ModelConfigError(
                f"text {unknown[0]!r} is not in the embedding cache; re-run encode_to_cache with "
                "the new texts or pass fallback=<encoder>"
            )
        extra = self.fallback.encode(unknown)
        merged = TextEmbedding.cat([self.embedding, extra])
        rows = {**self.rows, **{t: len(self.texts) + i for i, t in enumerate(unknown)}}
        return merged.index([rows[t] for t in texts])


def _pack(embedding: TextEmbedding) -> dict[str, torch.Tensor]:
    return {
        "tokens": embedding.tokens[embedding.mask].to(torch.float16).contiguous(),
        "mask": embedding.mask.contiguous(),
        "pooled": embedding.pooled.to(torch.float32).contiguous(),
    }


def _unpack(tensors: dict[str, torch.Tensor]) -> TextEmbedding:
    mask = tensors["mask"].to(torch.bool)
    packed = tensors["tokens"].to(torch.float32)
    tokens = torch.zeros(*mask.shape, packed.shape[1])
    tokens[mask] = packed
    return TextEmbedding(tokens, mask, tensors["pooled"].to(torch.float32))


def load_text_cache(
    path: str | os.PathLike[str], fallback: TextEncoder | None = None, verify: bool = True
) -> TextEmbeddingCache:
    """Load a cache written by :func:`encode_to_cache` (``path`` is the .safetensors file)."""
    path = Path(path)
    index_file = _index_path(path)
    if not path.is_file() or not index_file.is_file():
        raise MissingAssetError(
            f"text embedding cache {path} (with {index_file.name}) not found; "
            "create it with encode_to_cache first"
        )
    index = read_json(index_file, ModelConfigError, "delete it and rebuild the cache")
    if index.get("format") != CACHE_FORMAT or index.get("version") != CACHE_VERSION:
        raise ModelConfigError(
            f"{index_file} is not a hoisynth text cache (v{CACHE_VERSION}); rebuild it"
        )
    data = path.read_bytes()
    if len(data) != index["bytes"] or (
        verify and hashlib.sha256(data).hexdigest() != index["sha256"]
    ):
        raise ModelConfigError(
            f"{path} does not match its index {index_file.name}; rebuild the cache"
        )
    embedding = _unpack(st_load(data))
    if embedding.tokens.shape[0] != len(index["texts"]):
        raise ModelConfigError(
            f"{path} has a different row count than its index; rebuild the cache"
        )
    return TextEmbeddingCache(index["texts"], embedding, index["encoder"], fallback)


def encode_to_cache(
    encoder: TextEncoder,
    texts: list[str],
    path: str | os.PathLike[str],
    batch_size: int = 64,
) -> TextEmbeddingCache:
    """Encode every distinct text once and store the result at ``path`` (+ ``.json`` index).

    An existing cache from the same encoder (name, dim, max_length) is extended: only texts it
    lacks are encoded. Tokens are stored as float16 (relative error ~1e-3), pooled as float32.

    Returns:
        The cache as loaded back (its ``encode`` serves the stored texts).
    """
    texts = _check_texts(texts)
    path = Path(path)
    if path.suffix != ".safetensors":
        raise ModelConfigError(f"cache path {path} must end in .safetensors")
    old_texts: list[str] = []
    parts: list[TextEmbedding] = []
    if path.is_file() and _index_path(path).is_file():
        old = load_text_cache(path)
        if (old.name, old.dim, old.max_length) == (encoder.name, encoder.dim, encoder.max_length):
            old_texts, parts = old.texts, [old.embedding]
    known = set(old_texts)
    new = [t for t in dict.fromkeys(texts) if t not in known]
    for start in range(0, len(new), batch_size):
        parts.append(encoder.encode(new[start : start + batch_size]))
    all_texts = old_texts + new
    embedding = TextEmbedding.cat(parts) if parts else encoder.empty()
    data = st_save(_pack(embedding))
    atomic_write_bytes(path, data)
    index = {
        "format": CACHE_FORMAT,
        "version": CACHE_VERSION,
        "encoder": encoder.name,
        "dim": encoder.dim,
        "max_length": encoder.max_length,
        "texts": all_texts,
        "bytes": len(data),
        "sha256": hashlib.sha256(data).hexdigest(),
    }
    atomic_write_text(_index_path(path), json.dumps(index, indent=1, ensure_ascii=False))
    return load_text_cache(path)
