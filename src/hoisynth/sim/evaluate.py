"""Physics columns for ``hoisynth eval --physics`` and ``hoisynth benchmark --physics``.

Each sequence is retargeted to each robot and simulated for ``trials`` seeded trials
(:func:`hoisynth.sim.simulate.simulate`). Per sequence and robot the columns are:

- ``sr_<robot>``: strict SR (lifted and tracked, :mod:`hoisynth.sim.metrics`), share of trials;
- ``sr_lift_<robot>``: SR in FlowHOI's Eq. S11 wording alone;
- ``ht_<robot>``: HT over successful trials (FlowHOI's; nan for a sequence without a success, so
  a row's HT is the mean over sequences that succeeded at least once);
- ``ht_share_<robot>``: held-and-tracked share of the holding window over all trials.

A sequence whose reference object never lifts has no holding window: nan, left out of the row
means. A sequence whose hands never come near the object counts as failed (SR 0, HT share 0).
Rows are summarised like every other column (mean and 95 % interval over sequences).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hoisynth.errors import HoisynthError
from hoisynth.eval.physics_labels import PHYSICS_COLUMNS, physics_keys, register_metrics

__all__ = ["PHYSICS_COLUMNS", "parse_robots", "physics_columns", "physics_per_sequence"]


def parse_robots(text: str | Sequence[str] | None) -> list[str]:
    """``"allegro,shadow"`` -> ["allegro", "shadow"], refusing unknown names in one line."""
    from hoisynth.sim.robots import ROBOT_NAMES

    if text is None:
        return []
    items = text.split(",") if isinstance(text, str) else list(text)
    robots = [r.strip() for r in items if r.strip()]
    for r in robots:
        if r not in ROBOT_NAMES:
            raise HoisynthError(
                f"unknown robot {r!r} in --physics; pass a comma-separated list of "
                f"{', '.join(ROBOT_NAMES)}"
            )
    return robots


def physics_per_sequence(
    sequences: Sequence[Any], robots: Sequence[str], trials: int = 10, seed: int = 0,
    progress: bool = False,
) -> list[dict[str, float]]:  # fmt: skip
    """Per sequence, ``{<stem>_<robot>: value}`` for every robot (see the module docstring)."""
    from tqdm.auto import tqdm

    from hoisynth.sim.motion import human_motion
    from hoisynth.sim.simulate import SimConfig, simulate

    if trials < 1:
        raise HoisynthError(f"--physics-trials {trials}: need at least 1")
    out: list[dict[str, float]] = [{} for _ in sequences]
    jobs = [(i, r) for i, _s in enumerate(sequences) for r in robots]
    motions: dict[int, Any] = {}
    for i, robot in tqdm(jobs, desc="physics", unit="sim", disable=not progress):
        if i not in motions:
            motions = {i: human_motion(sequences[i])}
        result = simulate(motions[i], robot, SimConfig(trials=trials, seed=seed))
        m = result.metrics
        succ = [t.hold_s for t in result.trials if t.success]
        values = {
            "sr": m.sr,
            "sr_lift": m.sr_lift,
            "ht": (sum(succ) / len(succ)) if succ else math.nan,
            "ht_share": m.ht_share,
        }
        if not result.sides:  # no hand near the object: every trial fails
            values = {k: (math.nan if k == "ht" else 0.0) for k in values}
        out[i].update({f"{k}_{robot}": float(v) for k, v in values.items()})
    return out


def physics_columns(
    sequences: Sequence[Any], robots: Sequence[str], trials: int = 10, seed: int = 0,
    progress: bool = False,
) -> tuple[dict[str, Any], list[dict[str, float]]]:  # fmt: skip
    """(row summaries ``{key: Summary}``, per-sequence values) of the physics columns."""
    from hoisynth.eval.report import summarize

    register_metrics(robots)
    per = physics_per_sequence(sequences, robots, trials, seed, progress)
    rows = {k: summarize([p.get(k, math.nan) for p in per]) for k in physics_keys(robots)}
    return rows, per


def add_physics_columns(
    report: Any, row: str, folder: str | Path, robots: Sequence[str], trials: int = 10,
    seed: int = 0, progress: bool = False,
) -> None:  # fmt: skip
    """Simulate every ``*.npz`` of ``folder`` and add the columns to ``report.rows[row]`` (and
    to its per-sequence records, matched by file stem)."""
    from hoisynth.sim.motion import load_sequence

    files = sorted(Path(folder).glob("*.npz"))
    if not files:
        raise HoisynthError(f"{folder}: no .npz sequences to simulate")
    seqs = [load_sequence(f) for f in files]
    summaries, per = physics_columns(seqs, robots, trials, seed, progress)
    report.rows.setdefault(row, {}).update(summaries)
    records = {r.get("name"): r for r in report.per_sequence.get(row, [])}
    for f, values in zip(files, per, strict=True):
        if f.stem in records:
            records[f.stem].update(values)
    report.metadata["physics"] = {"robots": list(robots), "trials": trials, "seed": seed}
