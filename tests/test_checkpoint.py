"""Checkpoints: files, atomicity, pruning, load errors, exact resume, inference loading."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file

from hoisynth.errors import CheckpointError, TrainingConfigError
from hoisynth.generative import FlowMatching, GaussianDiffusion
from hoisynth.training import (
    TrainConfig,
    Trainer,
    list_checkpoints,
    load_checkpoint,
    load_for_inference,
    read_metrics,
    resolve_checkpoint,
    resolve_train_config,
    train,
)
from hoisynth.training import checkpoint as ckpt_mod
from training_helpers import one_torch_thread, toy_config  # noqa: F401


def tiny_config(**overrides) -> TrainConfig:
    return toy_config(
        {
            "data": {
                "options": {"num_items": 24, "feature_dim": 4, "text_dim": 6, "object_dim": 3}
            },
            "max_steps": 10,
            "log_every": 2,
            "ckpt_every": 5,
            "keep_last": 3,
            "seed": 1,
        },
        overrides,
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished 10-step run (checkpoints at 5 and 10)."""
    out = tmp_path_factory.mktemp("run")
    result = train(tiny_config(), out_dir=out)
    return out, result


def _copy_run(src, dst):
    shutil.copytree(src, dst)
    return dst


def one_line_error(fn, match):
    with pytest.raises(CheckpointError) as info:
        fn()
    msg = str(info.value)
    assert match in msg, msg
    assert "\n" not in msg
    return msg


# ------------------------------------------------------------------ files
def test_checkpoint_layout_and_contents(trained):
    out, result = trained
    root = out / "checkpoints"
    assert [s for s, _ in list_checkpoints(root)] == [5, 10]
    assert (root / "latest").read_text().strip() == "step_000010"
    ckpt = result.checkpoint
    assert ckpt == root / "step_000010" == resolve_checkpoint(out)
    for name in (
        "model.safetensors",
        "ema.safetensors",
        "optimizer.pt",
        "rng.safetensors",
        "config.json",
        "trainer_state.json",
    ):
        assert (ckpt / name).is_file(), name
    opt = torch.load(ckpt / "optimizer.pt", weights_only=True)
    assert opt["optimizer"]["state"] and opt["optimizer"]["param_groups"][0]["lr"] > 0
    meta = json.loads((ckpt / "config.json").read_text())
    assert meta["format_version"] == ckpt_mod.FORMAT_VERSION
    assert meta["backbone_spec"]["kind"] == "transformer"
    assert meta["backbone_spec"]["config"]["feature_dim"] == 4
    assert meta["process"] == {
        "type": "diffusion",
        "config": {
            "num_train_steps": 50,
            "prediction": "x0",
            "schedule": "cosine",
            "variance": "fixed_small",
            "clip_x0": None,
        },
    }
    assert meta["data_info"]["source"] == "toy" and meta["train_config"]["data"]["text_dim"] == 6
    state = json.loads((ckpt / "trainer_state.json").read_text())
    assert state["step"] == 10 and state["ema_updates"] == 10
    assert len(state["numpy_rng"][1]) == 624 and len(state["python_rng"][1]) == 625
    rng = load_file(str(ckpt / "rng.safetensors"))
    assert rng["torch_cpu"].dtype == torch.uint8


def test_load_for_inference_uses_ema_weights_and_saved_config(trained):
    out, result = trained
    net, process, cfg = load_for_inference(out)
    assert not net.training
    assert isinstance(process, GaussianDiffusion) and process.config.prediction == "x0"
    assert process.num_steps == 50 and cfg.data.feature_dim == 4
    ema = load_file(str(result.checkpoint / "ema.safetensors"))
    model = load_file(str(result.checkpoint / "model.safetensors"))
    for k, v in net.state_dict().items():
        assert torch.equal(v, ema[k]), k
    assert any(not torch.equal(ema[k], model[k]) for k in ema)  # EMA differs from raw weights
    # explicit overrides win over the saved config
    _, p2, c2 = load_for_inference(out, {"process_settings.schedule": "linear"})
    assert p2.config.schedule == "linear" and c2.process_settings["num_train_steps"] == 50
    # an older checkpoint can be chosen explicitly
    _, _, c5 = load_for_inference(out / "checkpoints" / "step_000005")
    assert c5 == cfg


def test_keep_last_prunes_old_checkpoints(tmp_path):
    train(tiny_config(max_steps=8, ckpt_every=2, keep_last=2, log_every=4), out_dir=tmp_path)
    root = tmp_path / "checkpoints"
    assert [s for s, _ in list_checkpoints(root)] == [6, 8]
    assert (root / "latest").read_text().strip() == "step_000008"


# ------------------------------------------------------------------ atomicity
def test_crash_while_writing_keeps_previous_checkpoint(trained, tmp_path, monkeypatch):
    out = _copy_run(trained[0], tmp_path / "run")
    root = out / "checkpoints"
    trainer = Trainer(tiny_config(max_steps=12), out_dir=out, resume=True)
    assert trainer.step == 10
    trainer.step = 11  # pretend one more update happened

    def boom(*args, **kwargs):  # crash after the weights files are written
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(ckpt_mod.torch, "save", boom)
    with pytest.raises(OSError, match="simulated"):
        trainer.save()
    monkeypatch.undo()
    assert [s for s, _ in list_checkpoints(root)] == [5, 10]
    assert not list(root.glob("ckpt.tmp-*"))
    assert (root / "latest").read_text().strip() == "step_000010"
    assert load_checkpoint(out).step == 10
    # a killed process leaves a half-written temp folder: it is ignored, then cleaned up
    stray = root / "ckpt.tmp-dead"
    stray.mkdir()
    (stray / "model.safetensors").write_bytes(b"\x00" * 10)
    assert resolve_checkpoint(out) == root / "step_000010"
    net, _, _ = load_for_inference(out)
    assert net is not None
    trainer.save()
    assert not stray.exists() and resolve_checkpoint(out) == root / "step_000011"


def test_crash_after_rename_before_latest_update(trained, tmp_path):
    out = _copy_run(trained[0], tmp_path / "run")
    root = out / "checkpoints"
    ckpt_mod.atomic_write_text(root / "latest", "step_000005\n")  # pointer not yet updated
    assert load_checkpoint(out).step == 5  # consistent: the pointer is the commit


# ------------------------------------------------------------------ load errors
def test_load_errors_are_one_line(trained, tmp_path):
    out = _copy_run(trained[0], tmp_path / "run")
    step = out / "checkpoints" / "step_000010"
    one_line_error(lambda: load_for_inference(tmp_path / "nowhere"), "does not exist")
    (tmp_path / "empty").mkdir()
    one_line_error(lambda: load_for_inference(tmp_path / "empty"), "contains no checkpoint")

    # shape mismatch with the requested config
    msg = one_line_error(
        lambda: load_for_inference(out, {"data.feature_dim": 5}),
        "was trained with feature_dim 4 but the requested model has feature_dim 5",
    )
    assert str(step) in msg
    one_line_error(
        lambda: load_for_inference(out, {"backbone_overrides.num_layers": 2}),
        "num_layers 1 but the requested model has num_layers 2",
    )
    one_line_error(
        lambda: load_for_inference(out, {"backbone": "dit-tiny"}),
        "backbone kind transformer but the requested model is dit",
    )

    # wrong format version
    meta = json.loads((step / "config.json").read_text())
    (step / "config.json").write_text(json.dumps({**meta, "format_version": 99}))
    one_line_error(lambda: load_for_inference(out), "format version 99")
    (step / "config.json").write_text("{not json")
    one_line_error(lambda: load_for_inference(out), "not valid JSON")
    (step / "config.json").write_text(json.dumps(meta))

    # corrupt / truncated safetensors
    good = (step / "ema.safetensors").read_bytes()
    (step / "ema.safetensors").write_bytes(b"garbage" * 10)
    one_line_error(lambda: load_for_inference(out), "ema.safetensors is corrupt")
    (step / "ema.safetensors").write_bytes(good[: len(good) // 2])
    one_line_error(lambda: load_for_inference(out), "ema.safetensors is corrupt")
    (step / "ema.safetensors").write_bytes(good)

    # weights that do not fit the saved spec (edited file)
    tensors = load_file(str(step / "ema.safetensors"))
    name = next(iter(tensors))
    from safetensors.torch import save_file

    save_file({**tensors, name: torch.zeros(3, 3, 3)}, str(step / "ema.safetensors"))
    one_line_error(lambda: load_for_inference(out), f"parameter {name!r} has shape (3, 3, 3)")
    del tensors[name]
    save_file(tensors, str(step / "ema.safetensors"))
    one_line_error(lambda: load_for_inference(out), "lacks 1 parameter")
    (step / "ema.safetensors").write_bytes(good)

    # corrupt optimizer state on resume
    opt = (step / "optimizer.pt").read_bytes()
    (step / "optimizer.pt").write_bytes(b"not a zip")
    one_line_error(lambda: load_checkpoint(out), "optimizer.pt is corrupt")
    (step / "optimizer.pt").write_bytes(opt)

    # missing file
    (step / "ema.safetensors").unlink()
    one_line_error(lambda: load_for_inference(out), "is missing ema.safetensors")

    # latest pointing to a deleted folder
    shutil.rmtree(step)
    one_line_error(lambda: load_for_inference(out), "latest file")


def test_resume_guards(trained, tmp_path):
    with pytest.raises(CheckpointError, match="nothing to resume"):
        Trainer(tiny_config(), out_dir=tmp_path / "fresh", resume=True)
    out = _copy_run(trained[0], tmp_path / "run")
    with pytest.raises(TrainingConfigError, match="--resume"):
        Trainer(tiny_config(), out_dir=out)
    # resume config: the saved one, with overrides on top
    cfg = resolve_train_config(resume=True, out=out, overrides=["max_steps=20"])
    assert cfg.max_steps == 20 and cfg.data.feature_dim == 4 and cfg.out_dir == str(out)


# ------------------------------------------------------------------ exact resume
@pytest.mark.parametrize(
    "overrides",
    [
        # diffusion, network dropout on: needs the torch RNG state restored
        {
            "backbone_overrides": {
                "dim": 32,
                "ff_dim": 64,
                "num_layers": 1,
                "num_heads": 2,
                "dropout": 0.2,
            }
        },
        # flow with a known prefix and the alignment loss (its head and optimizer state resume)
        {
            "process": "flow",
            "process_settings": {"prediction": "x"},
            "backbone": "dit-tiny",
            "backbone_overrides": {
                "dim": 32,
                "ff_dim": 64,
                "num_layers": 1,
                "num_heads": 2,
                "object_proj_dim": 8,
                "time_freq_dim": 32,
            },
            "data.known_prefix_frames": 2,
            "alignment": {
                "enabled": True,
                "embed_dim": 16,
                "d_model": 16,
                "num_layers": 1,
                "num_heads": 2,
                "ff_dim": 32,
                "dropout": 0.0,
                "text_hidden": 16,
            },
        },
    ],
    ids=["diffusion-dropout", "flow-alignment"],
)
def test_resume_continues_exactly(tmp_path, overrides):
    n, k = 12, 5
    cfg = tiny_config(max_steps=n, ckpt_every=k, log_every=2, **overrides)
    straight = train(cfg, out_dir=tmp_path / "a")
    # interrupted run: killed at step 8 (after the step-5 checkpoint, no final save)
    first = train(cfg, out_dir=tmp_path / "b", stop_at=8, save_final=False)
    assert first.step == 8 and resolve_checkpoint(tmp_path / "b").name == "step_000005"
    assert read_metrics(tmp_path / "b" / "metrics.csv")[-1]["step"] == 8
    second = train(cfg, out_dir=tmp_path / "b", resume=True)
    assert second.start_step == k and second.step == n
    assert first.losses[:k] == straight.losses[:k]
    assert second.losses == straight.losses[k:]  # bitwise on CPU
    a = load_checkpoint(tmp_path / "a")
    b = load_checkpoint(tmp_path / "b")
    for part in ("model", "ema"):
        for key, value in getattr(a, part).items():
            assert torch.equal(value, getattr(b, part)[key]), (part, key)
    if a.alignment is not None:
        for key, value in a.alignment.items():
            assert torch.equal(value, b.alignment[key]), key
    rows_a = read_metrics(tmp_path / "a" / "metrics.csv")
    rows_b = read_metrics(tmp_path / "b" / "metrics.csv")
    assert [r["step"] for r in rows_a] == [r["step"] for r in rows_b]
    assert [r["loss"] for r in rows_a] == [r["loss"] for r in rows_b]
    if "flow" in str(overrides):
        net, process, _ = load_for_inference(tmp_path / "b")
        assert isinstance(process, FlowMatching) and net.kind == "dit"
