"""Shared pieces of the training tests: one torch thread, a tiny toy-data TrainConfig."""

from __future__ import annotations

import copy
from typing import Any

import pytest
import torch

from hoisynth.training import TrainConfig
from hoisynth.training.config import _merge

#: A tiny diffusion run on the toy data source; tests override what they need.
TOY_BASE: dict[str, Any] = {
    "name": "tiny",
    "backbone": "transformer-tiny",
    "backbone_overrides": {"dim": 32, "ff_dim": 64, "num_layers": 1, "num_heads": 2},
    "process": "diffusion",
    "process_settings": {"num_train_steps": 50, "prediction": "x0"},
    "data": {
        "source": "toy",
        "num_frames": 8,
        "options": {"num_items": 32, "feature_dim": 4, "text_dim": 6, "object_dim": 3},
    },
    "batch_size": 8,
    "lr": 3e-3,
    "warmup_steps": 2,
    "ema_decay": 0.9,
    "progress": False,
    "tensorboard": False,
    "device": "cpu",
}


def toy_config(base: dict[str, Any], overrides: dict[str, Any]) -> TrainConfig:
    """TOY_BASE, then a test module's ``base`` changes, then a test's ``overrides``."""
    merged = _merge(copy.deepcopy(TOY_BASE), base)
    return TrainConfig.from_dict(_merge(merged, overrides))


@pytest.fixture(autouse=True)
def one_torch_thread():
    # Tiny models: one thread avoids thread-sync stalls when other jobs share the 2 cores.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
