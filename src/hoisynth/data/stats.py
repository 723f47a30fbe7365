"""Dataset statistics: label counts and ground-truth quality (penetration, contact).

``hoisynth data stats DIR`` prints what :func:`dataset_stats` returns. Quality is measured on
hand vertices in the object's frame against a cached signed-distance grid of the object
(negative inside), on every ``stride``-th frame:

- *penetration depth* of a hand in a frame: the deepest hand vertex inside the object (m); the
  dataset figure is its mean over all (frame, hand) pairs, and the maximum over them;
- *contact* of a hand in a frame: at least ``min_contact_vertices`` hand vertices within
  ``contact_threshold`` (5 mm) of the surface; the dataset figure is the fraction of the
  interaction frames (the labelled hold intervals) in which every holding hand is in contact.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from hoisynth.data.sequence import HOISequence
from hoisynth.errors import HoisynthError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M, HOLD_MIN_VERTICES

if TYPE_CHECKING:
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.hands.base import HandModel


@dataclass
class SequenceQuality:
    """Quality figures of one sequence (metres)."""

    mean_penetration: float
    max_penetration: float
    hold_contact_ratio: float  # fraction of hold frames where the holding hand is in contact
    hold_frames: int


@dataclass
class DatasetStats:
    """What ``hoisynth data stats`` prints."""

    num_sequences: int
    splits: dict[str, int]
    actions: dict[str, int]
    active_hands: dict[str, int]
    objects: dict[str, int]
    families: dict[str, int]
    frames_mean: float
    frames_max: int
    measured: int = 0
    mean_penetration_mm: float = float("nan")
    max_penetration_mm: float = float("nan")
    hold_contact_ratio: float = float("nan")
    all_hold_frames_in_contact: float = float("nan")
    per_split: dict[str, dict[str, float]] = field(default_factory=dict)


def hand_object_distances(
    seq: HOISequence,
    hand_model: HandModel,
    frames: np.ndarray,
    sdf: SDFGrid | None = None,
) -> dict[str, np.ndarray]:
    """Signed distance (m, negative inside) of every hand vertex to the object: side -> (N, V)."""
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.geometry.sdf_grid import SDFGrid

    if sdf is None:
        mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
        sdf = SDFGrid.from_mesh(mesh, resolution=64, padding=0.02)
    outputs = seq.hand_outputs(hand_model, frames=frames)
    rot = seq.object_rotations()[frames]  # (N, 3, 3)
    trans = np.asarray(seq.object_transl, np.float64)[frames]
    out = {}
    for side, hand_out in outputs.items():
        verts = hand_out.vertices.detach().double().numpy()  # (N, V, 3)
        local = np.einsum("nji,nvj->nvi", rot, verts - trans[:, None])
        with torch.no_grad():
            out[side] = sdf.query(torch.as_tensor(local, dtype=torch.float32)).double().numpy()
    return out


def sequence_quality(
    seq: HOISequence,
    hand_model: HandModel,
    stride: int = 1,
    contact_threshold: float = CONTACT_DISTANCE_M,
    min_contact_vertices: int = 1,
    sdf: SDFGrid | None = None,
) -> SequenceQuality:
    """Penetration and contact of ``seq`` measured on every ``stride``-th frame."""
    frames = np.arange(0, seq.num_frames, max(1, stride))
    dist = hand_object_distances(seq, hand_model, frames, sdf)
    holds = seq.labels.get("hold_frames", {}) or {}
    depths = [np.maximum(-d.min(axis=1), 0.0) for d in dist.values()]
    in_contact = {
        s: (np.abs(d) < contact_threshold).sum(axis=1) >= min_contact_vertices
        for s, d in dist.items()
    }
    hold_ok = hold_total = 0
    for k, frame in enumerate(frames):
        holding = [s for s, (a, b) in holds.items() if a <= frame <= b and s in in_contact]
        if holding:
            hold_total += 1
            hold_ok += int(all(in_contact[s][k] for s in holding))
    depth = np.concatenate(depths) if depths else np.zeros(1)
    return SequenceQuality(
        mean_penetration=float(depth.mean()),
        max_penetration=float(depth.max()),
        hold_contact_ratio=hold_ok / hold_total if hold_total else float("nan"),
        hold_frames=hold_total,
    )


def active_hands(
    seq: HOISequence,
    hand_model: HandModel,
    start_frame: int | None = None,
    stride: int = 2,
    contact_threshold: float = CONTACT_DISTANCE_M,
    min_contact_vertices: int = HOLD_MIN_VERTICES,
    min_fraction: float = 0.5,
    sdf: SDFGrid | None = None,
) -> tuple[str, dict[str, float]]:
    """Which hand(s) hold the object after ``start_frame`` (default: the grasp frame).

    A hand is active when at least ``min_contact_vertices`` of its vertices are within
    ``contact_threshold`` of the surface in at least ``min_fraction`` of those frames.
    Returns ``("right" | "left" | "both" | "none", {side: contact fraction})``.
    """
    start = int(seq.labels.get("grasp_frame", 0) if start_frame is None else start_frame)
    frames = np.arange(min(start, seq.num_frames - 1), seq.num_frames, max(1, stride))
    dist = hand_object_distances(seq, hand_model, frames, sdf)
    fraction = {
        s: float(((np.abs(d) < contact_threshold).sum(axis=1) >= min_contact_vertices).mean())
        for s, d in dist.items()
    }
    on = [s for s in ("right", "left") if fraction.get(s, 0.0) >= min_fraction]
    label = "both" if len(on) == 2 else on[0] if on else "none"
    return label, fraction


def dataset_stats(
    directory: str | Path,
    hand_model: HandModel | None = None,
    max_sequences: int | None = 200,
    stride: int = 2,
    seed: int = 0,
    progress: bool = True,
    mano_dir: str | Path | None = None,
) -> DatasetStats:
    """Label counts over all sequences; quality over ``max_sequences`` of them (all if None).

    ``hand_model`` defaults to the dataset's (its index says which; MANO from ``mano_dir`` or
    ``$HOISYNTH_MANO_DIR``).
    """
    from tqdm import tqdm

    from hoisynth.data.index import DatasetIndex

    directory = Path(directory)
    index = DatasetIndex.read(directory)
    records = index.sequences
    if not records:
        raise HoisynthError(f"{directory}/index.json lists no sequences")
    frames = np.array([r.frames for r in records])
    families: Counter[str] = Counter()
    stats = DatasetStats(
        num_sequences=len(records),
        splits=dict(Counter(r.split for r in records)),
        actions=dict(sorted(Counter(r.action for r in records).items())),
        active_hands=dict(sorted(Counter(str(r.active_hands) for r in records).items())),
        objects=dict(sorted(Counter(r.object for r in records).items())),
        families={},
        frames_mean=float(frames.mean()),
        frames_max=int(frames.max()),
    )
    for r in records:
        families[r.object.rsplit("_", 1)[0]] += 1
    stats.families = dict(sorted(families.items()))
    if max_sequences == 0:
        return stats
    if hand_model is None:
        from hoisynth import hands

        hand_model = hands.create(index.hand_model, mano_dir)
    rng = np.random.default_rng(seed)
    chosen = list(range(len(records)))
    if max_sequences is not None and len(chosen) > max_sequences:
        chosen = sorted(rng.choice(len(records), size=max_sequences, replace=False).tolist())
    results: list[tuple[str, SequenceQuality]] = []
    for i in tqdm(chosen, desc="quality", unit="seq", disable=not progress):
        seq = HOISequence.load(directory / records[i].file)
        results.append((records[i].split, sequence_quality(seq, hand_model, stride=stride)))
    pens = np.array([q.mean_penetration for _, q in results])
    ratios = np.array([q.hold_contact_ratio for _, q in results if q.hold_frames])
    stats.measured = len(results)
    stats.mean_penetration_mm = float(pens.mean() * 1000)
    stats.max_penetration_mm = float(max(q.max_penetration for _, q in results) * 1000)
    stats.hold_contact_ratio = float(ratios.mean()) if len(ratios) else float("nan")
    stats.all_hold_frames_in_contact = (
        float(np.mean(ratios == 1.0)) if len(ratios) else float("nan")
    )
    for split in sorted({s for s, _ in results}):
        qs = [q for s, q in results if s == split]
        stats.per_split[split] = {
            "sequences": float(len(qs)),
            "mean_penetration_mm": float(np.mean([q.mean_penetration for q in qs]) * 1000),
            # nan where no sequence has holding intervals (GRAB labels none)
            "hold_contact_ratio": float(np.mean(held))
            if (held := [q.hold_contact_ratio for q in qs if q.hold_frames])
            else float("nan"),
        }
    return stats


def format_stats(stats: DatasetStats) -> str:
    """A plain-text report of :class:`DatasetStats`."""
    lines = [
        f"sequences: {stats.num_sequences}  splits: {stats.splits}",
        f"frames: mean {stats.frames_mean:.1f}, max {stats.frames_max}",
        f"actions: {stats.actions}",
        f"active hands: {stats.active_hands}",
        f"families ({len(stats.families)}): {stats.families}",
        f"objects: {len(stats.objects)} distinct",
    ]
    if stats.measured:
        lines += [
            f"quality measured on {stats.measured} sequences:",
            f"  mean penetration depth: {stats.mean_penetration_mm:.2f} mm "
            f"(max {stats.max_penetration_mm:.2f} mm)",
            f"  holding hand in contact: {stats.hold_contact_ratio * 100:.1f}% of interaction frames; "
            f"{stats.all_hold_frames_in_contact * 100:.1f}% of sequences in every interaction frame",
        ]
        for split, figures in stats.per_split.items():
            lines.append(f"  {split}: {figures}")
    return "\n".join(lines)


def action_lengths(directory: str | Path, split: str = "train") -> dict[str, dict[str, int]]:
    """Typical lengths per action class of a dataset split, from its ``index.json``.

    Returns:
        action -> ``{"frames": median sequence length, "grasp_frames": median frames up to and
        including the grasp frame, "count": sequences}``. Models store it (``model.json``) so
        that a prompt naming an action gets that action's usual duration: a drink takes longer
        than a lift, and a motion squeezed into the overall median is harder to recognise.
    """
    from hoisynth.data.index import DatasetIndex

    by_action: dict[str, list[tuple[int, int]]] = {}
    for rec in DatasetIndex.read(directory).records(split):
        grasp = (rec.grasp_frame or 0) + 1
        by_action.setdefault(rec.action, []).append((rec.frames, grasp))
    out = {}
    for action, pairs in sorted(by_action.items()):
        arr = np.asarray(pairs)
        out[action] = {
            "frames": int(np.median(arr[:, 0])),
            "grasp_frames": int(np.median(arr[:, 1])),
            "count": len(pairs),
        }
    return out
