"""Sentence structures for synthetic captions beyond "The person <verb>s ...".

The narrator (:mod:`hoisynth.data.texts`) writes each step as a clause that starts with a
third-person verb ("picks up the mug with their right hand"). People describe the same motion in
other structures; a model trained on one structure reads the others as new sentences. This
module re-shapes the clauses of a caption, keeping their meaning and labels:

- subjects other than "The person" ("Someone", "A woman", ...);
- imperatives ("Pick up the mug with your right hand and put it back");
- a fronted first step ("After picking up the mug with their right hand, the person ...");
- two sentences ("The person picks up the mug. Then they drink from it ...");
- the hand said once, in front or at the end, with "only" or as the hand *not* used
  ("Without using their left hand, the person ...").

It is a small grammar over a verb table, not a list of sentences: every caption of
:mod:`hoisynth.data.texts` can take any structure that fits it. Which structures fit is checked
by the prompt reader (``tests/test_prompt.py`` reads back every caption's labels).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

#: Third-person verb -> (base form, -ing form), for every verb a clause can start or continue
#: with. A verb missing here makes the imperative and gerund structures unavailable for that
#: caption (see :func:`convertible`), so a new narrator verb never yields broken grammar.
VERB_FORMS: dict[str, tuple[str, str]] = {
    "alternates": ("alternate", "alternating"),
    "brings": ("bring", "bringing"),
    "carries": ("carry", "carrying"),
    "drinks": ("drink", "drinking"),
    "examines": ("examine", "examining"),
    "flips": ("flip", "flipping"),
    "gives": ("give", "giving"),
    "grabs": ("grab", "grabbing"),
    "has": ("have", "having"),
    "holds": ("hold", "holding"),
    "inspects": ("inspect", "inspecting"),
    "lays": ("lay", "laying"),
    "lifts": ("lift", "lifting"),
    "lowers": ("lower", "lowering"),
    "moves": ("move", "moving"),
    "offers": ("offer", "offering"),
    "passes": ("pass", "passing"),
    "picks": ("pick", "picking"),
    "places": ("place", "placing"),
    "pours": ("pour", "pouring"),
    "puts": ("put", "putting"),
    "raises": ("raise", "raising"),
    "relocates": ("relocate", "relocating"),
    "rests": ("rest", "resting"),
    "returns": ("return", "returning"),
    "rolls": ("roll", "rolling"),
    "rotates": ("rotate", "rotating"),
    "sets": ("set", "setting"),
    "shakes": ("shake", "shaking"),
    "sips": ("sip", "sipping"),
    "shifts": ("shift", "shifting"),
    "slides": ("slide", "sliding"),
    "switches": ("switch", "switching"),
    "takes": ("take", "taking"),
    "tilts": ("tilt", "tilting"),
    "tips": ("tip", "tipping"),
    "transfers": ("transfer", "transferring"),
    "turns": ("turn", "turning"),
    "uses": ("use", "using"),
}
#: Adverbs that may stand before a clause's verb ("repeatedly picks ...").
_ADVERBS = ("repeatedly", "carefully", "slowly", "then", "first")

#: Subjects for a third-person sentence; "their" stays (gender-neutral, as DiffH2O's captions).
SUBJECTS: tuple[str, ...] = (
    "The person",
    "A person",
    "Someone",
    "The subject",
    "The user",
    "A man",
    "A woman",
    "The participant",
)

# A verb of the table where a clause (or a coordinated verb) starts, not a noun ("a few shakes").
_THIRD_PERSON = re.compile(
    r"(?:(?<=^)|(?<=\band )|(?<=\bthen )|(?<=, )|(?<=\brepeatedly )|(?<=\bfinally ))("
    + "|".join(VERB_FORMS)
    + r")\b"
)


def _first_verb(clause: str) -> str | None:
    words = clause.split()
    while words and words[0] in _ADVERBS:
        words = words[1:]
    return words[0] if words and words[0] in VERB_FORMS else None


def convertible(clauses: Sequence[str]) -> bool:
    """Whether every clause starts with a verb of :data:`VERB_FORMS` (after an adverb)."""
    return all(_first_verb(c) is not None for c in clauses)


def to_base(text: str) -> str:
    """Third-person verbs to their base form ("picks it up and drinks" -> "pick it up and drink")."""
    return _THIRD_PERSON.sub(lambda m: VERB_FORMS[m.group(1)][0], text)


def to_second_person(text: str) -> str:
    """Imperative wording: base verbs and "your" for "their" (the person is the listener)."""
    return re.sub(r"\btheir\b", "your", to_base(text))


def to_gerund(clause: str) -> str:
    """The clause with its first verb as an -ing form ("picks up the mug" -> "picking up ...")."""
    words = clause.split()
    i = 0
    while words[i] in _ADVERBS:
        i += 1
    words[i] = VERB_FORMS[words[i]][1]
    return " ".join(words)


def capitalise(text: str) -> str:
    return text[:1].upper() + text[1:]


class Structures:
    """Builds one caption from narrator clauses in a randomly chosen structure.

    ``pick`` is the caption generator's chooser (``choice(options)``, ``chance(p)``);
    ``join(clauses)`` joins clauses with commas/"and then" as the plain captions do.
    """

    def __init__(self, pick: object, join: Callable[[list[str]], str]) -> None:
        self.pick = pick
        self.join = join

    def sentence(self, clauses: list[str], *, hand_prefix: str = "", hand_suffix: str = "") -> str:
        """One caption: plain, other subject, imperative, fronted first step or two sentences.

        ``hand_prefix`` ("Using only their right hand") and ``hand_suffix`` (", all with their
        right hand") carry the hand when the clauses leave it out.
        """
        pick = self.pick
        structures = ["plain", "plain", "plain", "subject"]
        if convertible(clauses):
            structures += ["imperative"]
            if len(clauses) >= 2:
                structures += ["fronted", "two_sentences"]
        style = pick.choice(structures)  # type: ignore[attr-defined]
        subject = "The person" if style == "plain" else pick.choice(SUBJECTS)  # type: ignore[attr-defined]
        if style == "imperative":
            body = to_second_person(self.join(clauses) + hand_suffix)
            if hand_prefix:
                return f"{to_second_person(hand_prefix)}, {body}."
            return f"{capitalise(body)}."
        if style == "fronted":
            lead = pick.choice(("After", "After", "Right after"))  # type: ignore[attr-defined]
            head = f"{lead} {to_gerund(clauses[0])}"
            rest = self.join(clauses[1:]) + hand_suffix
            body = f"{head}, {subject[0].lower() + subject[1:]} {rest}."
            return f"{hand_prefix}, {body[0].lower() + body[1:]}" if hand_prefix else body
        if style == "two_sentences":
            first = f"{subject} {clauses[0]}"
            then = pick.choice(("Then they", "After that they", "Next they"))  # type: ignore[attr-defined]
            second = f"{then} {to_base(self.join(clauses[1:]))}{hand_suffix}."
            if hand_prefix:
                first = f"{hand_prefix}, {subject[0].lower() + subject[1:]} {clauses[0]}"
            return f"{first}. {second}"
        who = subject if not hand_prefix else subject[0].lower() + subject[1:]
        body = f"{who} {self.join(clauses)}{hand_suffix}."
        return f"{hand_prefix}, {body}" if hand_prefix else body


def hand_once(hand: str, pick: object) -> tuple[str, str]:
    """(prefix, suffix) that name ``hand`` once for a caption whose clauses leave it out.

    Exactly one of them is non-empty: "Using only their right hand" / ", all with their right
    hand"; for one hand also its negation, "Without using their left hand" (meaning the right).
    """
    noun = "both hands" if hand == "both" else f"their {hand} hand"
    options: list[tuple[str, str]] = [
        ("", f", all {pick.choice(('with', 'using'))} {noun}"),  # type: ignore[attr-defined]
        ("", f", always {pick.choice(('with', 'using'))} {noun}"),  # type: ignore[attr-defined]
        (f"Using {noun}", ""),
        (f"With {noun}", ""),
    ]
    if hand == "both":
        options += [("Two-handed", ""), ("", ", using two hands")]
    else:
        other = "left" if hand == "right" else "right"
        options += [
            (f"Using only {noun}", ""),
            (f"With the {hand} hand only", ""),
            (f"Without using their {other} hand", ""),
            ("", f", without using their {other} hand"),
            ("", f", using only {noun}"),
        ]
    return pick.choice(options)  # type: ignore[attr-defined]
