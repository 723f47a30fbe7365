"""The records of a dataset folder that the evaluations read: its index, one split, a subset.

Shared by the benchmark, the motion-text evaluator, the text-following evaluation and the CLI
(errors as :class:`~hoisynth.errors.EvaluationError`, one line naming the fix).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoisynth.data.index import DatasetIndex, DatasetIndexError, IndexRecord
from hoisynth.errors import EvaluationError

__all__ = ["read_index", "split_records", "subset_records"]


def read_index(directory: str | Path) -> DatasetIndex:
    """The dataset index of a folder, errors as :class:`EvaluationError`."""
    try:
        return DatasetIndex.read(directory)
    except DatasetIndexError as exc:
        raise EvaluationError(str(exc)) from None


def split_records(directory: str | Path, split: str) -> list[IndexRecord]:
    """The ``index.json`` records of one split of a dataset folder (clear error if none)."""
    index = read_index(directory)
    records = index.records(split)
    if not records:
        raise EvaluationError(
            f"{directory} has no '{split}' sequences; pick another --split "
            f"({', '.join(index.splits)})"
        )
    return records


def subset_records(records: list[IndexRecord], count: int | None, seed: int) -> list[IndexRecord]:
    """``count`` of the records drawn without replacement by ``seed``, in their order (all of
    them when ``count`` is None or not below their number)."""
    if count is None or count >= len(records):
        return records
    pick = np.sort(np.random.default_rng(seed).choice(len(records), int(count), replace=False))
    return [records[i] for i in pick]
