"""Does a model do what the text says, on objects it has never seen?

For test-split items of a dataset (unseen objects), generate a motion from each item's detailed
text (the first that names a hand) and object and measure:

- **hand accuracy**: the hand(s) in contact with the object during the interaction (a hand is
  active when >= 10 of its vertices are within 5 mm of the surface in at least half of the frames
  after the grasp) match the hand(s) the text names (``parse_hands_from_text``); per named hand
  and in total, DiffH2O Table 5 style. Prompts of the ``pass`` action name both hands but use them
  one after the other, so they are left out of this figure;
- **held while moved**: the fraction of samples in which, on every frame where the object is off
  the table (lowest point > 5 mm up) or moving (> 5 cm/s or > 30 deg/s), at least one hand touches
  it (no floating object);
- **penetration**: mean over frames and hands of the deepest hand vertex inside the object (mm).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.data.index import IndexRecord
from hoisynth.data.sequence import HOISequence
from hoisynth.errors import EvaluationError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M, HOLD_MIN_VERTICES

if TYPE_CHECKING:
    from hoisynth.pipeline import GenerationConfig, HOIPipeline


@dataclass
class TextFollowingResult:
    """Figures of :func:`evaluate_text_following` (see the module docstring)."""

    samples: int
    hand_accuracy: dict[str, float]
    hand_counts: dict[str, int]
    held_while_moved: float
    mean_penetration_mm: float
    rows: list[dict] = field(default_factory=list)

    def to_markdown(self) -> str:
        acc = ", ".join(
            f"{k} {v:.2f} (n={self.hand_counts.get(k, 0)})" for k, v in self.hand_accuracy.items()
        )
        return "\n".join(
            [
                "| samples | hand accuracy | held while moved | mean penetration (mm) |",
                "| --- | --- | --- | --- |",
                f"| {self.samples} | {acc} | {self.held_while_moved:.2f} | {self.mean_penetration_mm:.2f} |",
            ]
        )


def held_while_moved(seq: HOISequence, in_contact: np.ndarray) -> bool:
    """Whether some hand touches the object on every frame where the object needs one: off
    the table or moving (:func:`hoisynth.refine.unsupported_frames`; an object put down
    elsewhere on the table needs no hand).

    ``in_contact`` is (T,) bool: any hand in contact on that frame.
    """
    from hoisynth.refine import unsupported_frames

    return bool(np.all(in_contact[unsupported_frames(seq)]))


def evaluate_text_following(
    pipe: HOIPipeline,
    dataset_dir: str | Path,
    split: str = "test",
    per_hand: int = 10,
    seed: int = 0,
    config: GenerationConfig | None = None,
    progress: bool = True,
) -> TextFollowingResult:
    """Generate for up to ``per_hand`` items per named hand (right, left, both) and score them."""
    from tqdm import tqdm

    from hoisynth.data.objects import list_builtin_objects
    from hoisynth.data.stats import hand_object_distances
    from hoisynth.eval.records import read_index
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.text.prompt import parse_hands_from_text

    directory = Path(dataset_dir)
    index = read_index(directory)
    if index.hand_model != pipe.hand_model.name:
        raise EvaluationError(
            f"the sequences in {directory} are for the {index.hand_model!r} hand model but the "
            f"model uses {pipe.hand_model.name!r}; pass a model trained on such data"
        )
    records = index.records(split)
    rng = np.random.default_rng(seed)
    rng.shuffle(records)
    builtin = set(list_builtin_objects())
    chosen: list[tuple[IndexRecord, str, str, object]] = []
    taken: Counter[str] = Counter()
    for rec in records:
        if rec.action == "pass" or taken[str(rec.active_hands)] >= per_hand:
            continue
        seq = HOISequence.load(directory / rec.file)
        # The first detailed text that names a hand (GRAB's first is DiffH2O's templated one).
        text = next((t for t in seq.texts.get("detailed", []) if parse_hands_from_text(t)), "")
        named = parse_hands_from_text(text) if text else None
        if named is None or named != rec.active_hands:
            continue
        # A built-in object by name (its shipped mesh and SDF); any other (GRAB) from the file.
        obj = (
            rec.object
            if rec.object in builtin
            else ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False, name=rec.object)
        )
        chosen.append((rec, text, named, obj))
        taken[named] += 1
    if not chosen:
        raise EvaluationError(f"no {split} items with a detailed text naming a hand in {directory}")
    rows = []
    for k, (rec, text, named, obj) in enumerate(
        tqdm(chosen, desc="text following", disable=not progress)
    ):
        gen = pipe.generate(text, obj, 1, seed + k, config)[0]
        mesh = ObjectMesh.from_trimesh(gen.object_mesh_trimesh(), repair=False)
        sdf = SDFGrid.from_mesh(mesh, resolution=64, padding=0.02)
        frames = np.arange(gen.num_frames)
        dist = hand_object_distances(gen, pipe.hand_model, frames, sdf)
        start = int(gen.labels.get("grasp_frame", 0))
        contact = {
            s: (np.abs(d) < CONTACT_DISTANCE_M).sum(axis=1) >= HOLD_MIN_VERTICES
            for s, d in dist.items()
        }
        fraction = {s: float(c[start:].mean()) for s, c in contact.items()}
        on = [s for s in ("right", "left") if fraction.get(s, 0.0) >= 0.5]
        active = "both" if len(on) == 2 else on[0] if on else "none"
        any_contact = np.any(np.stack(list(contact.values())), axis=0)
        depth = np.concatenate([np.maximum(-d.min(axis=1), 0.0) for d in dist.values()])
        rows.append(
            {
                "file": rec.file,
                "object": rec.object,
                "text": text,
                "named": named,
                "active": active,
                "contact_fraction": fraction,
                "held_while_moved": held_while_moved(gen, any_contact),
                "mean_penetration_mm": float(depth.mean() * 1000),
            }
        )
    accuracy = {}
    counts = {}
    for hand in ("right", "left", "both"):
        sel = [r for r in rows if r["named"] == hand]
        counts[hand] = len(sel)
        if sel:
            accuracy[hand] = float(np.mean([r["active"] == hand for r in sel]))
    accuracy["total"] = float(np.mean([r["active"] == r["named"] for r in rows]))
    counts["total"] = len(rows)
    return TextFollowingResult(
        samples=len(rows),
        hand_accuracy=accuracy,
        hand_counts=counts,
        held_while_moved=float(np.mean([r["held_while_moved"] for r in rows])),
        mean_penetration_mm=float(np.mean([r["mean_penetration_mm"] for r in rows])),
        rows=rows,
    )
