"""Texts for synthetic sequences, in the style of DiffH2O's GRAB annotations.

Each synthetic sequence is labelled with an object name, an action class, the active hand(s)
and an ordered action plan; :func:`generate_texts` turns those labels into captions at DiffH2O's
three levels: ``"simple"`` (action and object, no hands), ``"detailed"`` (every step in order,
with hands and places) and ``"grasp"`` (which hand(s) first grasp the object).

What the templates follow, measured on the 1,124 csv descriptions of the unseen-object *training*
objects (``grab_annotations.csv``; :func:`phrase_counts` computes such counts; sentences of the
eight test objects were not used):

- 99.6% start with "The person"; 87% go on with "picks up", "uses their ... hand to", "repeatedly"
  or "lifts". Steps are chained with commas and "then" (74% of sentences), "and then" and
  "and finally" (15%).
- Hands are named "with their right/left hand" (52% of sentences), "using their ..." (26%),
  "with both hands"/"using both hands" (19%) and "with the same hand" (13%) once already named;
  the right hand is named in 87% of sentences, the left in 29%. A hand-to-hand pass reads
  "passes it to their left hand" / "transfers it to their left hand" (6%).
- Places: "from the table" (48%), "back on the table" (30%), "a high table" (13%); handing over
  reads "passes it to someone on their left/right" (11%) or "someone across the table", with
  heights "at chest level" (6%), "at eye level" or "at shoulder level".
- Repetition: "repeatedly" / "multiple times" / "several times" (19%), hand sequences as
  "first with their right hand, then ..., and finally with both hands".
- DiffH2O's simple captions are ``"the person <verb>s the <object>."`` and its grasp captions
  ``"the <person|human|...> <takes|grabs|grips|grasps> the <object>."`` without a hand; the grasp
  captions here add the hand (synthetic labels know it) and keep the gender-neutral subjects.

:func:`hoisynth.text.prompt.parse_hands_from_text` and
:func:`hoisynth.data.actions.parse_action_from_text` read hands and action class back from a
caption (for text-controllability checks like DiffH2O's Table 5; a test checks they give these
labels on every caption written here). For a hand-to-hand pass
the text names both hands, so its hands read back as ``"both"``; :attr:`TextLabels.hands_used`
gives that union, while :attr:`TextLabels.hands` may name the first hand.
"""

from __future__ import annotations

import random
import re
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hoisynth.data.actions import ACTION_CLASSES, parse_action_from_text
from hoisynth.data.text_styles import SUBJECTS, Structures, hand_once
from hoisynth.errors import AnnotationError

LEVELS: tuple[str, ...] = ("simple", "detailed", "grasp")

#: Step verbs of an action plan. ``lift`` picks the object up if no hand holds it yet (else
#: raises it; place: a height such as "chest"); ``place`` puts it down (place: where, None = back
#: where it came from); ``move`` carries it to a new place and sets it down; ``pass`` moves it
#: between hands (hand ``"left->right"``); ``handover`` offers it to someone (place
#: ``"<left|right|front>[_<chest|shoulder|eye>]"``); ``pick_place_repeat`` is a whole
#: repeated pick-and-place in one step.
STEP_VERBS: tuple[str, ...] = (
    "pick_up",
    "lift",
    "place",
    "move",
    "pass",
    "handover",
    "inspect",
    "drink",
    "pour",
    "shake",
    "turn_over",
    "pick_place_repeat",
)

HANDS: tuple[str, ...] = ("right", "left", "both")
TRANSFERS: tuple[str, ...] = ("left->right", "right->left")

#: The step verb an action class must contain (classes not listed need none).
_CLASS_VERB: dict[str, str] = {
    "pass": "pass",
    "handover": "handover",
    "inspect": "inspect",
    "drink": "drink",
    "pour": "pour",
    "shake": "shake",
    "turn_over": "turn_over",
}

_PLACES: dict[str, tuple[str, str]] = {
    # key -> (preposition, noun phrase)
    "table": ("on", "the table"),
    "high_table": ("on", "the high table"),
    "table_left": ("on", "the left side of the table"),
    "table_right": ("on", "the right side of the table"),
    "table_front": ("on", "the front of the table"),
    "table_back": ("on", "the back of the table"),
    "new_place": ("at", "a new spot on the table"),
}
_HEIGHTS: dict[str, tuple[str, ...]] = {
    "chest": ("chest level", "chest height"),
    "shoulder": ("shoulder level", "shoulder height"),
    "eye": ("eye level",),
    "head": ("head height",),
    "waist": ("waist level",),
}
_SIDES = ("left", "right", "front")


@dataclass(frozen=True)
class ActionStep:
    """One step of an action plan: ``verb`` (:data:`STEP_VERBS`), ``hand`` and ``place``.

    ``hand`` is ``"right"``, ``"left"``, ``"both"``, ``"left->right"``/``"right->left"`` (only for
    ``pass``) or None (the hand(s) holding the object). ``place`` is a key such as ``"table"``,
    ``"table_left"``, ``"new_place"``, ``"left_chest"`` or a free noun (``"shelf"``), or None.
    """

    verb: str
    hand: str | None = None
    place: str | None = None


def _as_step(step: Any) -> ActionStep:
    if isinstance(step, ActionStep):
        return step
    if isinstance(step, (tuple, list)):
        if not 1 <= len(step) <= 3:
            raise AnnotationError(
                f"plan step {step!r} is not (verb, hand, place); give 1 to 3 items"
            )
        return ActionStep(*step)
    if hasattr(step, "verb"):
        return ActionStep(step.verb, getattr(step, "hand", None), getattr(step, "place", None))
    raise AnnotationError(f"plan step {step!r} is not (verb, hand, place) or an ActionStep")


def _hand_sides(hand: str) -> set[str]:
    if hand == "both":
        return {"right", "left"}
    if "->" in hand:
        return set(hand.split("->"))
    return {hand}


def _sides_name(sides: set[str]) -> str:
    return "both" if len(sides) == 2 else next(iter(sides))


@dataclass(frozen=True)
class TextLabels:
    """The labels of one synthetic sequence that texts are generated from.

    Attributes:
        object_name: display name, e.g. ``"mug"``, ``"small pyramid"``.
        action: action class, one of :data:`ACTION_CLASSES`.
        plan: ordered steps (:class:`ActionStep`, ``(verb, hand, place)`` tuples or objects
            with ``verb``/``hand``/``place`` attributes).
        hands: active hand(s), ``"right"``, ``"left"`` or ``"both"``; for ``pass`` either the
            first hand or ``"both"``.
        object_family: the object's family (kept with the labels; texts use ``object_name``).
        plural: whether ``object_name`` is plural ("binoculars"); None guesses from the name.
    """

    object_name: str
    action: str
    plan: tuple[ActionStep, ...]
    hands: str
    object_family: str = ""
    plural: bool | None = None

    def __post_init__(self) -> None:
        name = " ".join(str(self.object_name).split())
        if name.lower().startswith("the "):
            name = name[4:]
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9 '\-]*", name):
            raise AnnotationError(
                f"object name {self.object_name!r} is not a plain noun; give e.g. 'mug'"
            )
        object.__setattr__(self, "object_name", name)
        if self.action not in ACTION_CLASSES:
            raise AnnotationError(
                f"unknown action class {self.action!r}; use one of {', '.join(ACTION_CLASSES)}"
            )
        if self.hands not in HANDS:
            raise AnnotationError(f"hands must be right, left or both, got {self.hands!r}")
        plan = tuple(_as_step(s) for s in self.plan)
        if not plan:
            raise AnnotationError("the action plan is empty; give at least one (verb, hand) step")
        object.__setattr__(self, "plan", plan)
        for step in plan:
            if step.verb not in STEP_VERBS:
                raise AnnotationError(
                    f"unknown step verb {step.verb!r}; use one of {', '.join(STEP_VERBS)}"
                )
            allowed = TRANSFERS if step.verb == "pass" else HANDS
            if step.hand is not None and step.hand not in allowed:
                raise AnnotationError(
                    f"step {step.verb!r} has hand {step.hand!r}; use one of {', '.join(allowed)}"
                )
            if step.verb == "pass" and step.hand is None:
                raise AnnotationError("a 'pass' step needs hand 'left->right' or 'right->left'")
        if plan[0].hand is None:
            raise AnnotationError(f"the first step {plan[0].verb!r} needs a hand")
        needed = _CLASS_VERB.get(self.action)
        if needed and all(s.verb != needed for s in plan):
            raise AnnotationError(
                f"action {self.action!r} but the plan has no {needed!r} step; add it to the plan"
            )
        used = self.hands_used
        first = plan[0].hand.split("->")[0] if plan[0].verb == "pass" else plan[0].hand
        if self.hands != used and not (self.action == "pass" and self.hands == first):
            raise AnnotationError(
                f"hands={self.hands!r} but the plan uses {used!r}; make the labels agree"
            )

    @property
    def hands_used(self) -> str:
        """``"right"``, ``"left"`` or ``"both"``: every hand any step names."""
        sides: set[str] = set()
        for step in self.plan:
            if step.hand is not None:
                sides |= _hand_sides(step.hand)
        return _sides_name(sides)

    @property
    def grasp_hand(self) -> str:
        """The hand(s) that grasp the object first."""
        hand = self.plan[0].hand
        assert hand is not None  # checked in __post_init__
        return hand.split("->")[0]

    @property
    def is_plural(self) -> bool:
        if self.plural is not None:
            return self.plural
        last = self.object_name.split()[-1].lower()
        return last.endswith("s") and not last.endswith(("ss", "us", "is", "os"))


class _Picker:
    """Uniform choices from a numpy Generator or a ``random.Random``."""

    def __init__(self, rng: np.random.Generator | random.Random | int) -> None:
        if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng = np.random.default_rng(int(rng))
        if isinstance(rng, np.random.Generator):
            self._index: Callable[[int], int] = lambda n: int(rng.integers(n))
        elif isinstance(rng, random.Random):
            self._index = rng.randrange
        else:
            raise AnnotationError(
                f"rng must be a numpy Generator, random.Random or int seed, got {type(rng)}"
            )

    def choice(self, options: Sequence[Any]) -> Any:
        return options[self._index(len(options))]

    def chance(self, p: float) -> bool:
        return self._index(1000) < int(p * 1000)


def _hand_noun(hand: str) -> str:
    return "both hands" if hand == "both" else f"their {hand} hand"


def _with_hand(hand: str, pick: _Picker) -> str:
    return f"{pick.choice(('with', 'with', 'using'))} {_hand_noun(hand)}"


def _phrasal(verb: str, particle: str, obj: str) -> str:
    """ "picks up the mug" but "picks it up"."""
    return f"{verb} {obj} {particle}" if obj in ("it", "them") else f"{verb} {particle} {obj}"


def _place_phrase(place: str | None, moving: bool) -> tuple[str, str]:
    """(preposition, noun phrase) of a place key or free noun."""
    if place is None:
        return _PLACES["table"]
    key = place.strip().lower().replace(" ", "_").replace("-", "_")
    if key in ("left", "right", "front", "back"):
        key = f"table_{key}"
    if key in ("new_spot", "new_position", "new_location"):
        key = "new_place"
    if key == "new_place" and not moving:
        return ("at", "a different spot on the table")
    if key in _PLACES:
        return _PLACES[key]
    words = " ".join(re.split(r"[_\-\s]+", place.strip()))
    if not re.fullmatch(r"[A-Za-z0-9 ']+", words):
        raise AnnotationError(f"place {place!r} is not a plain noun; give e.g. 'table' or 'shelf'")
    return ("on", words if words.lower().startswith(("the ", "a ")) else f"the {words}")


def _handover_target(place: str | None, pick: _Picker) -> str:
    side = height = None
    for token in re.split(r"[_\-\s:]+", (place or "").lower()):
        if token in _SIDES:
            side = token
        elif token in ("across", "opposite"):
            side = "front"
        elif token in _HEIGHTS:
            height = token
        elif token:
            raise AnnotationError(
                f"handover place {place!r} is not '<left|right|front>_<chest|shoulder|eye>'; "
                "give e.g. 'left_chest'"
            )
    if side in ("left", "right"):
        who = pick.choice(
            (f"someone on their {side}", f"a person on their {side}", f"someone on their {side}")
        )
        if pick.chance(0.3):
            who += " side"
    elif side == "front":
        who = pick.choice(("someone across the table", "a person across the table"))
    else:
        who = pick.choice(("someone next to them", "another person"))
    if height is not None:
        who += f" at {pick.choice(_HEIGHTS[height])}"
    return who


#: The clauses of the actions done with the object held, by step verb: ``{o}`` the object (or
#: "it" once named), ``{h}`` the hand phrase (may be empty), ``{it}`` / ``{its}`` its pronouns,
#: ``{into}`` where a pour goes (may be empty), ``{target}`` where it is moved, ``{who}`` whom
#: it is handed to.
_HELD_CLAUSES: dict[str, tuple[str, ...]] = {
    "move": (
        "moves {o} to {target}{h}",
        "slides {o} over to {target}{h}",
        "moves {o} over to {target}{h} and sets {it} down",
        "carries {o} over to {target}{h}",
        "relocates {o} to {target}{h}",
    ),
    "handover": (
        "passes {o} to {who}{h}",
        "offers {o} to {who}{h}",
        "holds {o} out to {who}{h}",
        "gives {o} to {who}{h}",
    ),
    "inspect": (
        "brings {o} in front of their eyes and rotates {it}{h} to inspect {it}",
        "rotates {o}{h} in front of their eyes to examine {it}",
        "inspects {o} closely at eye level, turning {it} around{h}",
        "holds {o} up to their eyes and turns {it} around{h} to look at {it} from all sides",
        "examines {o}{h}, rotating {it} in front of their eyes",
        "takes a close look at {o}{h}, turning {it} this way and that",
        "has a good look at {o}{h} from every side",
    ),
    "drink": (
        "brings {o} to their mouth{h} to take a sip",
        "drinks from {o}{h}",
        "takes a sip from {o}{h}",
        "raises {o} to their mouth{h} and drinks from {it}",
        "takes a drink from {o}{h}",
        "sips from {o}{h}",
    ),
    "pour": (
        "tilts {o}{h} to pour{into}",
        "pours from {o}{h}{into}",
        "tilts {o} sideways{h} as if pouring{into}",
        "tips {o} over{h} to pour out {its} contents{into}",
        "tilts {o}{h} and pours{into}",
        "pours something out of {o}{h}{into}",
    ),
    "shake": (
        "shakes {o}{h} several times",
        "shakes {o} vigorously{h}",
        "holds {o} up and shakes {it}{h} a few times",
        "shakes {o} up and down{h}",
        "gives {o} a shake{h}",
        "gives {o} a few quick shakes{h}",
        "shakes {o} back and forth{h} a few times",
    ),
    "turn_over": (
        "turns {o} over{h}",
        "flips {o} over{h}",
        "turns {o} upside down{h}",
        "rolls {o} upside down{h}",
        "flips {o}{h} so that {its} top faces down",
    ),
}


class _Narrator:
    """Turns a plan into one detailed sentence, tracking what has been said."""

    def __init__(self, labels: TextLabels, pick: _Picker) -> None:
        self.labels = labels
        self.pick = pick
        self.it = "them" if labels.is_plural else "it"
        self.its = "their" if labels.is_plural else "its"
        self.named = False
        self.holding: str | None = None
        self.last_hand: str | None = None
        self.mentioned: set[str] = set()
        self.source = "the table"
        self.picks = 0
        self.drop_hands = False

    def obj(self) -> str:
        if self.named:
            return self.it
        self.named = True
        return f"the {self.labels.object_name}"

    def hand_phrase(self, hand: str) -> str:
        """ " with their right hand" where the hand must be said, else maybe nothing."""
        if self.drop_hands:
            self.last_hand = hand
            return ""
        explicit = hand not in self.mentioned or hand != self.last_hand
        self.mentioned.add(hand)
        self.last_hand = hand
        if explicit:
            return " " + _with_hand(hand, self.pick)
        same = " with the same hand" if hand != "both" else " with both hands"
        return self.pick.choice(("", "", same))

    def must_name(self, hand: str) -> bool:
        return not self.drop_hands and (hand not in self.mentioned or hand != self.last_hand)

    # One method per verb: each returns a clause starting with a third-person verb.
    def pick_up(self, hand: str, place: str | None) -> str:
        pick = self.pick
        if place is not None:
            self.source = _place_phrase(place, moving=False)[1]
        src = self.source
        self.holding = hand
        self.picks += 1
        if self.picks > 1:
            o = self.obj()
            h = self.hand_phrase(hand)
            return pick.choice(
                (
                    f"{_phrasal('picks', 'up', o)} again{h}",
                    f"lifts {o} again{h}",
                    f"grabs {o} again{h}",
                )
            )
        if self.must_name(hand) and pick.chance(0.35):
            self.mentioned.add(hand)
            self.last_hand = hand
            o = self.obj()
            verb = pick.choice(("pick up", "pick up", "lift", "grab"))
            return f"uses {_hand_noun(hand)} to {verb} {o} from {src}"
        o = self.obj()
        h = self.hand_phrase(hand)
        return pick.choice(
            (
                f"{_phrasal('picks', 'up', o)} from {src}{h}",
                f"{_phrasal('picks', 'up', o)}{h}",
                f"lifts {o} from {src}{h}",
                f"grabs {o} from {src}{h}",
                f"takes {o} from {src}{h}",
            )
        )

    def lift(self, hand: str, place: str | None) -> str:
        if self.holding is None:
            return self.pick_up(hand, None if place in _HEIGHTS else place)
        o = self.obj()
        h = self.hand_phrase(hand)
        if place in _HEIGHTS:
            level = self.pick.choice(_HEIGHTS[place])
            return self.pick.choice((f"lifts {o} up to {level}{h}", f"raises {o} to {level}{h}"))
        return self.pick.choice((f"lifts {o} up{h}", f"raises {o}{h}", f"holds {o} up{h}"))

    def place(self, hand: str, place: str | None) -> str:
        if self.labels.action == "move" and place is not None:
            prep, target = _place_phrase(place, moving=True)
            if target != self.source:
                return self.move(hand, place)
        prep, target = _place_phrase(place, moving=False)
        back = place is None or target == self.source
        if place is None:
            target = self.source
        self.holding = None
        o = self.obj()
        h = self.hand_phrase(hand)
        if back:
            return self.pick.choice(
                (
                    f"places {o} back {prep} {target}{h}",
                    f"puts {o} back {prep} {target}{h}",
                    f"returns {o} to {target}{h}",
                    f"sets {o} back down {prep} {target}{h}",
                    f"puts {o} back down {prep} {target}{h}",
                )
            )
        return self.pick.choice(
            (
                f"places {o} {prep} {target}{h}",
                f"puts {o} down {prep} {target}{h}",
                f"sets {o} down {prep} {target}{h}",
            )
        )

    def move(self, hand: str, place: str | None) -> str:
        _, target = _place_phrase(place or "new_place", moving=True)
        self.holding = None
        return self._held("move", hand, target=target)

    def pass_(self, hand: str, place: str | None) -> str:
        source, receiver = hand.split("->")
        o = self.obj()
        from_to = (
            f"passes {o} from their {source} hand to their {receiver} hand",
            f"shifts {o} from their {source} hand to their {receiver} hand",
        )
        to_only = (
            f"passes {o} to their {receiver} hand",
            f"transfers {o} to their {receiver} hand",
            f"switches {o} over to their {receiver} hand",
        )
        needs_source = not self.drop_hands and source not in self.mentioned
        options = from_to if needs_source else to_only + from_to[:1]
        self.mentioned |= {source, receiver}
        self.last_hand = receiver
        self.holding = receiver
        return self.pick.choice(options)

    def handover(self, hand: str, place: str | None) -> str:
        who = _handover_target(place, self.pick)  # drawn before the object and hand phrases
        return self._held("handover", hand, who=who)

    def inspect(self, hand: str, place: str | None) -> str:
        return self._held("inspect", hand)

    def drink(self, hand: str, place: str | None) -> str:
        return self._held("drink", hand)

    def pour(self, hand: str, place: str | None) -> str:
        into = f" into {_place_phrase(place, moving=False)[1]}" if place else ""
        return self._held("pour", hand, into=into)

    def shake(self, hand: str, place: str | None) -> str:
        return self._held("shake", hand)

    def turn_over(self, hand: str, place: str | None) -> str:
        return self._held("turn_over", hand)

    def _held(self, verb: str, hand: str, **extra: str) -> str:
        """A clause of :data:`_HELD_CLAUSES`: the object named (or "it"), then the hand phrase,
        then one template drawn, in that order (the order the picker is asked in)."""
        o = self.obj()
        h = self.hand_phrase(hand)
        names = dict(o=o, h=h, it=self.it, its=self.its, **extra)
        return self.pick.choice(tuple(t.format(**names) for t in _HELD_CLAUSES[verb]))

    def pick_place_repeat(self, hand: str, place: str | None) -> str:
        prep, target = _place_phrase(place, moving=False)
        self.holding = None
        self.picks += 2
        o = self.obj()
        it = self.it
        h = self.hand_phrase(hand)
        if o == it:
            body = f"repeatedly picks {it} up and puts {it} down {prep} {target}{h}"
        else:
            body = f"repeatedly picks up and puts down {o} {prep} {target}{h}"
        return self.pick.choice(
            (
                body,
                f"picks up {o} and puts {it} back {prep} {target}{h} several times",
                f"lifts {o} and sets {it} back down{h}, repeating this several times",
                f"lifts and places {o}{h} multiple times",
            )
        )

    def clause(self, step: ActionStep) -> str:
        hand = step.hand or self.holding or self.last_hand or self.labels.grasp_hand
        method = self.pass_ if step.verb == "pass" else getattr(self, step.verb)
        return method(hand, step.place)


def _join(clauses: list[str], pick: _Picker) -> str:
    if len(clauses) == 1:
        return clauses[0]
    if len(clauses) == 2:
        a, b = clauses
        return pick.choice((f"{a} and {b}", f"{a} and then {b}", f"{a}, then {b}"))
    head, last = clauses[:-1], clauses[-1]
    return pick.choice(
        (
            ", ".join(head) + ", and then " + last,
            ", ".join(head) + " and " + last,
            head[0] + ", then " + ", ".join(head[1:]) + ", and finally " + last,
        )
    )


def _sentence(body: str) -> str:
    return f"The person {body}."


_REPEAT_VERBS = {"pick_up", "lift", "place", "move"}


def _repeat_cycles(labels: TextLabels) -> list[str] | None:
    """Hands of each pick-and-place cycle if the plan is only uniform cycles, else None."""
    if any(s.verb not in _REPEAT_VERBS for s in labels.plan):
        return None
    cycles: list[list[str]] = []
    holding = False
    for step in labels.plan:
        if step.verb == "pick_up" or (step.verb == "lift" and not holding):
            cycles.append([])
            holding = True
        if not cycles:
            return None
        if step.hand is not None:
            cycles[-1].append(step.hand)
        if step.verb in ("place", "move"):
            holding = False
    hands = []
    for cycle in cycles:
        if not cycle or len(set(cycle)) != 1:
            return None
        hands.append(cycle[0])
    return hands if len(hands) >= 2 else None


def _repeat_sentence(labels: TextLabels, hands: list[str], pick: _Picker) -> str:
    name = f"the {labels.object_name}"
    it = "them" if labels.is_plural else "it"
    runs: list[str] = []
    for hand in hands:
        if not runs or runs[-1] != hand:
            runs.append(hand)
    source = next((s.place for s in labels.plan if s.verb == "pick_up" and s.place), None)
    prep, target = _place_phrase(source, moving=False)
    if len(runs) == 1:
        h = _with_hand(runs[0], pick)
        times = ("two", "three", "four", "five", "six")[min(len(hands), 6) - 2]
        return _sentence(
            pick.choice(
                (
                    f"repeatedly picks up and puts down {name} {prep} {target}, always {h}",
                    f"picks up {name} {h} and puts {it} back {prep} {target}, "
                    "repeating this several times",
                    f"lifts {name} {h} and places {it} back down, {times} times in a row",
                    f"repeatedly lifts {name} from {target} {h} and sets {it} back down",
                )
            )
        )
    phrases = [_with_hand(hand, pick) for hand in runs]
    if len(phrases) == 2:
        sequence = f"first {phrases[0]} and then {phrases[1]}"
    else:
        sequence = f"first {phrases[0]}, then " + ", then ".join(phrases[1:-1])
        sequence += f", and finally {phrases[-1]}"
    options = [
        f"repeatedly picks up and puts down {name} {prep} {target}, {sequence}",
        f"picks up and places {name} multiple times, {sequence}",
    ]
    if len(set(runs)) == 2 and len(runs) >= 3:
        first, second = (_hand_noun(h) for h in runs[:2])
        options.append(
            f"alternates between {first} and {second} to repeatedly pick up and put down {name}"
        )
    return _sentence(pick.choice(options))


def _detailed(labels: TextLabels, pick: _Picker) -> str:
    if labels.action == "pick_place_repeat":
        cycles = _repeat_cycles(labels)
        if cycles is not None and pick.chance(0.6):
            return _repeat_sentence(labels, cycles, pick)
    narrator = _Narrator(labels, pick)
    single = labels.hands_used if labels.hands_used == labels.hands else None
    no_pass = all(s.verb != "pass" for s in labels.plan)
    uniform = all(s.hand in (None, single) for s in labels.plan)
    prefix = suffix = ""
    if single is not None and no_pass and uniform and len(labels.plan) >= 2 and pick.chance(0.3):
        # The hand said once: "Using only their right hand, the person ..." or "..., all
        # using their right hand."
        narrator.drop_hands = True
        prefix, suffix = hand_once(single, pick)
    clauses = [narrator.clause(step) for step in labels.plan]
    if labels.action == "pick_place_repeat" and not _says_repeat(_join(clauses, pick)):
        clauses[-1] += ", repeating this several times"
    structures = Structures(pick, lambda parts: _join(parts, pick))
    return structures.sentence(clauses, hand_prefix=prefix, hand_suffix=suffix)


def _says_repeat(body: str) -> bool:
    return parse_action_from_text(body) == "pick_place_repeat"


_SIMPLE: dict[str, tuple[str, ...]] = {
    "lift_place": (
        "lifts {o}",
        "picks up {o}",
        "lifts and places {o}",
        "picks up and puts down {o}",
    ),
    "pick_place_repeat": (
        "repeatedly lifts {o}",
        "repeatedly picks up and puts down {o}",
        "lifts {o} several times",
        "picks up {o} again and again",
    ),
    "pass": (
        "offhands {o}",
        "passes {o} from one hand to the other",
        "switches {o} between their hands",
        "transfers {o} to the other hand",
    ),
    "handover": (
        "hands over {o} to someone",
        "passes {o} to someone else",
        "gives {o} to another person",
        "offers {o} to someone",
    ),
    "inspect": (
        "inspects {o}",
        "examines {o}",
        "looks closely at {o}",
        "rotates {o} to inspect {it}",
    ),
    "drink": ("drinks from {o}", "takes a sip from {o}", "brings {o} to their mouth"),
    "pour": ("pours from {o}", "tilts {o} to pour", "pours something out of {o}"),
    "shake": ("shakes {o}", "shakes {o} a few times", "picks up and shakes {o}"),
    "move": ("moves {o} to a new place", "relocates {o} on the table", "moves {o} to another spot"),
    "turn_over": ("turns {o} over", "flips {o} over", "turns {o} upside down"),
}


#: Simple captions in the passive voice ("The mug is lifted and put back down.").
_SIMPLE_PASSIVE: dict[str, tuple[str, ...]] = {
    "lift_place": ("{O} {be} lifted and put back down", "{O} {be} picked up and set down again"),
    "pick_place_repeat": (
        "{O} {be} picked up and put down again and again",
        "{O} {be} lifted several times",
    ),
    "pass": ("{O} {be} passed from one hand to the other", "{O} {be} moved to the other hand"),
    "handover": ("{O} {be} handed to someone else", "{O} {be} given to another person"),
    "inspect": ("{O} {be} examined closely", "{O} {be} looked at from all sides"),
    "drink": ("{O} {be} brought to the mouth for a sip", "{O} {be} used to drink from"),
    "pour": ("{O} {be} tilted to pour", "{O} {be} tipped as if pouring"),
    "shake": ("{O} {be} shaken", "{O} {be} shaken a few times"),
    "move": ("{O} {be} moved to another spot", "{O} {be} carried to a new place on the table"),
    "turn_over": ("{O} {be} turned over", "{O} {be} flipped upside down"),
}


def _simple(labels: TextLabels, pick: _Picker) -> str:
    it = "them" if labels.is_plural else "it"
    name = f"the {labels.object_name}"
    if pick.chance(0.15):
        template = pick.choice(_SIMPLE_PASSIVE[labels.action])
        be = "are" if labels.is_plural else "is"
        return template.format(O=name[0].upper() + name[1:], be=be) + "."
    template = pick.choice(_SIMPLE[labels.action])
    subject = pick.choice(SUBJECTS) if pick.chance(0.2) else "The person"
    return f"{subject} {template.format(o=name, it=it)}."


def _grasp(labels: TextLabels, pick: _Picker) -> str:
    hand = labels.grasp_hand
    subject = pick.choice(("person", "person", "human", "individual"))
    verb = pick.choice(("grasps", "grabs", "grips", "takes", "takes hold of"))
    noun = f"the {labels.object_name}"
    if pick.chance(0.2) and hand != "both":
        return f"The {subject} {verb} {noun} in their {hand} hand."
    return f"The {subject} {verb} {noun} {_with_hand(hand, pick)}."


_LEVEL_MAKERS: dict[str, Callable[[TextLabels, _Picker], str]] = {
    "simple": _simple,
    "detailed": _detailed,
    "grasp": _grasp,
}


def generate_texts(
    labels: TextLabels, rng: np.random.Generator | random.Random | int, n: int = 3
) -> dict[str, list[str]]:
    """``n`` captions per level (``"simple"``, ``"detailed"``, ``"grasp"``) for ``labels``.

    Captions of a level are distinct while the templates allow it (duplicates fill up after
    40 tries). The result depends only on ``labels`` and the state of ``rng``.
    """
    if n < 1:
        raise AnnotationError(f"n must be at least 1, got {n}")
    pick = _Picker(rng)
    out: dict[str, list[str]] = {}
    for level in LEVELS:
        make = _LEVEL_MAKERS[level]
        texts: list[str] = []
        for _ in range(40):
            text = make(labels, pick)
            if text not in texts:
                texts.append(text)
            if len(texts) == n:
                break
        while len(texts) < n:
            texts.append(texts[len(texts) % max(1, len(set(texts)))])
        out[level] = texts
    return out


def phrase_counts(sentences: Iterable[str], n: int) -> Counter[str]:
    """How many sentences contain each lower-cased word ``n``-gram (counted once per sentence)."""
    if n < 1:
        raise AnnotationError(f"n-gram length must be at least 1, got {n}")
    counts: Counter[str] = Counter()
    for sentence in sentences:
        words = re.findall(r"[a-z']+", sentence.lower())
        counts.update({" ".join(words[i : i + n]) for i in range(len(words) - n + 1)})
    return counts
