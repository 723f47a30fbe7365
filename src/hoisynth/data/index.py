"""The dataset index: ``DIR/index.json``, one typed record per sequence file.

Every dataset folder hoisynth makes (``hoisynth data synth``, ``hoisynth data prepare-grab``)
has one, and everything that reads a dataset (training features, ``data stats``, the benchmark,
text following, the action recognizer) reads it through :class:`DatasetIndex` only. Layout::

    {
      "format": "hoisynth-dataset-index",
      "version": 2,
      "source": "synthetic" | "grab",
      "hand_model": "openhand" | "mano",    # the model the sequences' poses are for
      "fps": 20.0,
      "split_scheme": "objects",            # what "train"/"test" mean (GRAB: unseen objects)
      "info": {...},                        # producer details (generator version, seconds, ...)
      "sequences": [
        {"file": "train/000000.npz", "split": "train", "object": "mug_medium",
         "action": "drink", "active_hands": "right", "frames": 140, "grasp_frame": 38, ...},
        ...
      ]
    }

Extra per-record keys (GRAB's ``sequence``, ``subject``, ``mirrored``, the part of each
alternative split in ``splits``) are kept in :attr:`IndexRecord.extra`. The synthetic
generator's index of earlier releases (the same ``sequences`` list, no ``format``) is read as
is; the id-keyed ``index.json`` of earlier ``prepare-grab`` runs is refused with how to remake it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hoisynth._io import atomic_write_text, read_json
from hoisynth.errors import HoisynthError

INDEX_FILE = "index.json"
INDEX_FORMAT = "hoisynth-dataset-index"
INDEX_VERSION = 2
HAND_MODEL_NAMES = ("openhand", "mano")
_CORE_KEYS = ("file", "split", "object", "action", "active_hands", "frames", "grasp_frame")


class DatasetIndexError(HoisynthError):
    """A dataset folder has no usable ``index.json``."""


@dataclass
class IndexRecord:
    """One sequence file of a dataset.

    Attributes:
        file: path of the ``HOISequence`` file relative to the dataset folder.
        split: ``"train"`` or ``"test"`` (of the index's ``split_scheme``).
        object: object name.
        action: action label (the synthetic dataset's actions, or DiffH2O's GRAB actions).
        active_hands: ``"right"``, ``"left"`` or ``"both"`` (None when unknown).
        frames: number of frames.
        grasp_frame: the frame where the grasp is complete (None: never grasped).
        extra: any further producer-specific fields.
    """

    file: str
    split: str
    object: str
    action: str
    active_hands: str | None
    frames: int
    grasp_frame: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in _CORE_KEYS}
        out.update(self.extra)
        return out

    @classmethod
    def from_dict(cls, raw: Any, where: str) -> IndexRecord:
        if not isinstance(raw, dict):
            raise DatasetIndexError(f"{where} is not an object; regenerate the dataset")
        missing = [k for k in ("file", "split", "object", "action", "frames") if k not in raw]
        if missing:
            raise DatasetIndexError(
                f"{where} has no {missing[0]!r}; regenerate the dataset (hoisynth data synth / "
                "data prepare-grab)"
            )
        grasp = raw.get("grasp_frame")
        return cls(
            file=str(raw["file"]),
            split=str(raw["split"]),
            object=str(raw["object"]),
            action=str(raw["action"]),
            active_hands=None if raw.get("active_hands") is None else str(raw["active_hands"]),
            frames=int(raw["frames"]),
            grasp_frame=None if grasp is None else int(grasp),
            extra={k: v for k, v in raw.items() if k not in _CORE_KEYS},
        )


@dataclass
class DatasetIndex:
    """The records of a dataset folder and what holds for all of them (see the module doc)."""

    sequences: list[IndexRecord]
    source: str
    hand_model: str = "openhand"
    fps: float | None = None
    split_scheme: str = "objects"
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.hand_model not in HAND_MODEL_NAMES:
            raise DatasetIndexError(
                f"dataset hand model {self.hand_model!r} is unknown; use one of "
                f"{', '.join(HAND_MODEL_NAMES)}"
            )

    def __len__(self) -> int:
        return len(self.sequences)

    @property
    def splits(self) -> list[str]:
        """Split names present, sorted."""
        return sorted({r.split for r in self.sequences})

    def records(self, split: str | None = None) -> list[IndexRecord]:
        """All records, or those of one split (possibly none)."""
        return [r for r in self.sequences if split is None or r.split == split]

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": INDEX_FORMAT,
            "version": INDEX_VERSION,
            "source": self.source,
            "hand_model": self.hand_model,
            "fps": self.fps,
            "split_scheme": self.split_scheme,
            "info": self.info,
            "sequences": [r.to_dict() for r in self.sequences],
        }

    def write(self, directory: str | os.PathLike[str]) -> Path:
        """Write ``directory/index.json`` atomically (temp file + rename)."""
        path = Path(directory) / INDEX_FILE
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1) + "\n")
        return path

    @staticmethod
    def exists(directory: str | os.PathLike[str]) -> bool:
        return (Path(directory) / INDEX_FILE).is_file()

    @classmethod
    def read(cls, directory: str | os.PathLike[str]) -> DatasetIndex:
        """Read ``directory/index.json`` (one-line :class:`DatasetIndexError` if unusable)."""
        directory = Path(directory)
        path = directory / INDEX_FILE
        if not path.is_file():
            raise DatasetIndexError(
                f"{directory} has no {INDEX_FILE}; pass a dataset folder (make one with "
                "`hoisynth data synth --out DIR` or `hoisynth data prepare-grab --out DIR`)"
            )
        raw = read_json(path, DatasetIndexError, "regenerate the dataset")
        if not isinstance(raw, dict):
            raise DatasetIndexError(f"{path} is not a dataset index; regenerate the dataset")
        if "sequences" not in raw:
            entries = list(raw.values())
            if entries and all(isinstance(e, dict) and "sequence" in e for e in entries):
                raise DatasetIndexError(
                    f"{path} was written by an older `hoisynth data prepare-grab`; run it again "
                    "with the same --out (finished sequence files are kept) to rewrite the index"
                )
            raise DatasetIndexError(
                f"{path} is not a dataset index (no 'sequences' list); regenerate the dataset"
            )
        if raw.get("format") not in (None, INDEX_FORMAT):
            raise DatasetIndexError(f"{path} has format {raw.get('format')!r}, not {INDEX_FORMAT}")
        if raw.get("format") == INDEX_FORMAT and int(raw.get("version", 0)) > INDEX_VERSION:
            raise DatasetIndexError(
                f"{path} has index version {raw['version']}, newer than this hoisynth "
                f"({INDEX_VERSION}); upgrade hoisynth"
            )
        seqs = raw["sequences"]
        if not isinstance(seqs, list):
            raise DatasetIndexError(f"{path}: 'sequences' is not a list; regenerate the dataset")
        records = [IndexRecord.from_dict(r, f"{path} record {i}") for i, r in enumerate(seqs)]
        if raw.get("format") is None:  # the synthetic generator's index before version 2
            fps = None
            config = directory / "config.json"
            if config.is_file():
                try:
                    fps = float(json.loads(config.read_text()).get("fps", 20.0))
                except (json.JSONDecodeError, TypeError, ValueError, AttributeError):
                    fps = None
            info = {k: v for k, v in raw.items() if k != "sequences"}
            return cls(records, "synthetic", "openhand", fps, "objects", info)
        fps = raw.get("fps")
        return cls(
            records,
            source=str(raw.get("source", "unknown")),
            hand_model=str(raw.get("hand_model", "openhand")),
            fps=None if fps is None else float(fps),
            split_scheme=str(raw.get("split_scheme", "objects")),
            info=dict(raw.get("info") or {}),
        )
