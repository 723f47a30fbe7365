"""Captions of goal placements ("... carries it over and puts it on the top shelf").

Three levels like :mod:`hoisynth.data.texts`: ``simple`` (action, object, goal; no hand),
``detailed`` (hand(s), the carry and the goal) and ``grasp`` (which hand(s) grasp the object).
The templates are the ones :func:`hoisynth.text.prompt.parse_prompt` reads as the ``move``
action with the named hands (checked in ``tests/test_scene_synth.py``).
"""

from __future__ import annotations

import numpy as np

SIMPLE = (
    "The person carries the {o} over and puts it {p}.",
    "The person carries the {o} over and sets it down {p}.",
    "The person relocates the {o} {p}.",
)
DETAILED = (
    "The person picks up the {o} {h}, carries it over and puts it {p}.",
    "The person lifts the {o} {h}, carries it over and sets it down {p}.",
    "The person picks up the {o} {h}, carries it over and sets it down {p}.",
)
GRASP = (
    "The person grasps the {o} {h}.",
    "The person takes the {o} {h}.",
    "The person grips the {o} {h}.",
)
_HANDS = {
    "right": ("with their right hand", "using their right hand"),
    "left": ("with their left hand", "using their left hand"),
    "both": ("with both hands", "using both hands"),
}


def goal_texts(
    object_display: str, hands: str, phrase: str, rng: np.random.Generator, n: int = 3
) -> dict[str, list[str]]:
    """Up to ``n`` captions per level for putting ``object_display`` at ``phrase``."""
    out: dict[str, list[str]] = {}
    for level, templates in (("simple", SIMPLE), ("detailed", DETAILED), ("grasp", GRASP)):
        order = rng.permutation(len(templates))[:n]
        out[level] = [
            templates[i].format(o=object_display, p=phrase, h=_HANDS[hands][int(rng.integers(2))])
            for i in order
        ]
    return out
