"""Text-motion retrieval metrics and the direction-aware action accuracy.

Computed on the motion-text evaluator's latents (:mod:`hoisynth.eval.motion_text`), as in
text-to-motion benchmarks (Guo et al. 2022, "Generating diverse and natural 3D human motions from
text", and every paper that reuses their evaluator):

- ``r_precision`` top-k: the motions are shuffled and cut into batches of 32; in each batch every
  motion's Euclidean distance to the 32 texts of the batch is ranked, and a motion counts for
  top-k when its own text is among the k nearest. [A batch text *identical* to the motion's own
  (templated texts repeat) is not a competitor: it is the same description. The remainder
  after the last full batch is left out, as in Guo et al.; with fewer motions than the batch size
  one batch of all of them is used. The value is the mean over ``repetitions`` shuffles.]
  Chance level is ``k / batch_size`` (for distinct texts).
- ``matching_score``: the mean Euclidean distance between each motion's latent and its own
  text's latent (unit vectors: in [0, 2]; lower is closer).
- ``direction_aware_accuracy``: a motion counts as its class only when the action head names the
  class **and** the direction head reads it forward (``forward_prob > 0.5``), so a motion played
  backwards is not credited with its action.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hoisynth.errors import EvaluationError

__all__ = ["direction_aware_accuracy", "matching_score", "r_precision"]


def _pair(motion: np.ndarray, text: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(motion, np.float64)
    t = np.asarray(text, np.float64)
    if m.ndim != 2 or m.shape != t.shape or m.shape[0] == 0:
        raise EvaluationError(
            f"motion and text latents must be two (N, L) arrays of the same shape, got {m.shape} "
            f"and {t.shape}; embed each motion's own text"
        )
    if not (np.isfinite(m).all() and np.isfinite(t).all()):
        raise EvaluationError("the latents contain NaN or inf values; check the evaluator")
    return m, t


def r_precision(
    motion: np.ndarray,
    text: np.ndarray,
    texts: Sequence[str] | None = None,
    batch_size: int = 32,
    top_k: int = 3,
    repetitions: int = 10,
    seed: int = 0,
) -> tuple[float, ...]:
    """R-precision top-1..``top_k`` (module docstring).

    Args:
        motion, text: (N, L) latents; row i of ``text`` is motion i's own text.
        texts: the N text strings (identical strings are not competitors); None: all distinct.
        batch_size: pool size (32 in text-to-motion benchmarks).
        top_k: the largest k reported.
        repetitions: random shuffles averaged.
        seed: seed of the shuffles.
    """
    m, t = _pair(motion, text)
    n = m.shape[0]
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 2:
        raise EvaluationError(f"batch_size must be an integer >= 2, got {batch_size!r}")
    if n < 2:
        raise EvaluationError("R-precision needs at least 2 motions; pass more")
    keys = np.arange(n) if texts is None else np.unique(list(texts), return_inverse=True)[1]
    if len(keys) != n:
        raise EvaluationError(f"texts has {len(keys)} entries for {n} motions; pass one per motion")
    size = min(batch_size, n)
    rng = np.random.default_rng(seed)
    hits = np.zeros(top_k)
    count = 0
    for _ in range(max(1, int(repetitions))):
        order = rng.permutation(n)
        for s in range(0, n - size + 1, size):
            idx = order[s : s + size]
            d = np.linalg.norm(m[idx, None] - t[None, idx], axis=-1)  # (B, B)
            own = np.diag(d)[:, None]
            other = keys[idx][None, :] != keys[idx][:, None]
            rank = ((d < own) & other).sum(1)  # competitors strictly closer than the own text
            hits += (rank[:, None] < np.arange(1, top_k + 1)[None, :]).sum(0)
            count += size
    return tuple(float(h / count) for h in hits)


def matching_score(motion: np.ndarray, text: np.ndarray) -> float:
    """Mean Euclidean distance between each motion latent and its own text latent."""
    m, t = _pair(motion, text)
    return float(np.linalg.norm(m - t, axis=1).mean())


def direction_aware_accuracy(
    logits: np.ndarray, forward_prob: np.ndarray, labels: np.ndarray
) -> float:
    """Share of motions whose top-1 class is the label and that read forward (p > 0.5)."""
    z = np.asarray(logits, np.float64)
    p = np.asarray(forward_prob, np.float64).reshape(-1)
    y = np.asarray(labels)
    if z.ndim != 2 or p.shape != (z.shape[0],) or y.shape != (z.shape[0],):
        raise EvaluationError(
            f"logits (N, C), forward_prob (N,) and labels (N,) must agree, got {z.shape}, "
            f"{p.shape}, {y.shape}"
        )
    return float(np.mean((z.argmax(1) == y) & (p > 0.5)))
