"""Synthetic-data captions: coverage, hands, determinism, and no leak of GRAB test sentences."""

from __future__ import annotations

import random
import re
from pathlib import Path

import numpy as np
import pytest

from hoisynth.data.grab_annotations import (
    UNSEEN_TEST_OBJECTS,
    GrabAnnotations,
    object_display_name,
)
from hoisynth.data.texts import (
    ACTION_CLASSES,
    LEVELS,
    ActionStep,
    TextLabels,
    generate_texts,
    phrase_counts,
)
from hoisynth.errors import AnnotationError
from hoisynth.text.prompt import parse_action_from_text, parse_hands_from_text
from real_annotations import REAL, real_annotation_dir

REPO = Path(__file__).resolve().parents[1]
OTHER = {"right": "left", "left": "right"}


@pytest.fixture(scope="module")
def ann() -> GrabAnnotations:
    return GrabAnnotations.load(real_annotation_dir())


def plan_for(action: str, hand: str) -> list[tuple[str, str | None, str | None]]:
    """A plan per class; ``hand`` is the (first) hand. Mixes our own and choreography styles."""
    h = hand
    plans: dict[str, list[tuple[str, str | None, str | None]]] = {
        "lift_place": [("lift", h, None), ("place", h, "table")],
        "pick_place_repeat": [("pick_up", h, "table"), ("place", h, None)] * 3,
        "handover": [("lift", h, None), ("handover", h, "right_shoulder"), ("place", h, "table")],
        "inspect": [("lift", h, None), ("inspect", h, None), ("place", h, "table")],
        "drink": [
            ("pick_up", h, None),
            ("lift", None, "chest"),
            ("drink", h, None),
            ("place", h, None),
        ],
        "pour": [("lift", h, None), ("pour", h, "bowl"), ("place", h, "table")],
        "shake": [("lift", h, None), ("shake", h, None), ("place", h, "table")],
        "move": [("pick_up", h, "table"), ("move", h, "table_left")],
        "turn_over": [("pick_up", h, None), ("turn_over", h, None), ("place", h, None)],
    }
    if action == "pass":
        o = OTHER[h]
        return [("pick_up", h, None), ("pass", f"{h}->{o}", None), ("place", o, "table")]
    return plans[action]


def all_labels(object_name: str = "mug") -> list[TextLabels]:
    labels = []
    for action in ACTION_CLASSES:
        for hand in ("right", "left") if action == "pass" else ("right", "left", "both"):
            hands = "both" if action == "pass" else hand
            labels.append(TextLabels(object_name, action, plan_for(action, hand), hands, "cup"))
    labels += [
        # choreography style: one repeat step; pass labelled with its first hand
        TextLabels("banana", "pick_place_repeat", [("pick_place_repeat", "left", "table")], "left"),
        TextLabels(
            "banana",
            "pass",
            [("pick_up", "right"), ("pass", "right->left"), ("place", "left", "table")],
            "right",
        ),
        TextLabels(
            "small pyramid",
            "pick_place_repeat",
            [("pick_up", "right"), ("place", "right")] * 2
            + [("pick_up", "left"), ("place", "left"), ("pick_up", "both"), ("place", "both")],
            "both",
        ),
        TextLabels(
            "binoculars",
            "handover",
            [("pick_up", "left"), ("pass", "left->right"), ("handover", "right", "left_chest")],
            "both",
        ),
        TextLabels("cube", "move", [("lift", "right"), ("place", "right", "new_place")], "right"),
        TextLabels(
            "bowl",
            "lift_place",
            [ActionStep("pick_up", "both", "high_table"), ActionStep("place", None, "table_right")],
            "both",
        ),
    ]
    return labels


HAND_WORDS = {"right": "right hand", "left": "left hand", "both": "both hands"}


def looks_grammatical(text: str) -> bool:
    words = re.findall(r"[A-Za-z']+", text)
    repeated = any(a.lower() == b.lower() for a, b in zip(words, words[1:], strict=False))
    return (
        # One or two sentences, each starting with a capital letter (subjects, imperatives,
        # passives, "Using only their right hand, ..." structures of text_styles).
        re.fullmatch(r"([A-Z][a-z ,'-]*[a-z]\. ?){1,2}", text) is not None
        and not repeated
        and "  " not in text
        and " ," not in text
        and ",," not in text
        and ", and and" not in text
        and len(words) >= 4
    )


@pytest.mark.parametrize("labels", all_labels(), ids=lambda lab: f"{lab.action}-{lab.hands}")
def test_every_class_and_hand(labels: TextLabels) -> None:
    texts = generate_texts(labels, np.random.default_rng(3))
    assert set(texts) == set(LEVELS)
    for captions in texts.values():
        assert len(captions) == 3
        for caption in captions:
            assert looks_grammatical(caption), caption
            assert f"the {labels.object_name}" in caption.lower(), caption
    for caption in texts["simple"]:  # DiffH2O's simple texts name no hand
        assert not re.search(r"\b(right|left)\b", caption), caption
    for caption in texts["grasp"]:
        assert HAND_WORDS[labels.grasp_hand] in caption, caption
        assert parse_hands_from_text(caption) == labels.grasp_hand
    for caption in texts["detailed"]:
        used = labels.hands_used
        if used == "both":
            sides = "right hand" in caption and "left hand" in caption
            assert "both hands" in caption or sides, caption
        else:
            assert HAND_WORDS[used] in caption, caption
            assert f"{OTHER[used]} hand" not in caption and "both hands" not in caption, caption


def test_mixed_repeat_names_every_hand() -> None:
    labels = all_labels()[-4]
    assert labels.action == "pick_place_repeat" and labels.hands_used == "both"
    for seed in range(10):
        for caption in generate_texts(labels, seed)["detailed"]:
            for words in HAND_WORDS.values():
                assert words in caption, caption


def test_parsers_agree_with_labels_on_generated_texts() -> None:
    checked = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        for labels in all_labels("wine glass"):
            texts = generate_texts(labels, rng)
            for caption in texts["detailed"]:
                assert parse_hands_from_text(caption) == labels.hands_used, caption
                assert parse_action_from_text(caption) == labels.action, caption
                checked += 1
            for caption in texts["simple"]:
                assert parse_action_from_text(caption) == labels.action, caption
    assert checked == 12 * len(all_labels()) * 3


def test_determinism_and_variety() -> None:
    labels = all_labels()
    for lab in labels:
        a = generate_texts(lab, np.random.default_rng(11))
        b = generate_texts(lab, np.random.default_rng(11))
        assert a == b
        assert generate_texts(lab, random.Random(5)) == generate_texts(lab, random.Random(5))
        assert generate_texts(lab, 9) == generate_texts(lab, np.random.default_rng(9))
    differs = sum(
        generate_texts(lab, 1)["detailed"] != generate_texts(lab, 2)["detailed"] for lab in labels
    )
    assert differs >= 0.8 * len(labels)
    for level in LEVELS:
        distinct = [len(set(generate_texts(lab, 4)[level])) for lab in labels]
        assert np.mean(distinct) >= 2.0, level
        assert min(distinct) >= 2, level
    many = generate_texts(labels[0], 0, n=8)
    assert len(many["detailed"]) == 8 and len(set(many["detailed"])) >= 6


def test_pronouns_follow_number() -> None:
    plural = TextLabels("binoculars", "inspect", plan_for("inspect", "left"), "left")
    single = TextLabels("torus", "inspect", plan_for("inspect", "left"), "left")
    assert plural.is_plural and not single.is_plural
    for seed in range(5):
        for caption in generate_texts(plural, seed)["detailed"]:
            assert not re.search(r"\bit\b", caption), caption
        for caption in generate_texts(single, seed)["detailed"]:
            assert not re.search(r"\bthem\b", caption), caption


# Sequence names of real descriptions, hand-labelled by reading them (the texts stay in the
# data folder). Includes handovers "to someone on their left/right" whose side is not a hand.
HAND_LABELLED = {
    "s8_cup_drink_1": "right",
    "s8_wineglass_pass_1": "left",
    "s7_banana_pass_1": "both",
    "s4_bowl_drink_2": "both",
    "s10_teapot_pass_1": "right",
    "s1_headphones_offhand_1": "both",
    "s3_cup_pick_all": "both",
    "s10_hand_inspect_1": "right",
    "s6_waterbottle_shake_1": "right",
    "s1_cubelarge_offhand_1": "both",
    "s8_pyramidlarge_pass_1": "right",
    "s1_piggybank_pass_1": "both",
}


@REAL
def test_parse_hands_on_hand_labelled_grab_sentences(ann: GrabAnnotations) -> None:
    agree = 0
    for name, hands in HAND_LABELLED.items():
        text = ann.by_sequence(name).csv_text
        assert text is not None
        agree += parse_hands_from_text(text) == hands
    assert agree == len(HAND_LABELLED)


@REAL
def test_parse_hands_swaps_on_mirrored_descriptions(ann: GrabAnnotations) -> None:
    swap = {"right": "left", "left": "right", "both": "both", None: None}
    counts = {"right": 0, "left": 0, "both": 0, None: 0}
    for record in ann:
        if record.mirrored or record.description is None:
            continue
        hands = parse_hands_from_text(record.description)
        counts[hands] += 1
        mirrored = ann.by_id("M" + record.id).description
        assert parse_hands_from_text(mirrored) == swap[hands], mirrored
    # Almost every description names a hand; most name the right one.
    assert counts[None] < 10 and counts["right"] > counts["both"] > counts["left"] > 0


def test_parse_hands_on_own_sentences() -> None:
    cases = {
        "The person passes it to someone on their right with their left hand.": "left",
        "The person holds it on their left side.": None,
        "The person uses their right and left hands to open it.": "both",
        "The person grasps it with either their left, right, or both hands.": "both",
        "The person picks it up with one hand and passes it to the other hand.": "both",
        "The person picks it up and puts it down with the same hand.": None,
        "The person lifts it right-handed and moves it to the left.": "right",
        "The person lifts it with their left hand, then with their right hand.": "both",
        "The person lifts it, alternating hands: right, left, right.": "both",
        "The person lifts it, hands: left.": "left",
        "The person uses their right toy hand to lift a hand.": "right",
    }
    for text, hands in cases.items():
        assert parse_hands_from_text(text) == hands, text


@REAL
def test_parse_action_on_grab_labels(ann: GrabAnnotations) -> None:
    # DiffH2O's simple captions come from GRAB's action labels: offhand is a hand-to-hand pass,
    # GRAB's pass is handing to someone.
    expected = {"offhand": "pass", "pass": "handover", "inspect": "inspect", "drink": "drink"}
    expected |= {"pour": "pour", "shake": "shake", "pick_all": "lift_place"}
    records = [r for r in ann if r.action in expected and r.object != "hand"]
    hits = sum(parse_action_from_text(r.simple[0]) == expected[r.action] for r in records)
    assert hits == len(records)
    assert parse_action_from_text("The person waves.") is None


@REAL
def test_no_generated_sentence_copies_a_test_object_sentence(ann: GrabAnnotations) -> None:
    def norm(text: str) -> str:
        return re.sub(r"[^a-z]+", " ", text.lower()).strip()

    test_ids = set(ann.split("objects", "test"))
    held_out = set()
    for record in ann:
        if record.id in test_ids:
            held_out |= {norm(t) for t in (record.csv_text, record.description) if t}
    assert {r.object for r in ann if r.id in test_ids} == UNSEEN_TEST_OBJECTS
    assert len(held_out) > 400
    produced = set()
    for grab_object in sorted(UNSEEN_TEST_OBJECTS):
        for seed in range(3):
            rng = np.random.default_rng(seed)
            for labels in all_labels(object_display_name(grab_object)):
                for captions in generate_texts(labels, rng).values():
                    produced |= {norm(c) for c in captions}
    assert len(produced) > 1000
    assert not produced & held_out


@REAL
def test_style_claims_hold_on_training_descriptions(ann: GrabAnnotations) -> None:
    train = set(ann.split("objects", "train"))
    sentences = [r.csv_text for r in ann if r.id in train and r.csv_text]
    assert len(sentences) == 1124
    starts = sum(s.startswith("The person") for s in sentences) / len(sentences)
    assert starts > 0.99
    fours = phrase_counts(sentences, 4)
    hand_phrases = ["with their right hand", "using their right hand", "with their left hand"]
    counts = [fours[p] for p in hand_phrases]
    assert counts == sorted(counts, reverse=True)
    with_hand = sum(re.search("with their (right|left) hand", s) is not None for s in sentences)
    assert 0.5 < with_hand / len(sentences) < 0.55  # "52%" in the module docstring
    threes = phrase_counts(sentences, 3)
    assert threes["back on the"] > threes["someone on their"] > threes["a high table"] > 0


def test_phrase_counts_counts_each_sentence_once() -> None:
    counts = phrase_counts(["The cup, the cup.", "A cup"], 2)
    assert counts["the cup"] == 1 and counts["a cup"] == 1 and counts["cup the"] == 1
    with pytest.raises(AnnotationError):
        phrase_counts([], 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"action": "juggle"}, "unknown action class"),
        ({"hands": "third"}, "hands must be"),
        ({"plan": []}, "plan is empty"),
        ({"plan": [("wave", "right")]}, "unknown step verb"),
        ({"plan": [("lift", "left->right")]}, "has hand"),
        ({"plan": [("lift", None)]}, "needs a hand"),
        ({"plan": [("lift", "left"), ("place", "left")]}, "plan uses"),
        ({"action": "drink"}, "no 'drink' step"),
        ({"action": "pass", "plan": [("pass", None)]}, "needs hand"),
        ({"object_name": "mug{}"}, "plain noun"),
        ({"plan": [("lift", "right", "x", "y")]}, "1 to 3 items"),
    ],
)
def test_bad_labels(kwargs: dict, match: str) -> None:
    base = {
        "object_name": "mug",
        "action": "lift_place",
        "plan": [("lift", "right"), ("place", "right")],
        "hands": "right",
    }
    with pytest.raises(AnnotationError, match=match):
        TextLabels(**(base | kwargs))


def test_bad_arguments() -> None:
    labels = all_labels()[0]
    with pytest.raises(AnnotationError, match="rng"):
        generate_texts(labels, "seed")  # type: ignore[arg-type]
    with pytest.raises(AnnotationError, match="n must be"):
        generate_texts(labels, 0, n=0)
    bad_place = TextLabels(
        "mug", "handover", [("lift", "right"), ("handover", "right", "up")], "right"
    )
    with pytest.raises(AnnotationError, match="handover place"):
        generate_texts(bad_place, 0)
