"""``hoisynth bench sim``: seconds per sequence and SR/HT on ground truth and negative controls."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.errors import HoisynthError

if TYPE_CHECKING:
    from hoisynth.sim.simulate import SimResult

__all__ = ["BenchRow", "format_bench", "run_bench"]


@dataclass
class BenchRow:
    """One robot on one kind of motion (means over sequences)."""

    robot: str
    motion: str
    sequences: int
    sr: float
    sr_lift: float
    sr_track: float
    ht_success_s: float
    ht_share: float
    knocked: float
    tip_error_mm: float
    target_error_mm: float
    penetration_mm: float
    seconds_per_sequence: float


def _sequences(data: Path, split: str, num: int) -> list[Path]:
    from hoisynth.data.index import DatasetIndex

    if not DatasetIndex.exists(data):
        raise HoisynthError(f"--data {data} has no index.json; make one with hoisynth data synth")
    files = [data / r.file for r in DatasetIndex.read(data).records(split)][:num]
    if not files:
        raise HoisynthError(f"--data {data} has no {split!r} sequences; pass --split")
    return files


def run_bench(
    data: Path, robots: list[str], num: int = 5, split: str = "test", trials: int = 10,
    controls: bool = True, grasp: str = "synth",
) -> list[BenchRow]:  # fmt: skip
    """Simulate the first ``num`` sequences of ``split`` per robot (and the negative controls);
    ``grasp`` is :attr:`~hoisynth.sim.simulate.SimConfig.grasp`."""
    from hoisynth.sim.controls import offset_hands, open_hands
    from hoisynth.sim.motion import human_motion, load_sequence
    from hoisynth.sim.simulate import SimConfig, simulate

    seqs = [load_sequence(p) for p in _sequences(Path(data), split, num)]
    kinds = {"ground truth": lambda s: s}
    if controls:
        kinds["hands 10 cm up"] = lambda s: offset_hands(s, (0.0, 0.0, 0.10))
        kinds["opened hands"] = open_hands
    from tqdm.auto import tqdm

    rows = []
    for robot in robots:
        for kind, change in kinds.items():
            results, secs = [], []
            for seq in tqdm(seqs, desc=f"{robot}, {kind}", unit="seq"):
                sides = human_motion(seq).sides
                t0 = time.perf_counter()
                motion = human_motion(change(seq), sides=sides)
                results.append(simulate(motion, robot, SimConfig(trials=trials, grasp=grasp)))
                secs.append(time.perf_counter() - t0)
            rows.append(_row(robot, kind, results, secs))
    return rows


def _row(robot: str, kind: str, results: list[SimResult], secs: list[float]) -> BenchRow:
    def mean(values: list[float]) -> float:
        vals = [v for v in values if v == v]
        return float(np.mean(vals)) if vals else float("nan")

    ms = [r.metrics for r in results]
    rt = [r.retarget for r in results if r.retarget]
    return BenchRow(
        robot=robot,
        motion=kind,
        sequences=len(results),
        sr=mean([m.sr for m in ms]),
        sr_lift=mean([m.sr_lift for m in ms]),
        sr_track=mean([m.sr_track for m in ms]),
        ht_success_s=mean([m.ht_success_s for m in ms]),
        ht_share=mean([m.ht_share for m in ms]),
        knocked=mean([m.knocked_rate for m in ms]),
        tip_error_mm=mean([r["tip_error_mm_mean"] for r in rt]),
        target_error_mm=mean([r["target_error_mm_mean"] for r in rt]),
        penetration_mm=mean([r["penetration_mm_max"] for r in rt]),
        seconds_per_sequence=float(np.mean(secs)),
    )


def format_bench(rows: list[BenchRow]) -> str:
    head = ("| robot | motion | seqs | SR | SR_lift | SR_track | HT\\|success (s) | HT share | "
            "knocked | tip err (mm) | target err (mm) | max pen. (mm) | s/seq |")  # fmt: skip
    lines = [head, "|" + " --- |" * 13]
    for r in rows:
        lines.append(
            f"| {r.robot} | {r.motion} | {r.sequences} | {r.sr:.2f} | {r.sr_lift:.2f} | "
            f"{r.sr_track:.2f} | {r.ht_success_s:.2f} | {r.ht_share:.2f} | {r.knocked:.2f} | "
            f"{r.tip_error_mm:.1f} | {r.target_error_mm:.1f} | {r.penetration_mm:.1f} | "
            f"{r.seconds_per_sequence:.1f} |"
        )
    return "\n".join(lines)
