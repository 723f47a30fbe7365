"""Text controllability: do the hands that act match the hands the prompt names?

DiffH2O Table 5 ("Hand correctness"): "We measure whether the active hand in the generated motion
corresponds to the prompted hand to gauge controllability", reported per prompted hand (right,
left, both) and in total. Our reading:

- The prompted hands come from the motion's detailed text with
  :func:`hoisynth.text.prompt.parse_hands_from_text` (``"right"``, ``"left"``, ``"both"``); prompts
  that name no hand are left out (DiffH2O reports n/a for simple prompts, which name none).
- The active hands of the motion come from contact
  (:func:`hoisynth.eval.motion.active_hands`); a motion in which no hand acts is wrong.
- ``right``/``left``/``both`` accuracy: the fraction correct among prompts naming those hands;
  ``total``: the fraction correct among all prompts that name a hand (a micro average: DiffH2O's
  totals 0.865 and 0.593 are not the plain means of their per-hand values, 0.827 and 0.273, but
  fit a prompt-weighted mean).
- The text of a generated motion is ``seq.texts["detailed"][0]`` (the prompt the generator
  stored); :func:`prompt_of` reads it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from hoisynth.errors import EvaluationError
from hoisynth.text.prompt import parse_hands_from_text

__all__ = ["ControllabilityResult", "prompt_of", "text_controllability"]

CATEGORIES = ("right", "left", "both")


@dataclass
class ControllabilityResult:
    """Hand correctness per prompted category (NaN where a category has no prompt).

    Attributes:
        right, left, both, total: accuracies in [0, 1].
        counts: category -> number of prompts; ``"skipped"`` counts prompts naming no hand.
        correct: category -> number of correct motions.
        records: (prompted, active, correct) per evaluated motion, in input order.
    """

    right: float
    left: float
    both: float
    total: float
    counts: dict[str, int]
    correct: dict[str, int]
    records: list[tuple[str, str | None, bool]] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        return {
            "hand_right": self.right,
            "hand_left": self.left,
            "hand_both": self.both,
            "hand_total": self.total,
        }


def prompt_of(seq: object, level: str = "detailed", index: int = 0) -> str | None:
    """The ``index``-th text of ``level`` of a ``HOISequence``, or None if it has none."""
    texts = getattr(seq, "texts", {}) or {}
    phrases = texts.get(level) or []
    return phrases[index] if 0 <= index < len(phrases) else None


def text_controllability(items: Iterable[tuple[str | None, str | None]]) -> ControllabilityResult:
    """Hand correctness of (prompt text, active hands of the motion) pairs.

    Args:
        items: ``(text, active)`` per motion; ``active`` is ``"right"``, ``"left"``,
            ``"both"`` or None (no hand acts).
    """
    counts = {c: 0 for c in CATEGORIES}
    correct = {c: 0 for c in CATEGORIES}
    skipped = 0
    records: list[tuple[str, str | None, bool]] = []
    for text, active in items:
        if active not in (*CATEGORIES, None):
            raise EvaluationError(f"active hands {active!r}; use 'right', 'left', 'both' or None")
        prompted = parse_hands_from_text(text) if text else None
        if prompted is None:
            skipped += 1
            continue
        ok = active == prompted
        counts[prompted] += 1
        correct[prompted] += int(ok)
        records.append((prompted, active, ok))
    n = sum(counts.values())

    def acc(c: str) -> float:
        return correct[c] / counts[c] if counts[c] else float("nan")

    return ControllabilityResult(
        right=acc("right"),
        left=acc("left"),
        both=acc("both"),
        total=sum(correct.values()) / n if n else float("nan"),
        counts={**counts, "skipped": skipped},
        correct=correct,
        records=records,
    )
