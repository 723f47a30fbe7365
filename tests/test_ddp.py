"""Data parallel: 2 gloo processes with batch b equal 1 process with batch 2b."""

from __future__ import annotations

import pytest
import torch

from hoisynth.training import (
    SeededBatchSampler,
    TrainConfig,
    launch_local,
    load_checkpoint,
    read_metrics,
    train,
)
from hoisynth.training.config import _merge
from hoisynth.training.distributed import DistInfo, detect_environment, init_distributed


@pytest.fixture(autouse=True)
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def ddp_config(**overrides) -> TrainConfig:
    base = {
        "name": "ddp",
        "backbone": "transformer-tiny",
        "backbone_overrides": {
            "dim": 32,
            "ff_dim": 64,
            "num_layers": 1,
            "num_heads": 2,
            "dropout": 0.0,
        },
        "process": "flow",
        "process_settings": {"prediction": "x"},
        # equal lengths: each rank's masked mean then has the same weight as in one process
        "data": {
            "source": "toy",
            "num_frames": 8,
            "options": {
                "num_items": 24,
                "feature_dim": 4,
                "text_dim": 6,
                "object_dim": 3,
                "variable_length": False,
            },
        },
        "batch_size": 8,
        "max_steps": 6,
        "lr": 3e-3,
        # Some parameters have a mathematically zero gradient (the key bias of attention), so
        # their gradient is rounding noise that differs between 1 and 2 processes; Adam's
        # default eps (1e-8) would blow that noise up to lr-sized steps.
        "adam_eps": 1e-6,
        "warmup_steps": 2,
        "ema_decay": 0.5,
        "log_every": 2,
        "ckpt_every": 100,
        "progress": False,
        "tensorboard": False,
        "device": "cpu",
        "seed": 2,
        "cond_drop_prob": 0.3,
    }
    return TrainConfig.from_dict(_merge(base, overrides))


def _worker(config_dict: dict, out_dir: str) -> None:
    info = detect_environment()
    assert info.world_size == 2
    result = train(TrainConfig.from_dict(config_dict), out_dir=out_dir)
    assert result.step == config_dict["max_steps"]
    if info.rank != 0:  # only rank 0 writes
        assert result.checkpoint is None


def test_two_processes_match_one_process_with_double_batch(tmp_path):
    cfg = ddp_config()
    single = train(cfg, out_dir=tmp_path / "one")
    launch_local(_worker, 2, cfg.to_dict(), str(tmp_path / "two"))
    a = load_checkpoint(tmp_path / "one")
    b = load_checkpoint(tmp_path / "two")
    assert b.step == a.step == 6
    assert b.trainer_state["world_size"] == 2
    for part in ("model", "ema"):
        for key, value in getattr(a, part).items():
            torch.testing.assert_close(getattr(b, part)[key], value, rtol=1e-5, atol=1e-5)
    # the logged loss (averaged over ranks) matches too
    rows_a = read_metrics(tmp_path / "one" / "metrics.csv")
    rows_b = read_metrics(tmp_path / "two" / "metrics.csv")
    assert [r["loss"] for r in rows_b] == pytest.approx([r["loss"] for r in rows_a], rel=1e-5)
    assert len(single.losses) == 6


def test_sharded_sampler_splits_the_global_batch():
    one = SeededBatchSampler(13, 6, seed=4)
    ranks = [SeededBatchSampler(13, 6, seed=4, rank=r, world_size=3) for r in range(3)]
    for step in range(7):
        assert sum((s.indices(step) for s in ranks), []) == one.indices(step)


def test_single_process_environment(monkeypatch):
    for var in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(var, raising=False)
    assert init_distributed("cpu") == DistInfo()
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    info = detect_environment()
    assert (info.rank, info.world_size, info.local_rank, info.is_main) == (1, 2, 1, False)
