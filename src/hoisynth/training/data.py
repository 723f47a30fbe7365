"""What the trainer needs from a data set: dict samples, collation, conditions, a source registry.

A training set is any ``torch.utils.data.Dataset`` whose items are dicts of tensors:

=================  ==========  =====================================================
key                shape       meaning
=================  ==========  =====================================================
``x``              (T, D)      motion features (required)
``frame_mask``     (T,)        bool, True on real frames (optional; default all True)
``known_mask``     (T,)        bool, frames given as clean context (flow only)
``text_tokens``    (L, Dt)     text token embeddings (``text_mask`` (L,) bool with it)
``text_pooled``    (Dt,)       pooled text embedding
``object_code``    (Do,)       object shape code (BPS)
``extra``          (De,)       any further per-sample condition vector
=================  ==========  =====================================================

Items must be a deterministic function of the index (resume exactness and data-parallel
equivalence rely on it). A dataset may define ``collate(items) -> batch`` and
``data_info() -> dict`` (dims, fps, normalisation statistics, feature layout) which the trainer
stores in the checkpoint's ``config.json``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch.utils.data import Dataset

from hoisynth.errors import TrainingConfigError
from hoisynth.models.conditioning import Condition

CONDITION_KEYS = ("text_tokens", "text_mask", "text_pooled", "object_code", "extra", "drop")
# Keys padded along their first axis when lengths differ (value used for padding).
_PAD_VALUES = {
    "x": 0.0,
    "frame_mask": False,
    "known_mask": False,
    "text_tokens": 0.0,
    "text_mask": False,
}


def _pad_stack(values: list[torch.Tensor], pad_value: Any) -> torch.Tensor:
    length = max(v.shape[0] for v in values)
    out = []
    for v in values:
        if v.shape[0] < length:
            pad = torch.full((length - v.shape[0], *v.shape[1:]), pad_value, dtype=v.dtype)
            v = torch.cat([v, pad], dim=0)
        out.append(v)
    return torch.stack(out, dim=0)


def collate_dicts(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Stack dict samples into a batch (B, ...).

    Sequences of different lengths are right-padded: ``x`` with zeros and ``frame_mask`` False
    (added when missing, so padding never counts in the loss), ``text_tokens`` with zeros and
    ``text_mask`` False. Non-tensor values are gathered into lists.
    """
    if not items:
        raise TrainingConfigError("cannot collate an empty batch")
    keys = list(items[0])
    lengths = [int(it["x"].shape[0]) for it in items] if "x" in keys else []
    batch: dict[str, Any] = {}
    if lengths and len(set(lengths)) > 1 and "frame_mask" not in keys:
        items = [
            dict(it, frame_mask=torch.ones(int(it["x"].shape[0]), dtype=torch.bool)) for it in items
        ]
        keys.append("frame_mask")
    if "text_tokens" in keys and "text_mask" not in keys:
        tok_lengths = {int(it["text_tokens"].shape[0]) for it in items}
        if len(tok_lengths) > 1:
            items = [
                dict(it, text_mask=torch.ones(int(it["text_tokens"].shape[0]), dtype=torch.bool))
                for it in items
            ]
            keys.append("text_mask")
    for key in keys:
        values = [it[key] for it in items]
        if all(isinstance(v, torch.Tensor) for v in values):
            shapes = {tuple(v.shape) for v in values}
            if len(shapes) == 1:
                batch[key] = torch.stack(values, dim=0)
            elif key in _PAD_VALUES and len({tuple(v.shape[1:]) for v in values}) == 1:
                batch[key] = _pad_stack(values, _PAD_VALUES[key])
            else:
                raise TrainingConfigError(
                    f"batch field {key!r} has differing shapes {sorted(shapes)[:3]}; "
                    "give every sample the same shape or pad it in the dataset's collate"
                )
        else:
            batch[key] = values
    return batch


def batch_to_condition(
    batch: dict[str, Any], device: torch.device | str | None = None
) -> Condition:
    """Build the network :class:`Condition` from a collated batch.

    Args:
        batch: collated dict (see the module docstring); condition keys that are absent stay
            None. ``frame_mask`` goes into the condition too (backbones mask attention with it).
        device: move the tensors there (default: leave them).

    Returns:
        :class:`Condition` with (B, ...) fields.
    """

    def get(key: str) -> torch.Tensor | None:
        value = batch.get(key)
        if value is None:
            return None
        if not isinstance(value, torch.Tensor):
            raise TrainingConfigError(f"batch field {key!r} must be a tensor, got {type(value)}")
        if key in ("text_mask", "frame_mask", "drop"):
            value = value.to(torch.bool)
        return value.to(device) if device is not None else value

    return Condition(
        text_tokens=get("text_tokens"),
        text_mask=get("text_mask"),
        text_pooled=get("text_pooled"),
        object_code=get("object_code"),
        extra=get("extra"),
        frame_mask=get("frame_mask"),
        drop=get("drop"),
    )


def infer_data_info(dataset: Dataset) -> dict[str, Any]:
    """Dims (and whatever the dataset reports) for the checkpoint config.

    Uses ``dataset.data_info()`` when present, completes it from the first item:
    ``feature_dim`` from ``x``, ``text_dim`` from ``text_tokens`` / ``text_pooled``,
    ``object_dim`` from ``object_code``, ``extra_dim`` from ``extra`` (0 when absent),
    ``num_frames`` from ``x``.
    """
    info: dict[str, Any] = {}
    if hasattr(dataset, "data_info"):
        info.update(dataset.data_info())
    try:
        first = dataset[0]
    except (IndexError, KeyError) as exc:
        raise TrainingConfigError(
            "the training dataset is empty; point data.path at a dataset"
        ) from exc
    if not isinstance(first, dict) or "x" not in first:
        raise TrainingConfigError(
            "dataset items must be dicts with an 'x' (T, D) tensor; see hoisynth.training.data"
        )
    x = first["x"]
    if not isinstance(x, torch.Tensor) or x.dim() != 2:
        raise TrainingConfigError(f"dataset item 'x' must be a (T, D) tensor, got {type(x)}")
    text = first.get("text_tokens", first.get("text_pooled"))
    derived = {
        "feature_dim": int(x.shape[-1]),
        "num_frames": int(x.shape[0]),
        "text_dim": int(text.shape[-1]) if text is not None else 0,
        "object_dim": int(first["object_code"].shape[-1]) if "object_code" in first else 0,
        "extra_dim": int(first["extra"].shape[-1]) if "extra" in first else 0,
        "num_items": len(dataset),  # type: ignore[arg-type]
    }
    for key, value in derived.items():
        info.setdefault(key, value)
    return info


# ---------------------------------------------------------------- data sources
DataFactory = Callable[[Any], Dataset]
_SOURCES: dict[str, DataFactory] = {}


def register_data_source(name: str, factory: DataFactory) -> None:
    """Make ``data.source = name`` build its dataset with ``factory(data_config)``."""
    _SOURCES[name] = factory


def data_sources() -> list[str]:
    _ensure_builtin()
    return sorted(_SOURCES)


def _folder_source(data_config: Any) -> Dataset:
    """``"folder"``: a prepared HOI data set folder (:mod:`hoisynth.data.dataset`); its
    features are prepared first when missing."""
    from pathlib import Path

    from hoisynth.data.dataset import (
        HOIStageDataset,
        StageConfig,
        check_hand_model,
        prepare_features,
    )
    from hoisynth.data.index import DatasetIndex
    from hoisynth.errors import HoisynthError

    if not data_config.path:
        raise HoisynthError("data.path is not set; pass the dataset folder (e.g. --data DIR)")
    directory = Path(data_config.path)
    index = DatasetIndex.read(directory)
    hand = data_config.hand_model or index.hand_model
    check_hand_model(index, hand, directory)
    stage = StageConfig(
        stage=data_config.stage,
        grasp_frames=data_config.num_frames if data_config.stage == "grasp" else 50,
        full_frames=data_config.num_frames if data_config.stage == "full" else 200,
        distance_mode=data_config.distance_mode,
        num_pca_comps=data_config.num_pca_comps,
        hand_model=hand,
    )
    if not (directory / "features" / f"{stage.variant}.npz").is_file():
        from hoisynth.text import get_text_encoder

        prepare_features(
            directory,
            stage,
            text_encoder=get_text_encoder(data_config.text_encoder),
            workers=int(data_config.options.get("feature_workers", 2)),
            mano_dir=data_config.options.get("mano_dir"),
        )
    text_code = None
    if data_config.options.get("text_codes", False):
        from hoisynth.text.prompt_code import prompt_code as text_code
    return HOIStageDataset(
        directory,
        stage,
        split=data_config.split,
        text_encoder_name=data_config.text_encoder,
        text_code=text_code,
    )


def _ensure_builtin() -> None:
    if "toy" not in _SOURCES:
        from hoisynth.training.toy import ToyMotionDataset

        register_data_source("toy", ToyMotionDataset.from_config)
    _SOURCES.setdefault("folder", _folder_source)


def build_dataset(data_config: Any) -> Dataset:
    """The dataset named by ``data_config.source`` (see :func:`register_data_source`)."""
    _ensure_builtin()
    factory = _SOURCES.get(data_config.source)
    if factory is None:
        raise TrainingConfigError(
            f"data source {data_config.source!r} is not available (known: "
            f"{', '.join(sorted(_SOURCES))}); register it with "
            "hoisynth.training.register_data_source or pass a dataset to train()"
        )
    return factory(data_config)
