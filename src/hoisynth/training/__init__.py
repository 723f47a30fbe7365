"""Training infrastructure: configs and presets, the trainer, checkpoints, EMA, DDP, logging.

- :mod:`.config`       :class:`TrainConfig` (+ :class:`DataConfig`), presets, overrides
- :mod:`.trainer`      :class:`Trainer`, :func:`train`, :func:`train_command`
- :mod:`.checkpoint`   atomic checkpoints, :func:`load_for_inference`
- :mod:`.ema`          weight EMA; :mod:`.schedule` warm-up + decay learning rate
- :mod:`.distributed`  torchrun detection, seeded sharded sampler, local multi-process launch
- :mod:`.data`         item format, collation, ``batch_to_condition``, data-source registry
- :mod:`.logging`      CSV / TensorBoard metrics and the loss plot
- :mod:`.toy`          a tiny class-conditioned motion set for tests and smoke runs
"""

from hoisynth.training.checkpoint import (
    FORMAT_VERSION,
    CheckpointPayload,
    LoadedCheckpoint,
    list_checkpoints,
    load_checkpoint,
    load_for_inference,
    read_checkpoint_config,
    resolve_checkpoint,
    save_checkpoint,
)
from hoisynth.training.config import (
    PRESETS,
    DataConfig,
    TrainConfig,
    build_network,
    build_process,
    list_presets,
    parse_overrides,
)
from hoisynth.training.data import (
    batch_to_condition,
    build_dataset,
    collate_dicts,
    data_sources,
    infer_data_info,
    register_data_source,
)
from hoisynth.training.distributed import DistInfo, SeededBatchSampler, launch_local
from hoisynth.training.ema import EMA
from hoisynth.training.logging import MetricsLogger, plot_loss_curve, read_metrics
from hoisynth.training.schedule import LRSchedule
from hoisynth.training.toy import ToyMotionDataset
from hoisynth.training.trainer import (
    TrainableProcess,
    Trainer,
    TrainResult,
    clip_gradients,
    evaluate_loss,
    resolve_train_config,
    train,
    train_command,
)

__all__ = [
    "EMA",
    "FORMAT_VERSION",
    "PRESETS",
    "CheckpointPayload",
    "DataConfig",
    "DistInfo",
    "LRSchedule",
    "LoadedCheckpoint",
    "MetricsLogger",
    "SeededBatchSampler",
    "ToyMotionDataset",
    "TrainConfig",
    "TrainResult",
    "TrainableProcess",
    "Trainer",
    "batch_to_condition",
    "build_dataset",
    "build_network",
    "build_process",
    "clip_gradients",
    "collate_dicts",
    "data_sources",
    "evaluate_loss",
    "infer_data_info",
    "launch_local",
    "list_checkpoints",
    "list_presets",
    "load_checkpoint",
    "load_for_inference",
    "parse_overrides",
    "plot_loss_curve",
    "read_checkpoint_config",
    "read_metrics",
    "register_data_source",
    "resolve_checkpoint",
    "resolve_train_config",
    "save_checkpoint",
    "train",
    "train_command",
]
