"""Scene-conditioned generation measured on held-out scenes, next to models without the scene.

:func:`evaluate_scene_generation` takes a scene data set's split (``data synth --scenes``: the
test split has unseen objects, every sequence its own sampled scene) and, per sequence, its
scene, goal (``labels["scene_goal"]``), object and first detailed caption. Each model generates
one sample for that caption and object (the same seed for every model); a model whose
interaction stage takes a scene gets the scene (moved to the object's place,
:func:`~hoisynth.scene.training.object_centred_scene`, as in training), the others do not. The
sample is measured against that scene with :func:`~hoisynth.scene.metrics.sequence_scene_metrics`
(hand-scene and object-scene penetration with and without the table, goal reaching); the
ground truth is measured the same way in its own scene. :func:`format_scene_table` prints the
rows as a Markdown table (``hoisynth scene eval``).

A model given as ``FOLDER@PRESET`` (``default@full``, ``default@goal``) runs with scene
guidance (:mod:`hoisynth.scene.guidance`: the same weights, the scene used at sampling time);
the same folder without ``@`` is the same model without the scene. Every row also gets ``ar``:
the share of motions the shipped action recognizer reads as the sequence's action (a goal
placement, ``move``, counts as ``lift_place``: the recognizer was trained before ``move``
existed, and a goal placement is a lift, carry and put-down). That reading is unfair to goal
placements (it reads the ground truth's own as ``lift_place`` a quarter of the time), so every
row also gets the move-aware reading of the shipped motion-text evaluator
(:mod:`hoisynth.eval.motion_text`, 10 classes, ``move`` among them) with the labels the
scene texts carry: ``ar_mt`` (its action head's top-1 is the sequence's action) and
``ar_mt_dir`` (that, and its direction head reads the motion forward, as the benchmark's
AR dir).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from hoisynth.scene.metrics import sequence_scene_metrics, summarize

GROUND_TRUTH = "ground truth"
#: Actions the shipped recognizer does not know, read as the class it does.
RECOGNIZED_AS = {"move": "lift_place"}


def split_model_spec(spec: str | Path) -> tuple[str, str | None]:
    """``"FOLDER@PRESET"`` -> (folder, preset); a folder without a known preset -> (folder, None)."""
    from hoisynth.scene.guidance import PRESETS

    folder, sep, preset = str(spec).rpartition("@")
    if sep and preset in PRESETS and folder:
        return folder, preset
    if sep and folder and "/" not in preset:
        raise ValueError(
            f"unknown scene guidance preset {preset!r} in {spec!r}; use {' or '.join(PRESETS)}"
        )
    return str(spec), None


def caption_of(texts: dict[str, list[str]]) -> str:
    """The first detailed caption (else the first of any level)."""
    for level in ("detailed", "simple", "grasp"):
        if texts.get(level):
            return texts[level][0]
    raise ValueError("the sequence has no caption")


def evaluate_scene_generation(
    data: str | Path | list[str | Path],
    models: dict[str, str | Path],
    split: str = "test",
    max_items: int | None = None,
    seed: int = 0,
    steps: int | None = None,
    frame_stride: int = 2,
    progress: bool = True,
) -> dict[str, dict[str, float]]:
    """``{row: summary}`` for the ground truth and every model (``{name: model folder}``) on
    the ``split`` of one or more scene data sets (``max_items`` per data set); see the module
    docstring. Summaries are :func:`~hoisynth.scene.metrics.summarize` of the per-sequence
    metrics plus ``goal_sequences``. An empty ``models`` measures the ground truth alone."""
    from tqdm import tqdm

    from hoisynth.data.index import DatasetIndex
    from hoisynth.data.sequence import HOISequence
    from hoisynth.hands import create
    from hoisynth.pipeline import GenerationConfig, HOIPipeline
    from hoisynth.scene.features import cached_scene_input, collate_scene_inputs
    from hoisynth.scene.format import Scene, SceneError
    from hoisynth.scene.training import object_centred_scene

    folders = [Path(d) for d in (data if isinstance(data, list | tuple) else [data])]
    records = []
    for folder in folders:
        recs = DatasetIndex.read(folder).records(split)[:max_items]
        if not recs:
            raise SceneError(f"{folder} has no {split!r} sequences; pass a scene data set")
        records += [(folder, r) for r in recs]
    from hoisynth.scene.guidance import SceneGuidance

    try:
        specs = {name: split_model_spec(path) for name, path in models.items()}
    except ValueError as exc:
        raise SceneError(str(exc)) from exc
    loaded: dict[str, Any] = {}
    for folder, _ in specs.values():  # one pipeline per folder (with and without guidance)
        if folder not in loaded:
            loaded[folder] = HOIPipeline.from_pretrained(folder)
    pipes = {name: loaded[folder] for name, (folder, _) in specs.items()}
    points = {
        name: int(p.full.config.data.options.get("scene_points", 1024)) for name, p in pipes.items()
    }
    cfg = GenerationConfig(steps=steps)
    generated: dict[str, list[Any]] = {GROUND_TRUTH: [], **{n: [] for n in pipes}}
    actions: list[str] = []
    hands: dict[str, Any] = {}
    rows: dict[str, list[dict[str, Any]]] = {GROUND_TRUTH: [], **{n: [] for n in pipes}}
    for folder, rec in tqdm(records, desc="scene eval", unit="seq", disable=not progress):
        cache = folder / "scene_inputs"
        gt = HOISequence.load(folder / rec.file)
        if "scene" not in gt.metadata:
            raise SceneError(f"{rec.file} has no scene; make the data with data synth --scenes")
        scene = Scene.from_dict(gt.metadata["scene"])
        goal = gt.labels.get("scene_goal")
        if gt.hand_model not in hands:
            hands[gt.hand_model] = create(gt.hand_model, flat_hand_mean=True)
        rows[GROUND_TRUTH].append(
            sequence_scene_metrics(
                gt, scene, hands[gt.hand_model], goal, frame_stride=frame_stride, obstacles=True
            )
        )
        centred = object_centred_scene(scene, gt)
        text = caption_of(gt.texts)
        generated[GROUND_TRUTH].append(gt)
        actions.append(str(gt.labels.get("action", "")))
        for name, pipe in pipes.items():
            batch = None
            if pipe.full.has_scene_input:
                batch = collate_scene_inputs([cached_scene_input(centred, cache, points[name])])
            preset = specs[name][1]
            run_cfg = cfg
            if preset is not None:
                run_cfg = replace(cfg, scene_guidance=SceneGuidance(centred, text, preset))
            seq = pipe.generate(text, gt.object_name, 1, seed, run_cfg, scene=batch)[0]
            generated[name].append(seq)
            rows[name].append(
                sequence_scene_metrics(
                    seq, centred, pipe.hand_model, goal, frame_stride=frame_stride, obstacles=True
                )
            )
    ar = recognizer_accuracy(generated, actions)
    ar_mt = evaluator_accuracy(generated, actions)
    out = {}
    for name, r in rows.items():
        summary = summarize(r)
        summary["goal_sequences"] = float(sum("goal_success" in x for x in r))
        summary["ar"] = ar[name]
        summary["ar_mt"], summary["ar_mt_dir"] = ar_mt[name]
        out[name] = summary
    return out


def evaluator_accuracy(
    generated: dict[str, list[Any]], actions: list[str], evaluator: Any = None
) -> dict[str, tuple[float, float]]:
    """``{row: (AR, AR dir)}`` of the motion-text evaluator (default: the shipped one, whose
    classes include ``move``) with the actions as labelled: the share of each row's motions
    whose top-1 action is the label, and of those that also read forward; over the motions
    whose action is one of its classes (NaN for a row with none)."""
    import numpy as np

    from hoisynth.eval.motion_text import DEFAULT_EVALUATOR, load_evaluator
    from hoisynth.eval.retrieval import direction_aware_accuracy

    ev = evaluator or load_evaluator(DEFAULT_EVALUATOR)
    known = [i for i, a in enumerate(actions) if a in ev.classes]
    out = {}
    for name, seqs in generated.items():
        if not seqs or not known:
            out[name] = (float("nan"), float("nan"))
            continue
        feats = ev.embed([seqs[i] for i in known])
        labels = ev.class_indices([actions[i] for i in known])
        logits = np.asarray(feats.action_logits)
        top1 = float(np.mean(logits.argmax(1) == labels))
        out[name] = (top1, direction_aware_accuracy(logits, feats.forward_prob, labels))
    return out


def recognizer_accuracy(
    generated: dict[str, list[Any]], actions: list[str], recognizer: Any = None
) -> dict[str, float]:
    """``{row: AR}``: the share of each row's motions that ``recognizer`` (default: the shipped
    one) reads as the action in ``actions`` (:data:`RECOGNIZED_AS` maps the classes it lacks);
    NaN for a row whose actions it cannot read at all."""
    import numpy as np

    from hoisynth.eval.recognition import DEFAULT_RECOGNIZER, embed_sequences, load_recognizer

    rec = recognizer or load_recognizer(DEFAULT_RECOGNIZER)
    want = [RECOGNIZED_AS.get(a, a) for a in actions]
    known = np.array([a in rec.classes for a in want])
    out = {}
    for name, seqs in generated.items():
        if not seqs or not known.any():
            out[name] = float("nan")
            continue
        _, logits = embed_sequences(rec, seqs)
        got = [rec.classes[i] for i in np.asarray(logits).argmax(1)]
        out[name] = float(np.mean([g == w for g, w, k in zip(got, want, known, strict=True) if k]))
    return out


#: (column, summary key, format)
COLUMNS = (
    ("hand-scene collision", "hand_scene_collision_rate", "{:.0%}"),
    ("object-scene collision", "object_scene_collision_rate", "{:.0%}"),
    ("hand-obstacle collision", "hand_obstacle_collision_rate", "{:.0%}"),
    ("object-obstacle collision", "object_obstacle_collision_rate", "{:.0%}"),
    ("hand depth mean / worst (mm)", ("hand_scene_max_depth_mm", "hand_scene_worst_depth_mm"), "{:.1f} / {:.1f}"),
    ("object depth mean / worst (mm)", ("object_scene_max_depth_mm", "object_scene_worst_depth_mm"), "{:.1f} / {:.1f}"),
    ("goal success", "goal_success_rate", "{:.0%}"),
    ("goal distance (m)", "goal_distance_m", "{:.3f}"),
    ("AR (recognizer, move read as lift_place)", "ar", "{:.2f}"),
    ("AR (evaluator, move)", "ar_mt", "{:.2f}"),
    ("AR dir (evaluator)", "ar_mt_dir", "{:.2f}"),
)  # fmt: skip


def format_scene_table(results: dict[str, dict[str, float]]) -> str:
    """A Markdown table: one row per model (``n`` sequences, ``g`` of them goal placements)."""
    head = ["", "n / goals", *(c[0] for c in COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for name, s in results.items():
        cells = [name, f"{int(s['sequences'])} / {int(s.get('goal_sequences', 0))}"]
        for _, key, fmt in COLUMNS:
            keys = key if isinstance(key, tuple) else (key,)
            vals = [s.get(k) for k in keys]
            bad = any(v is None or v != v for v in vals)  # missing or NaN
            cells.append("-" if bad else fmt.format(*vals))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
