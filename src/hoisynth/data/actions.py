"""The action classes and the words that name them: which action class a sentence describes.

One reader shared by the caption writer (:mod:`hoisynth.data.texts`, which checks that a caption
of a repeated pick-and-place reads as one) and the prompt parser (:mod:`hoisynth.text.prompt`,
which gives it to callers as part of a :class:`~hoisynth.text.prompt.Prompt`). It sits in
``data`` because the caption writer below ``text`` needs it; ``text.prompt`` re-exports it.

The classes are tried from the most specific to plain lift-and-place, because one sentence
often chains several (picking up comes before drinking): handing to someone (a recipient that
is not a hand; "gives it a shake" is a shake); passing between the hands; drinking, pouring,
shaking, turning over, inspecting; a repeated pick-and-place (counts such as "three times",
"over and over"; "again" only after a pick-up verb, since "sets it down again" is a plain
return); moving to another place; lift and place.
"""

from __future__ import annotations

import re

__all__ = ["ACTION_CLASSES", "parse_action_from_text"]

#: Action classes texts can be generated for (and read back from a sentence).
ACTION_CLASSES: tuple[str, ...] = (
    "lift_place",
    "pick_place_repeat",
    "pass",
    "handover",
    "inspect",
    "drink",
    "pour",
    "shake",
    "move",
    "turn_over",
)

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


# "pours (out) a drink", "as if tipping out a drink": the drink is what is poured, not drunk.
_POURED_DRINK = re.compile(
    r"\b((?:pour|tip|tilt|empt)\w*(?: (?:it|them|out|over))*(?: (?:a|the|some|another|its|"
    r"their|his|her|your))?) drinks?\b"
)


def parse_action_from_text(text: str) -> str | None:
    """The action class a prompt describes, or None when none is recognised (the order of the
    checks is in the module docstring). A bare "passes the X" with no hand named is a handover,
    as in DiffH2O's GRAB labels (their ``pass`` is handing to someone)."""
    lowered = _POURED_DRINK.sub(r"\1 liquid", text.lower())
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
