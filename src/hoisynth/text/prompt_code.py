"""A small structured code of a prompt: which hand(s) and which action it names.

Sentence embeddings of small encoders barely separate "with their left hand" from "with their
right hand" (the pooled MiniLM vectors of the two are ~0.98 cosine-similar), which leaves a
small model guessing the handedness that detailed texts spell out. The prompt code makes those
words explicit: a one-hot of the named hands (right, left, both, none) and of the action class
(the synthetic dataset's classes, or none), parsed by :mod:`hoisynth.text.prompt`. Models
trained with ``data.options.text_codes = true`` receive it as ``cond.extra`` next to the text
embedding; it is derived from the text alone, so any prompt gets one.
"""

from __future__ import annotations

import numpy as np

from hoisynth.text.prompt import ACTION_CLASSES, parse_prompt

HAND_SLOTS: tuple[str, ...] = ("right", "left", "both", "none")
ACTION_SLOTS: tuple[str, ...] = (*ACTION_CLASSES, "none")
PROMPT_CODE_DIM = len(HAND_SLOTS) + len(ACTION_SLOTS)


def prompt_code(text: str) -> np.ndarray:
    """(PROMPT_CODE_DIM,) float32: one-hot named hands, then one-hot action class."""
    code = np.zeros(PROMPT_CODE_DIM, np.float32)
    prompt = parse_prompt(text)
    hands = prompt.hands or "none"
    action = prompt.action or "none"
    code[HAND_SLOTS.index(hands)] = 1.0
    code[len(HAND_SLOTS) + ACTION_SLOTS.index(action if action in ACTION_SLOTS else "none")] = 1.0
    return code
