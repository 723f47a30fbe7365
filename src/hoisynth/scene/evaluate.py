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
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hoisynth.scene.metrics import sequence_scene_metrics, summarize

GROUND_TRUTH = "ground truth"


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
    pipes = {name: HOIPipeline.from_pretrained(path) for name, path in models.items()}
    points = {
        name: int(p.full.config.data.options.get("scene_points", 1024)) for name, p in pipes.items()
    }
    cfg = GenerationConfig(steps=steps)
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
        for name, pipe in pipes.items():
            batch = None
            if pipe.full.has_scene_input:
                batch = collate_scene_inputs([cached_scene_input(centred, cache, points[name])])
            seq = pipe.generate(text, gt.object_name, 1, seed, cfg, scene=batch)[0]
            rows[name].append(
                sequence_scene_metrics(
                    seq, centred, pipe.hand_model, goal, frame_stride=frame_stride, obstacles=True
                )
            )
    out = {}
    for name, r in rows.items():
        summary = summarize(r)
        summary["goal_sequences"] = float(sum("goal_success" in x for x in r))
        out[name] = summary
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
            cells.append("-" if any(v is None for v in vals) else fmt.format(*vals))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
