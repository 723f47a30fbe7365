"""The paraphrase set: prompts written by hand in words the synthetic captions do not use.

``assets/prompts/paraphrases_v1.tsv`` holds 205 sentences for the unseen test objects, each
with its action class and named hands, in two halves: ``dev`` (its failures guided the design
of :mod:`hoisynth.text.prompt`) and ``test`` (only measured). It is never used for training.
:func:`template_overlap` tells which sentences share a word 4-gram with the caption generator's
output (common English such as "back on the table" does), so figures can be given for the
sentences that share none too.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from hoisynth.errors import HoisynthError

if TYPE_CHECKING:
    from hoisynth.data.texts import TextLabels
    from hoisynth.eval.recognition import ActionRecognizer
    from hoisynth.pipeline import GenerationConfig, HOIPipeline

PARAPHRASE_FILE = (
    Path(__file__).resolve().parent.parent / "assets" / "prompts" / "paraphrases_v1.tsv"
)
SPLITS = ("dev", "test")
_HANDS = ("right", "left", "both", "none")


@dataclass(frozen=True)
class ParaphrasePrompt:
    """One sentence of the set: ``hands`` is ``"none"`` where the sentence names no hand."""

    split: str
    action: str
    hands: str
    object: str
    text: str


def load_paraphrase_set(
    split: str | None = None, path: str | Path = PARAPHRASE_FILE
) -> list[ParaphrasePrompt]:
    """The set's sentences (``split`` "dev" or "test", None: both), in file order."""
    from hoisynth.data.objects import list_builtin_objects
    from hoisynth.text.prompt import ACTION_CLASSES

    if split is not None and split not in SPLITS:
        raise HoisynthError(f"unknown paraphrase split {split!r}; use 'dev' or 'test'")
    path = Path(path)
    if not path.is_file():
        raise HoisynthError(f"paraphrase file {path} not found; reinstall hoisynth")
    lines = [
        line for line in path.read_text(encoding="utf-8").splitlines() if not line.startswith("#")
    ]
    rows = []
    objects = set(list_builtin_objects())
    for number, row in enumerate(csv.DictReader(lines, delimiter="\t"), start=2):
        prompt = ParaphrasePrompt(**{k: (v or "").strip() for k, v in row.items()})
        if (
            prompt.split not in SPLITS
            or prompt.action not in ACTION_CLASSES
            or prompt.hands not in _HANDS
            or prompt.object not in objects
            or not prompt.text
        ):
            raise HoisynthError(f"{path.name} row {number} has a bad label: {row}; fix the row")
        if split is None or prompt.split == split:
            rows.append(prompt)
    return rows


def _four_grams(text: str) -> set[str]:
    words = re.findall(r"[a-z']+", text.lower())
    return {" ".join(words[i : i + 4]) for i in range(len(words) - 3)}


def template_overlap(prompts: Iterable[ParaphrasePrompt], seeds: int = 20) -> list[bool]:
    """Per prompt, whether it shares a word 4-gram with the synthetic captions of its object's
    display names (all action classes and hands, ``seeds`` draws of 4 captions per level)."""
    import numpy as np

    from hoisynth.data.texts import generate_texts

    prompts = list(prompts)
    grams: set[str] = set()
    for labels in _all_text_labels():
        for seed in range(seeds):
            for captions in generate_texts(labels, np.random.default_rng(seed), n=4).values():
                for caption in captions:
                    grams |= _four_grams(caption)
    return [bool(_four_grams(p.text) & grams) for p in prompts]


def _all_text_labels() -> list[TextLabels]:
    """One TextLabels per action class and hand for every test object's display name."""
    from hoisynth.data.texts import ActionStep, TextLabels

    names = (
        "mug",
        "apple",
        "toy train",
        "elephant",
        "alarm clock",
        "small pyramid",
        "medium cylinder",
        "large torus",
    )
    plans = {
        "lift_place": lambda h: [("lift", h, None), ("place", h, "table")],
        "pick_place_repeat": lambda h: [("pick_place_repeat", h, None)],
        "pass": lambda h: [
            ("lift", "right", None),
            ("pass", "right->left", None),
            ("place", "left", "table"),
        ],
        "handover": lambda h: [("lift", h, None), ("handover", h, "right_shoulder")],
        "inspect": lambda h: [("lift", h, None), ("inspect", h, None), ("place", h, "table")],
        "drink": lambda h: [("lift", h, None), ("drink", h, None), ("place", h, "table")],
        "pour": lambda h: [("lift", h, None), ("pour", h, None), ("place", h, "table")],
        "shake": lambda h: [("lift", h, None), ("shake", h, None), ("place", h, "table")],
        "move": lambda h: [("lift", h, None), ("move", h, "new_place")],
        "turn_over": lambda h: [("lift", h, None), ("turn_over", h, None), ("place", h, "table")],
    }
    out = []
    for name in names:
        for action, plan in plans.items():
            for hand in ("right", "left", "both"):
                if action == "pass" and hand != "right":
                    continue
                steps = tuple(ActionStep(*step) for step in plan(hand))
                out.append(TextLabels(name, action, steps, "both" if action == "pass" else hand))
    return out


@dataclass
class ParaphraseResult:
    """How generations from the paraphrase prompts follow them.

    Attributes:
        prompts: the prompts generated from.
        recognized: per prompt, the action class the recognizer reads in the motion.
        active_hands: per prompt, the hand(s) that hold the object after the grasp.
        action_accuracy: share of prompts whose motion is recognized as the prompt's action.
        hands_accuracy: share of the prompts naming hands whose named hands act.
        functional: per prompt, the functional checks of its motion
            (:func:`hoisynth.eval.functional.functional_metrics`; empty when not asked for).
        evaluator_actions, forward_prob: per prompt, the motion-text evaluator's action and
            its probability that the motion runs forward (empty without an evaluator).
    """

    prompts: list[ParaphrasePrompt]
    recognized: list[str]
    active_hands: list[str]
    action_accuracy: float
    hands_accuracy: float
    functional: list[dict[str, float]] = field(default_factory=list)
    evaluator_actions: list[str] = field(default_factory=list)
    forward_prob: list[float] = field(default_factory=list)

    def summary(self, mask: Sequence[bool] | None = None) -> dict[str, float]:
        """The figures of the prompts where ``mask`` is true (all by default): ``n``,
        ``ar`` (recognizer), ``ar_evaluator`` (the motion-text evaluator's action head) and
        ``ar_dir`` (its action **and** read forward), ``hands`` (named hands act, over the
        prompts naming hands), the mean of each functional check (NaN ones left out) and
        ``ar_dir_<action>`` per action."""
        import numpy as np

        keep = [True] * len(self.prompts) if mask is None else list(mask)
        if len(keep) != len(self.prompts):
            raise HoisynthError(f"mask has {len(keep)} entries for {len(self.prompts)} prompts")
        idx = [i for i, k in enumerate(keep) if k]
        nan = float("nan")
        out: dict[str, float] = {"n": float(len(idx))}
        if not idx:
            return out
        out["ar"] = float(np.mean([self.recognized[i] == self.prompts[i].action for i in idx]))
        named = [i for i in idx if self.prompts[i].hands != "none"]
        out["hands"] = (
            float(np.mean([self.active_hands[i] == self.prompts[i].hands for i in named]))
            if named
            else nan
        )
        if self.evaluator_actions:
            hit = [self.evaluator_actions[i] == self.prompts[i].action for i in idx]
            fwd = [self.forward_prob[i] > 0.5 for i in idx]
            out["ar_evaluator"] = float(np.mean(hit))
            out["ar_dir"] = float(np.mean([h and f for h, f in zip(hit, fwd, strict=True)]))
            for action in sorted({self.prompts[i].action for i in idx}):
                sel = [k for k, i in enumerate(idx) if self.prompts[i].action == action]
                out[f"ar_dir_{action}"] = float(np.mean([hit[k] and fwd[k] for k in sel]))
        if self.functional:
            for key in self.functional[0]:
                vals = np.array([self.functional[i][key] for i in idx], np.float64)
                vals = vals[np.isfinite(vals)]
                out[key] = float(vals.mean()) if vals.size else nan
        return out


def evaluate_paraphrases(
    pipe: HOIPipeline,
    prompts: list[ParaphrasePrompt],
    recognizer: ActionRecognizer | None = None,
    seed: int = 0,
    progress: bool = True,
    config: GenerationConfig | None = None,
    functional: bool = True,
    evaluator: str | None = None,
) -> ParaphraseResult:
    """Generate one motion per prompt (on its object, seed ``seed`` + row) and read back its
    action and hands, (``functional``) the functional checks of each motion with the prompt's
    text, and (``evaluator``: ``"default"`` or a path) the motion-text evaluator's action and
    time direction. ``recognizer`` defaults to the shipped one, ``config`` to the pipeline's
    defaults."""
    import numpy as np
    from tqdm import tqdm

    from hoisynth.eval.recognition import DEFAULT_RECOGNIZER, embed_sequences, load_recognizer

    recognizer = recognizer or load_recognizer(DEFAULT_RECOGNIZER)
    from hoisynth.eval.functional import functional_metrics

    seqs, hands, checks = [], [], []
    for k, prompt in enumerate(tqdm(prompts, desc="paraphrases", disable=not progress)):
        seq = pipe.generate(prompt.text, prompt.object, 1, seed + k, config)[0]
        seqs.append(seq)
        hands.append(pipe.summarize([seq])[0]["active_hands"])
        if functional:
            checks.append(functional_metrics(seq, pipe.hand_model, prompt.text).values())
    _, logits = embed_sequences(recognizer, seqs, pipe.hand_model)
    recognized = [recognizer.classes[i] for i in np.asarray(logits).argmax(1)]
    ev_actions: list[str] = []
    forward: list[float] = []
    if evaluator is not None:
        from hoisynth.eval.motion_text import load_evaluator

        model = load_evaluator(evaluator)
        feats = model.embed(seqs, pipe.hand_model)
        ev_actions = [model.classes[i] for i in np.asarray(feats.action_logits).argmax(1)]
        forward = [float(v) for v in np.asarray(feats.forward_prob)]
    named = [(p.hands, h) for p, h in zip(prompts, hands, strict=True) if p.hands != "none"]
    return ParaphraseResult(
        prompts=list(prompts),
        recognized=recognized,
        active_hands=hands,
        action_accuracy=float(
            np.mean([r == p.action for r, p in zip(recognized, prompts, strict=True)])
        ),
        hands_accuracy=float(np.mean([want == got for want, got in named]))
        if named
        else float("nan"),
        functional=checks,
        evaluator_actions=ev_actions,
        forward_prob=forward,
    )
