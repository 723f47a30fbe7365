"""Prompt parsing (hands and action class) on sentences in other words than the captions'."""

from __future__ import annotations

import pytest

from hoisynth.errors import HoisynthError
from hoisynth.eval.paraphrases import load_paraphrase_set, template_overlap
from hoisynth.text.prompt import Prompt, parse_prompt
from hoisynth.text.prompt_code import HAND_SLOTS, prompt_code


@pytest.mark.parametrize(
    ("text", "hands", "action"),
    [
        # The misreadings the rules of hoisynth 0.1 made (issue 14's examples).
        ("Someone picks up the mug and puts it back.", None, "lift_place"),
        ("She gives the bottle a shake with her left hand.", "left", "shake"),
        ("He lifts the box two-handed and sets it down.", "both", "lift_place"),
        ("With one hand on each side, the bowl is raised.", "both", "lift_place"),
        ("Without using the right hand, lift the cup.", "left", "lift_place"),
        ("Not with the left hand: the right one lifts the cup.", "right", "lift_place"),
        # Sides that are not hands, "right"/"left" that are not sides.
        ("The mug is handed to the man on the right.", None, "handover"),
        ("Put the mug right back.", None, "lift_place"),
        ("He lifts the apple with his right hand and then left it there.", "right", "lift_place"),
        ("Push the mug to the right side of the table with the left hand.", "left", "move"),
        # Between the hands vs to someone else.
        ("Take the cup with the left hand and pass it over to your right.", "both", "pass"),
        ("He gives it to his right hand.", "both", "pass"),
        ("It is moved from the right hand over to the left hand.", "both", "pass"),
        ("She offers the cup to a friend.", None, "handover"),
        (
            "The right hand passes it to the left hand, then offers it to someone.",
            "both",
            "handover",
        ),
        # Counts, and "again" that only returns the object.
        ("Lift the cup three times.", None, "pick_place_repeat"),
        ("Lift the cup and set it down again.", None, "lift_place"),
        ("Lift the cup, set it down and lift it again.", None, "pick_place_repeat"),
        ("The person shakes the mug a few times.", None, "shake"),
        ("The person waves.", None, None),
        # A drink that is poured is not drunk (found on a new sentence in session 7).
        ("With both hands she tips it forward as if pouring out a drink.", "both", "pour"),
        ("The person pours a drink from the bottle.", None, "pour"),
        ("She takes a drink from the mug.", None, "drink"),
        ("He drinks from the cup, then tips it over to empty it.", None, "drink"),
    ],
)
def test_parse_prompt(text: str, hands: str | None, action: str | None) -> None:
    assert parse_prompt(text) == Prompt(text, hands, action)


def test_prompt_code_is_the_parsed_prompt() -> None:
    code = prompt_code("Holding the mug two-handed, she drinks from it.")
    assert code[HAND_SLOTS.index("both")] == 1.0 and code.sum() == 2.0


def test_paraphrase_set_is_well_formed() -> None:
    every = load_paraphrase_set()
    dev, test = load_paraphrase_set("dev"), load_paraphrase_set("test")
    assert len(every) == len(dev) + len(test) >= 200 and len(test) >= 100
    assert len({p.text for p in every}) == len(every)
    assert {p.action for p in test} == {p.action for p in dev} and len(
        {p.action for p in test}
    ) == 10
    with pytest.raises(HoisynthError, match="split"):
        load_paraphrase_set("train")


def test_parser_reads_the_held_out_paraphrases() -> None:
    """On the held-out half (never used to design the rules): the actions and hands the
    sentences name, also on the sentences that share no word 4-gram with any caption."""
    test = load_paraphrase_set("test")
    novel = [
        p for p, shared in zip(test, template_overlap(test, seeds=4), strict=True) if not shared
    ]
    # 51 before the caption grammar learnt imperatives, fronted hands and light verbs; 34 now.
    assert len(novel) >= 30
    for subset in (test, novel):
        parsed = [parse_prompt(p.text) for p in subset]
        action = sum((q.action or "none") == p.action for q, p in zip(parsed, subset, strict=True))
        hands = sum((q.hands or "none") == p.hands for q, p in zip(parsed, subset, strict=True))
        assert action >= 0.9 * len(subset) and hands >= 0.9 * len(subset), (action, hands)


def test_prompt_codes_of_the_training_captions_are_their_labels() -> None:
    """The shipped model was trained on codes of synthetic captions: parsing them must give the
    labels they were written from (hands as named, with ``None`` where a caption names none)."""
    import numpy as np

    from hoisynth.data.texts import generate_texts
    from test_texts import all_labels

    for seed in range(3):
        for labels in all_labels("alarm clock"):
            for level, captions in generate_texts(labels, np.random.default_rng(seed)).items():
                for caption in captions if level != "grasp" else ():  # grasp: no action
                    prompt = parse_prompt(caption)
                    assert prompt.action == labels.action, caption
                    if level == "detailed":
                        assert prompt.hands == labels.hands_used, caption
