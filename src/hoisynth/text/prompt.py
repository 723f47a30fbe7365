"""What a prompt names: which hand(s) act and which action class, parsed once into a ``Prompt``.

The prompt code that conditions the shipped model (:mod:`hoisynth.text.prompt_code`), the
length of a generation, which hands the contact refinement pulls onto the object and the
text-following evaluation all need these two labels. They come from rules on the words, not
from a learned classifier, because the rules can be read, tested and extended, and they must
give exactly the training labels on the synthetic captions the model was trained on (a test
pins that), while reading sentences written in other words too.

Hands (``"right"``, ``"left"``, ``"both"`` or None):

- "right"/"left" count when they qualify a hand ("their right hand", "right and left hands",
  "right-handed", "the left one" in a sentence about hands) or stand alone after a preposition
  of holding ("with the right", "into her left"); not as a side ("on their right", "to the
  right side of the table") or an adverb ("right back", "left it there");
- a negated hand ("without using the right hand", "not with the left hand") is excluded, and
  when it is the only hand named the other one is meant;
- "both hands", "two-handed", "with each hand", "one hand on each side", "the other hand" and
  two different sides give ``"both"``.

Actions: the classes of :data:`hoisynth.data.actions.ACTION_CLASSES`, read by
:func:`hoisynth.data.actions.parse_action_from_text` (re-exported here; the order of the
checks is in that module's docstring). It lives in ``data`` because the synthetic caption
writer below this layer checks its captions with it.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from hoisynth.data.actions import ACTION_CLASSES, parse_action_from_text

__all__ = [
    "ACTION_CLASSES",
    "Prompt",
    "parse_action_from_text",
    "parse_hands_from_text",
    "parse_prompt",
    "says_put_down",
]


@dataclass(frozen=True)
class Prompt:
    """A prompt and the labels read from it.

    Attributes:
        text: the prompt, stripped.
        hands: ``"right"``, ``"left"``, ``"both"`` or None (no hand named).
        action: an action class of :data:`ACTION_CLASSES` or None (none recognised).
    """

    text: str
    hands: str | None
    action: str | None


@functools.lru_cache(maxsize=1024)
def parse_prompt(text: str) -> Prompt:
    """The :class:`Prompt` of ``text`` (cached: callers may ask for the same text often); a
    pass between the hands that names one hand names both."""
    text = text.strip()
    action = parse_action_from_text(text)
    hands = parse_hands_from_text(text)
    if action == "pass" and hands in ("right", "left"):
        hands = "both"  # a pass between the hands uses both ("with the left ... to your right")
    return Prompt(text, hands, action)


# ------------------------------------------------------------------------------------ hands
_DET = r"(?:the |his |her |their |your |my |its |one |a )?"
# "toy": GRAB's descriptions of the toy-hand object read "their right toy hand" (an edit slip).
_HAND_SKIP = {"and", "or", ",", "right", "left", "both", "then", "toy"}
_HAND_NOUNS = ("hand", "hands", "handed")
_HAND_LIST = re.compile(r"\bhands\s*:\s*((?:right|left|both|and|or|,|\s)+)")
_BOTH_PATTERNS = re.compile(
    r"\b(?:both|two|each of (?:their|the)) hands?\b|\bother hand\b|\bone hand to the other\b"
    r"|\bhand to hand\b|\bbimanual(?:ly)?\b|\beither hand\b|\btwo[- ]handed\b"
    r"|\b(?:with|in|using) each hand\b|\bone hand on each side\b"
    r"|\bboth of (?:her|his|their|my|your) hands\b|\bchanges hands\b|\bfrom one hand\b"
)
# "without (using) the right hand", "not with the left hand", "not the right hand but ..."
_NEGATED = re.compile(
    r"\b(?:without|not|never)\s+(?:(?:using|use|with|by|in)\s+)?(?:the |his |her |their |your |my )?"
    r"(right|left)(?:\s+(?:hand|one))?\b"
)
# A bare side after a preposition of holding: "with the right", "into her left".
_BARE_SIDE = re.compile(
    r"\b(?:with|in|into|using|by)\s+(?:the |his |her |their |your |my )(right|left)\b"
    r"(?!\s+(?:side|edge|end|corner|part|half|of|hand|hands|one))"
)


def parse_hands_from_text(text: str) -> str | None:
    """Which hand(s) a prompt names: ``"right"``, ``"left"``, ``"both"`` or None (see the module
    docstring for the rules)."""
    lowered = text.lower()
    negated: set[str] = set()
    spans: list[tuple[int, int]] = []
    for match in _NEGATED.finditer(lowered):
        negated.add(match.group(1))
        spans.append(match.span(1))
    if _BOTH_PATTERNS.search(lowered) and not re.search(r"\bwithout (?:using )?both\b", lowered):
        return "both"
    sides: set[str] = set()
    for listed in _HAND_LIST.findall(lowered):  # "alternating hands: right, both, right"
        words = set(re.findall(r"[a-z]+", listed))
        if "both" in words:
            return "both"
        sides |= words & {"right", "left"}
    tokens = [(m.group(0), m.start()) for m in re.finditer(r"[a-z]+|,", lowered)]
    names_hands = any(word in _HAND_NOUNS for word, _ in tokens)
    for i, (token, start) in enumerate(tokens):
        if token not in ("right", "left") or any(a <= start < b for a, b in spans):
            continue
        j = i + 1
        while j < len(tokens) and tokens[j][0] in _HAND_SKIP:
            j += 1
        following = tokens[j][0] if j < len(tokens) else ""
        if following in _HAND_NOUNS or (following == "one" and j == i + 1 and names_hands):
            sides.add(token)
    for match in _BARE_SIDE.finditer(lowered):
        if not any(a <= match.start(1) < b for a, b in spans):
            sides.add(match.group(1))
    sides -= negated
    if not sides and len(negated) == 1:  # "without using the right hand": the left one
        sides = {"right", "left"} - negated
    if not sides:
        return None
    return "both" if len(sides) == 2 else sides.pop()


#: What "put it down" is said with (the functional metrics and the contact-consistent
#: post-processing ask whether the text ends with the object put down).
_PUT_VERBS = (
    r"put|puts|putting|set|sets|setting|place|places|placing|placed|lay|lays|laying|laid|"
    r"lower|lowers|lowering|lowered|return|returns|returning|returned|rest|rests|resting|"
    r"rested|drop|drops|dropping|dropped|stand|stands|leave|leaves|leaving|bring|brings|brought"
)
_PUT_DOWN = re.compile(
    rf"\b(?:{_PUT_VERBS})\b[^.;!?]*?\b(?:down|back|table)\b|\bput\s+down\b|\bset\s+down\b",
    re.IGNORECASE,
)
_NOT_PUT_DOWN = re.compile(
    r"\b(?:without|never|not|n't)\s+(?:\w+\s+){0,2}(?:putting|setting|placing|laying|"
    r"put|set|place|lay)\b",
    re.IGNORECASE,
)
_PUT_ACTIONS = ("pick_place_repeat", "move")


def says_put_down(text: str | None, action: str | None = None) -> bool:
    """Whether ``text`` says the object ends put down (on the table): a put-down verb phrase
    ("puts it back", "sets it down", "lays it on the table", "returns it to the table"), not
    negated ("without putting it down"), or an action that is placing (a repeated
    pick-and-place, moving it to another place)."""
    if not text:
        return action in _PUT_ACTIONS
    if _NOT_PUT_DOWN.search(text):
        return False
    return bool(_PUT_DOWN.search(text)) or action in _PUT_ACTIONS
