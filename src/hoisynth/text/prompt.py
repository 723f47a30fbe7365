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

Actions: the classes of :data:`hoisynth.data.texts.ACTION_CLASSES`, tried from the most
specific to plain lift-and-place, because one sentence often chains several (picking up comes
before drinking): handing to someone (a recipient that is not a hand; "gives it a shake" is a
shake); passing between the hands; drinking, pouring, shaking, turning over, inspecting; a repeated
pick-and-place (counts such as "three times", "over and over"; "again" only after a pick-up verb,
since "sets it down again" is a plain return); moving to another place; lift and place.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

from hoisynth.data.texts import ACTION_CLASSES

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


# ---------------------------------------------------------------------------------- actions
_RECIPIENT_STOP = (
    r"hand|hands|other|right|left|one|table|tabletop|side|edge|end|corner|mouth|lips|face|eyes?"
    r"|chest|shoulder|level|height|front|back|middle|spot|place|position|location|sink|bowl|cup"
    r"|glass|plate|floor|itself|herself|himself|themselves|air|top|bottom|ground|far|new|ear"
    r"|ears|head|nose|body|waist|lap|knee|knees|foot|feet|upper|lower|high|low"
)
_GIVE = (
    r"(?:gives?|gave|giving|hands? (?:it|them|over|the \w+(?: \w+)?)|handed|handing|offers?"
    r"|offered|offering|pass(?:es|ed|ing)?"
    r"|presents?|presented|delivers?|delivered|reach(?:es|ed)? (?:it|them|the \w+(?: \w+)?) out"
    r"|holds? (?:it|them|the \w+(?: \w+)?) out|held out|gets passed(?: along)?|passed along)"
)
_PERSON = (
    r"someone else|somebody else|another person|the other person|(?:a|the|his|her|their|my|your)"
    r" (?:friend|guest|colleague|coworker|co-worker|neighbou?r|child|kid|brother|sister|partner"
    r"|girl|boy|man|woman|person|waiter|customer|friends)"
)

_PASS = re.compile(
    r"\boffhands?\b|\bone hand to the other\b|\bhand to hand\b|\bbetween (?:their|both|her|his) "
    r"hands\b|\bto the other hand\b|\bchanges hands\b|\bfrom one hand\b"
    r"|\b(?:passes|transfers|switches|shifts|swaps|moves)\b[^.]*?\bto (?:their|the) (?:other|"
    r"right|left) hand\b"
    r"|\b(?:gives?|pass(?:es|ed)?|handed|transfers?|transferred|switch(?:es)?|swaps?"
    r"|shift(?:s|ed)?|mov(?:es|ed)|travels?|goes)\b[^.;]*?\b(?:in)?to (?:the |his |her |their "
    r"|your |my )?(?:other|right|left)(?: hand| one)\b"
    r"|\bhands? (?:it|them|the \w+) (?:over |across )?to (?:the |his |her |their |your |my )?"
    r"(?:other|right|left)\b"
    r"|\b(?:swaps?|switch(?:es)?|transfers?) (?:it|them|the \w+(?: \w+)?) (?:in)?to (?:the |his "
    r"|her |their |your |my )?other\b"
    r"|\bends up in (?:the |his |her |their |your |my )?(?:other|right|left)\b"
    r"|\btaken over by (?:the |his |her |their |your |my )?(?:other|right|left) hand\b"
    r"|\b(?:other|right|left) hand (?:then )?takes (?:it|them)\b"
)
# A transfer ending on a bare side ("pass it over to your right") counts when the other side's
# hand is named too ("Lift it with your left hand and pass it over to your right").
_PASS_TO_BARE_SIDE = re.compile(
    r"\b(?:gives?|pass(?:es)?|hand (?:it|them)|hands (?:it|them)|transfers?|switch(?:es)?"
    r"|swaps?)\b[^.;]*?\b(?:in)?to "
    r"(?:the |his |her |their |your |my )?(right|left)\s*(?:[,.;]|$)"
)
_HANDOVER = re.compile(
    rf"\b{_GIVE}\b(?:\s+(?:it|them|over|across|along|away))*[^.;]*?\b(?:to|towards?) (?:{_PERSON}|"
    rf"(?:a|the|his|her|their|my|your|another|someone|somebody)\b(?! (?:{_RECIPIENT_STOP})\b))"
    rf"|\b(?:gives?|gave) (?:it|them|the \w+(?: \w+)?) away\b"
    rf"|\bso that (?:someone|somebody|another person)(?: else)? can take\b"
    rf"|\b(?:to|toward|towards) (?:{_PERSON})\b"
    rf"|\b(?:moves?|brings?|extends?|reach(?:es)?) (?:it|them) (?:out )?(?:to|towards?) "
    rf"(?:someone|somebody|another)\b"
    rf"|\bhands? (?:it|them) to\b|(?<!right )(?<!left )(?<!other )\bhands? over\b|\bhanded over\b"
)
_ACTION_PATTERNS: tuple[tuple[str, re.Pattern[str]], ...] = tuple(
    (name, re.compile(pattern))
    for name, pattern in (
        ("drink", r"\bdrinks?\b|\bdrinking\b|\bdrank\b|\bsips?\b|\bsipping\b|\bmouth\b|\blips\b"),
        (
            "pour",
            r"\bpours?\b|\bpoured\b|\bpouring\b|\btilts?\b|\btilted\b|\btilting\b|\btips?\b"
            r"|\btipped\b|\bempt(?:y|ies|ied|ying)\b|\bspills?\b",
        ),
        (
            "shake",
            r"\bshakes?\b|\bshaking\b|\bshaken\b|\bshook\b|\brattl\w*|\bjiggl\w*|\bwiggl\w*"
            r"|\bwav(?:es?|ed|ing) (?:it |them )?(?:about|around)\b",
        ),
        (
            "turn_over",
            r"\bturns? (?:it|them|the [a-z]+(?: [a-z]+)?) over\b|\bturned over\b|\bflip\w*"
            r"|\bupside[- ]down\b|\binvert\w*|\brolls? (?:it|them|the [a-z]+(?: [a-z]+)?) over\b"
            r"|\bbottom (?:side )?up\b|\bonto its (?:face|roof|top|head|back)\b|\bface (?:first|down)\b",
        ),
        (
            "inspect",
            r"\binspect|\bexamin|\brotat|\blooks? (?:closely )?at\b|\bin front of their eyes\b"
            r"|\ball sides\b|\bstud(?:y|ies|ied|ying)\b|\blooks? (?:it|them) over\b|\blooked at\b"
            r"|\bpeers?\b|\bcheck\w*|\bviewed\b|\b(?:closer|good|careful) look\b"
            r"|\bfrom (?:every|all|several|each) (?:angle|side|direction)s?\b|\beye (?:height|level)\b"
            r"|\bto (?:the|their|his|her|your|my) eyes\b|\bto read\b|\bto see\b|\bto look\b",
        ),
        (
            "pick_place_repeat",
            r"\brepeated(?:ly)?\b|\brepeat(?:s|ing)?\b|\brepetitive(?:ly)?\b|\bseveral times\b"
            r"|\bmultiple times\b|\btimes in a row\b|\balternat|\bagain and again\b|\bover and over\b"
            r"|\b(?:two|three|four|five|a few|a couple of|a number of|many) times\b|\btwice\b"
            r"|\bthrice\b|\bonce more\b|\ba second time\b|\bmore than once\b|\btime after time\b"
            r"|\bkeeps? (?:on )?\w+ing\b|\bup and down goes\b"
            r"|\b(?:lifts?|picks?|grabs?|raises?|takes?)\b(?: \w+){0,3} again\b",
        ),
        (
            "move",
            r"\bmoves? (?:it|them|the [a-z]+(?: [a-z]+)?) (?:over )?to\b|\bslid(?:e|es|ing)\b"
            r"|\brelocat|\breposition|\bnew (?:spot|place|position|location)\b|\banother spot\b"
            r"|\bpush(?:es|ed)?\b|\bpulls?\b|\bdrags?\b|\bsomewhere else\b"
            r"|\bdifferent (?:spot|place|position|location)\b|\b(?:further|farther) (?:away|to|left|"
            r"right|back|off)\b|\bcloser to (?:herself|himself|themselves|yourself|me|the (?:edge|front|back|middle|cent(?:er|re)|person))\b|\bmoved (?:from|to)\b|\bshift(?:s|ed)?\b"
            r"|\bcarr(?:y|ies|ied)\b[^.]*?\b(?:to|over|across)\b"
            r"|\b(?:to|toward|towards) the (?:far end|other side|corner|edge|front edge|back|front)\b"
            r"|\b(?:leaves?|left) (?:it|them) (?:on|at)\b|\b(?:taken|picked up) and left\b",
        ),
        (
            "lift_place",
            r"\blifts?\b|\blifted\b|\bpicks? (?:up\b|(?:it|them) up\b)|\bpicked up\b|\bplaces?\b"
            r"|\bputs?\b|\bsets?\b|\braises?\b|\braised\b|\bgrabs?\b|\btakes?\b|\bgrasps?\b"
            r"|\breturns?\b|\bhoists?\b|\bscoops?\b|\blowers?\b|\blaid\b|\blays?\b|\brest(?:s|ing)?\b"
            r"|\breplac\w*|\bgoes up\b|\bholds? (?:it|them) up\b|\boff the table\b",
        ),
    )
)


def parse_action_from_text(text: str) -> str | None:
    """The action class a prompt describes, or None when none is recognised (the order of the
    checks is in the module docstring). A bare "passes the X" with no hand named is a handover,
    as in DiffH2O's GRAB labels (their ``pass`` is handing to someone)."""
    lowered = text.lower()
    if _HANDOVER.search(lowered):  # before passing: "passes it to the other hand, then offers
        return "handover"  # it to someone" ends with someone else holding it
    for name, pattern in _ACTION_PATTERNS:
        if name == "pick_place_repeat" and _passes_between_hands(lowered):
            return "pass"  # after drinking ... inspecting, which a passing sentence may describe
        if pattern.search(lowered):
            return name
        if name == "inspect" and re.search(r"\bpass(?:es)?\b", lowered) and "hand" not in lowered:
            return "handover"
    return None


def _passes_between_hands(lowered: str) -> bool:
    if _PASS.search(lowered):
        return True
    bare = _PASS_TO_BARE_SIDE.search(lowered)
    if bare is None:
        return False
    other = "left" if bare.group(1) == "right" else "right"
    return bool(
        re.search(
            rf"\b{other}(?: hand\b|,| and\b)|\bwith (?:the |his |her |their |your )?{other}\b",
            lowered,
        )
    )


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
