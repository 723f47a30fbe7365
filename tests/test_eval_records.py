"""The dataset records the evaluations read (eval/records.py) and the benchmark's physics hook."""

from __future__ import annotations

from pathlib import Path

import pytest

from hoisynth.data.index import DatasetIndex, IndexRecord
from hoisynth.errors import EvaluationError
from hoisynth.eval.records import read_index, split_records, subset_records


def _index(folder: Path, splits: dict[str, int]) -> Path:
    records = [
        IndexRecord(f"{split}/{i:06d}.npz", split, "mug", "drink", "right", 10, 3)
        for split, count in splits.items()
        for i in range(count)
    ]
    DatasetIndex(records, source="synthetic").write(folder)
    return folder


def test_split_records_and_a_seeded_subset(tmp_path) -> None:
    folder = _index(tmp_path, {"train": 5, "test": 2})
    records = split_records(folder, "train")
    assert [r.file for r in records] == [f"train/{i:06d}.npz" for i in range(5)]
    assert subset_records(records, None, 0) == records
    assert subset_records(records, 9, 0) == records
    three = subset_records(records, 3, 7)
    assert len(three) == 3 and three == subset_records(records, 3, 7)
    assert [records.index(r) for r in three] == sorted(records.index(r) for r in three)
    with pytest.raises(EvaluationError, match="no 'val' sequences; pick another --split"):
        split_records(folder, "val")
    with pytest.raises(EvaluationError):
        read_index(tmp_path / "nowhere")


def test_the_benchmark_needs_the_simulator_passed_in_for_physics(tmp_path) -> None:
    from hoisynth.eval.benchmark import BenchmarkConfig, run_benchmark

    cfg = BenchmarkConfig(physics=("allegro",))
    with pytest.raises(EvaluationError, match="physics_columns=hoisynth.sim.evaluate"):
        run_benchmark(tmp_path, [], cfg, progress=False)
