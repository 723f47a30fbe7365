"""Trainer, config, schedule, EMA, clipping, masking, data helpers and logging."""

from __future__ import annotations

import json
import math

import pytest
import torch

from hoisynth.data.features import FeatureConfig
from hoisynth.errors import HoisynthError, TrainingConfigError
from hoisynth.training import (
    EMA,
    PRESETS,
    LRSchedule,
    SeededBatchSampler,
    ToyMotionDataset,
    TrainConfig,
    Trainer,
    batch_to_condition,
    clip_gradients,
    collate_dicts,
    evaluate_loss,
    list_presets,
    parse_overrides,
    read_metrics,
    train,
)
from hoisynth.training.trainer import resolve_precision
from training_helpers import one_torch_thread, toy_config  # noqa: F401


def tiny_config(**overrides) -> TrainConfig:
    return toy_config({"max_steps": 20, "log_every": 5, "ckpt_every": 10, "seed": 3}, overrides)


# ------------------------------------------------------------------ schedule / EMA / clipping
def test_lr_schedule_closed_form():
    s = LRSchedule(1e-3, warmup_steps=10, total_steps=110, decay="cosine", min_lr_ratio=0.1)
    assert s(0) == pytest.approx(1e-4)
    assert s(9) == pytest.approx(1e-3)
    assert s(10) == pytest.approx(1e-3)
    assert s(60) == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))  # half way: cos(pi/2) = 0
    assert s(110) == pytest.approx(1e-4)
    assert s(500) == pytest.approx(1e-4)
    lin = LRSchedule(2.0, warmup_steps=0, total_steps=100, decay="linear")
    assert [lin(k) for k in (0, 25, 100)] == pytest.approx([2.0, 1.5, 0.0])
    const = LRSchedule(1.0, warmup_steps=4, total_steps=10, decay="constant")
    assert [const(k) for k in (0, 1, 3, 9)] == pytest.approx([0.25, 0.5, 1.0, 1.0])
    with pytest.raises(TrainingConfigError):
        LRSchedule(1.0, 0, 10, decay="exp")


def test_ema_matches_closed_form():
    model = torch.nn.Linear(1, 1, bias=False)
    d = 0.8
    with torch.no_grad():
        model.weight.fill_(2.0)
    ema = EMA(model, decay=d)
    values = [1.0, -3.0, 5.0, 0.5]
    for v in values:
        with torch.no_grad():
            model.weight.fill_(v)
        ema.update(model)
    n = len(values)
    expected = d**n * 2.0 + sum((1 - d) * d ** (n - 1 - k) * v for k, v in enumerate(values))
    assert ema.shadow["weight"].item() == pytest.approx(expected, rel=1e-6)
    # copy_to puts the average into a model
    target = torch.nn.Linear(1, 1, bias=False)
    ema.copy_to(target)
    assert target.weight.item() == pytest.approx(expected, rel=1e-6)
    warm = EMA(model, decay=0.9999, warmup=True)
    assert warm.decay_at(1) == pytest.approx(2 / 11)
    assert warm.decay_at(10**7) == pytest.approx(0.9999)


def test_clip_gradients_norm():
    a = torch.nn.Parameter(torch.zeros(1))
    b = torch.nn.Parameter(torch.zeros(1))
    a.grad, b.grad = torch.tensor([3.0]), torch.tensor([4.0])
    assert clip_gradients([a, b], 1.0) == pytest.approx(5.0)
    assert (a.grad.item(), b.grad.item()) == pytest.approx((0.6, 0.8), rel=1e-5)
    a.grad, b.grad = torch.tensor([0.3]), torch.tensor([0.4])
    assert clip_gradients([a, b], 1.0) == pytest.approx(0.5)
    assert (a.grad.item(), b.grad.item()) == pytest.approx((0.3, 0.4))  # below: untouched


def test_trainer_clips_to_max_norm(tmp_path):
    free = Trainer(tiny_config(grad_clip=None), out_dir=tmp_path / "a")
    clipped = Trainer(tiny_config(grad_clip=1e-3), out_dir=tmp_path / "b")
    batch = collate_dicts([free.dataset[i] for i in range(8)])
    _, norm_free, _ = free.compute_gradients(batch)
    manual = math.sqrt(sum(float((p.grad**2).sum()) for p in free.params if p.grad is not None))
    assert norm_free == pytest.approx(manual, rel=1e-5)
    _, norm_before, _ = clipped.compute_gradients(batch)
    assert norm_before == pytest.approx(norm_free, rel=1e-5) and norm_free > 1e-2
    after = math.sqrt(sum(float((p.grad**2).sum()) for p in clipped.params if p.grad is not None))
    assert after == pytest.approx(1e-3, rel=1e-3)


def test_mixed_precision_is_off_on_cpu():
    cpu = torch.device("cpu")
    for p in ("auto", "bf16", "fp16", "fp32"):
        assert resolve_precision(p, cpu) is None
    assert resolve_precision("fp16", torch.device("cuda")) is torch.float16
    assert resolve_precision("bf16", torch.device("cuda")) is torch.bfloat16


# ------------------------------------------------------------------ learning
@pytest.mark.parametrize(
    "process,settings",
    [("diffusion", {"num_train_steps": 50, "prediction": "x0"}), ("flow", {"prediction": "x"})],
)
def test_training_lowers_the_loss(tmp_path, process, settings):
    cfg = tiny_config(process=process, process_settings=settings, max_steps=80, ckpt_every=1000)
    trainer = Trainer(cfg, out_dir=tmp_path)
    eval_batch = collate_dicts([trainer.dataset[i] for i in range(16)])
    before = evaluate_loss(trainer.net, trainer.process, eval_batch, seed=11)
    result = trainer.fit()
    after = evaluate_loss(trainer.net, trainer.process, eval_batch, seed=11)
    assert result.step == 80 and len(result.losses) == 80
    assert after < 0.5 * before, (before, after)
    assert sum(result.losses[-10:]) < 0.6 * sum(result.losses[:10])


def test_padded_frames_do_not_change_the_loss(tmp_path):
    cfg = tiny_config()
    clean = Trainer(cfg, out_dir=tmp_path / "a")
    noisy = Trainer(cfg, out_dir=tmp_path / "b")
    items = [clean.dataset[i] for i in range(8)]
    assert any(not it["frame_mask"].all() for it in items)
    garbage = []
    for it in items:
        x = it["x"].clone()
        x[~it["frame_mask"]] = 1e3
        garbage.append(dict(it, x=x))
    loss_a, _, _ = clean.compute_gradients(collate_dicts(items))
    loss_b, _, _ = noisy.compute_gradients(collate_dicts(garbage))
    assert loss_a == pytest.approx(loss_b, rel=1e-6)


def test_condition_dropout_rate_and_effect(tmp_path):
    trainer = Trainer(tiny_config(cond_drop_prob=0.25), out_dir=tmp_path / "a")
    x = torch.zeros(8, 8, 4)
    drops = torch.cat([trainer._draws(s, x)[0] for s in range(400)])
    assert abs(drops.float().mean().item() - 0.25) < 0.03
    # p = 1: every condition replaced by the null condition -> the text cannot matter
    full = Trainer(tiny_config(cond_drop_prob=1.0), out_dir=tmp_path / "b")
    items = [full.dataset[i] for i in range(8)]
    other = [dict(it, text_pooled=torch.randn(6), object_code=torch.randn(3)) for it in items]
    la, _, _ = full.compute_gradients(collate_dicts(items))
    full.optimizer.zero_grad()
    lb, _, _ = full.compute_gradients(collate_dicts(other))
    assert la == pytest.approx(lb, rel=1e-6)


def test_training_is_deterministic(tmp_path):
    a = train(tiny_config(max_steps=6), out_dir=tmp_path / "a")
    b = train(tiny_config(max_steps=6), out_dir=tmp_path / "b")
    c = train(tiny_config(max_steps=6, seed=4), out_dir=tmp_path / "c")
    assert a.losses == b.losses
    assert a.losses != c.losses


def test_init_from_starts_at_the_source_weights_and_rejects_another_model(tmp_path):
    train(tiny_config(max_steps=10), out_dir=tmp_path / "src")
    src = Trainer(tiny_config(), out_dir=tmp_path / "src", resume=True)
    fresh = Trainer(tiny_config(seed=9), out_dir=tmp_path / "fresh")
    tuned = Trainer(tiny_config(seed=9, init_from=str(tmp_path / "src")), out_dir=tmp_path / "ft")
    src_ema = src.ema.state_dict()
    tuned_net = tuned.net.state_dict()
    assert tuned.step == 0
    for key, value in tuned_net.items():  # the network *and* its EMA start at the source EMA
        torch.testing.assert_close(value, src_ema[key])
        torch.testing.assert_close(tuned.ema.state_dict()[key], src_ema[key])
    assert any(not torch.equal(v, tuned_net[k]) for k, v in fresh.net.state_dict().items())
    wider = {"backbone_overrides": {"dim": 48, "ff_dim": 64, "num_layers": 1, "num_heads": 2}}
    with pytest.raises(HoisynthError, match="init_from weights|trained with"):
        Trainer(tiny_config(init_from=str(tmp_path / "src"), **wider), out_dir=tmp_path / "bad")


# ------------------------------------------------------------------ logging
def test_metrics_csv_and_loss_plot(tmp_path):
    result = train(tiny_config(max_steps=12, log_every=4, ckpt_every=8), out_dir=tmp_path)
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [int(r["step"]) for r in rows] == [4, 8, 12]
    for key in ("loss", "mse", "lr", "grad_norm", "it_per_s"):
        assert key in rows[0]
    # each row is the window mean of the per-step losses
    assert rows[1]["loss"] == pytest.approx(sum(result.losses[4:8]) / 4, rel=1e-9)
    png = (tmp_path / "loss.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["data"]["feature_dim"] == 4  # filled in from the data set


# ------------------------------------------------------------------ config
def test_presets_exist_and_follow_the_papers():
    names = set(list_presets())
    base = [
        "diffh2o-grasp",
        "diffh2o-interaction",
        "flowhoi-grasp",
        "flowhoi-manipulation",
        "single-stage",
    ]
    assert {*base, *(f"{n}-cpu" for n in base), "default"} <= names
    g = TrainConfig.from_preset("diffh2o-grasp")
    i = TrainConfig.from_preset("diffh2o-interaction")
    assert g.process == i.process == "diffusion"
    assert g.process_config().prediction == "epsilon" and i.process_config().prediction == "x0"
    assert g.process_config().num_train_steps == 400 and g.ema_decay == 0.9999
    assert (g.batch_size, g.lr, g.weight_decay) == (32, 1e-4, 1e-2)
    f = TrainConfig.from_preset("flowhoi-manipulation")
    assert f.process == "flow" and f.process_config().prediction == "x"
    assert f.alignment_config().enabled and f.alignment_config().weight == 0.1
    assert f.data.feature_dim == 117 and f.max_steps == 200_000 and f.lr_decay == "linear"
    assert TrainConfig.from_preset("flowhoi-grasp").max_steps == 500_000
    for name in PRESETS:
        cfg = TrainConfig.from_preset(name)
        assert cfg.data.feature_dim == cfg.data.feature_config().dim, name
        assert cfg.data.feature_config().include_object == (cfg.data.stage == "full")
        if name.endswith("-cpu"):
            assert cfg.backbone.endswith("-tiny") and cfg.max_steps <= 500
    assert FeatureConfig(include_object=True).dim == 117
    from hoisynth.training.config import TWO_STAGE_PRESETS

    for grasp_name, full_name in TWO_STAGE_PRESETS.values():
        assert TrainConfig.from_preset(grasp_name).data.stage == "grasp"
        assert TrainConfig.from_preset(full_name).data.stage == "full"
    over = TrainConfig.from_preset("flowhoi-grasp-cpu", lr=1e-3, **{"data.path": "d"})
    assert over.lr == 1e-3 and over.data.path == "d" and over.data.stage == "grasp"


def test_config_json_roundtrip_and_overrides(tmp_path):
    cfg = tiny_config(adam_betas=[0.8, 0.95], feature_weights=[1, 2, 3, 4])
    cfg.save(tmp_path / "c.json")
    back = TrainConfig.load(tmp_path / "c.json")
    assert back == cfg and back.adam_betas == (0.8, 0.95)
    parsed = parse_overrides(
        [
            "lr=5e-4",
            "data.stage=grasp",
            "grad_clip=null",
            "tensorboard=True",
            "process_settings.prediction=epsilon",
            "backbone=unet1d-tiny",
        ]
    )
    assert parsed == {
        "lr": 5e-4,
        "data.stage": "grasp",
        "grad_clip": None,
        "tensorboard": True,
        "process_settings.prediction": "epsilon",
        "backbone": "unet1d-tiny",
    }
    new = cfg.with_overrides(["lr=5e-4", "max_steps=1e3", "process_settings.prediction=epsilon"])
    assert new.lr == 5e-4 and new.max_steps == 1000 and new.process_config().prediction == "epsilon"
    assert new.process_settings["num_train_steps"] == 50  # nested dicts are merged, not replaced


@pytest.mark.parametrize(
    "override,needle",
    [
        (["lrr=1"], "did you mean 'lr'"),
        (["batch_size=abc"], "batch_size"),
        (["process_settings.predicton=x0"], "process_settings.prediction"),
        (["process=gan"], "process"),
        (["precision=fp8"], "precision"),
        (["lr"], "key=value"),
        (["data.known_prefix_frames=2"], "flow"),
    ],
)
def test_bad_overrides_raise_one_line_errors(override, needle):
    with pytest.raises(HoisynthError) as info:
        tiny_config().with_overrides(override)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_unknown_preset_and_missing_file(tmp_path):
    with pytest.raises(TrainingConfigError, match="unknown preset"):
        TrainConfig.from_preset("nope")
    with pytest.raises(TrainingConfigError, match="does not exist"):
        TrainConfig.load(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(TrainingConfigError, match="not valid JSON"):
        TrainConfig.load(tmp_path / "bad.json")


def test_data_dim_mismatch_is_reported(tmp_path):
    cfg = tiny_config(**{"data.feature_dim": 117, "data.options": {"feature_dim": 4}})
    with pytest.raises(TrainingConfigError, match="feature_dim 4 but the config expects 117"):
        Trainer(cfg, out_dir=tmp_path)


# ------------------------------------------------------------------ data helpers
def test_collate_pads_and_batch_to_condition():
    items = [
        {"x": torch.ones(3, 2), "text_tokens": torch.ones(2, 5), "object_code": torch.zeros(4)},
        {"x": torch.ones(5, 2), "text_tokens": torch.ones(4, 5), "object_code": torch.ones(4)},
    ]
    batch = collate_dicts(items)
    assert batch["x"].shape == (2, 5, 2) and batch["x"][0, 3:].abs().sum() == 0
    assert batch["frame_mask"].tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    assert batch["text_mask"].tolist() == [[True, True, False, False], [True] * 4]
    cond = batch_to_condition(batch)
    assert cond.text_tokens.shape == (2, 4, 5) and cond.object_code.shape == (2, 4)
    assert cond.frame_mask.dtype == torch.bool and cond.text_pooled is None
    assert cond.batch_size() == 2


def test_seeded_sampler_epochs_and_resume():
    s = SeededBatchSampler(10, 4, seed=1)
    first = [s.indices(k) for k in range(5)]  # 20 positions = 2 epochs
    flat = [i for b in first for i in b]
    assert sorted(flat[:10]) == list(range(10)) and sorted(flat[10:]) == list(range(10))
    assert flat[:10] != flat[10:]
    resumed = SeededBatchSampler(10, 4, seed=1, start_step=3, stop_step=5)
    assert list(resumed) == first[3:5] and len(resumed) == 2
    with pytest.raises(TrainingConfigError, match="multiple"):
        SeededBatchSampler(10, 5, seed=0, world_size=2)


def test_toy_dataset_is_deterministic():
    a, b = ToyMotionDataset(seed=5), ToyMotionDataset(seed=5)
    for i in (0, 7):
        for k, v in a[i].items():
            assert torch.equal(v, b[i][k])
    assert not torch.equal(a[0]["x"], ToyMotionDataset(seed=6)[0]["x"])


def test_two_stage_resume_keeps_each_stage_s_own_settings(tiny_dataset, tmp_path):
    """``train --preset default --resume`` continues each stage with the config saved in its
    checkpoint: a stage trained for 4 steps with a small backbone is not trained on to the
    preset's length (nor loaded into the preset's full-size backbone)."""
    from hoisynth.training.checkpoint import resolve_checkpoint
    from hoisynth.training.two_stage import train_two_stage

    small = ["batch_size=2", "progress=false", "ckpt_every=4", "warmup_steps=1",
             "backbone_overrides.dim=16", "backbone_overrides.ff_dim=32",
             "backbone_overrides.num_layers=1"]  # fmt: skip
    out = tmp_path / "run"
    train_two_stage("default", tiny_dataset, out, [*small, "max_steps=4"])
    steps = {s: resolve_checkpoint(out / s).name for s in ("grasp", "full")}
    assert steps == {"grasp": "step_000004", "full": "step_000004"}
    train_two_stage("default", tiny_dataset, out, ["progress=false"], resume=True)
    assert {s: resolve_checkpoint(out / s).name for s in ("grasp", "full")} == steps
    assert (out / "model.json").is_file() and (out / "bps.npz").is_file()


def test_train_cli_stop_at_stops_early_and_resume_finishes(tiny_dataset, tmp_path):
    """``hoisynth train --stop-at N`` writes step N (the schedule still ends at max_steps);
    ``--resume`` then trains to max_steps; a two-stage preset refuses it in one line."""
    from typer.testing import CliRunner

    from hoisynth.cli import app
    from hoisynth.training.checkpoint import resolve_checkpoint

    out = tmp_path / "full"
    args = ["train", "--preset", "default-full", "--data", str(tiny_dataset), "--out", str(out),
            "max_steps=6", "batch_size=2", "progress=false", "ckpt_every=3", "warmup_steps=1",
            "backbone_overrides.dim=16", "backbone_overrides.ff_dim=32",
            "backbone_overrides.num_layers=1"]  # fmt: skip
    runner = CliRunner()
    res = runner.invoke(app, [*args, "--stop-at", "3"])
    assert res.exit_code == 0, res.output
    assert "trained to step 3" in res.output and resolve_checkpoint(out).name == "step_000003"
    res = runner.invoke(app, ["train", "--resume", "--out", str(out), "progress=false"])
    assert res.exit_code == 0, res.output
    assert resolve_checkpoint(out).name == "step_000006"
    res = runner.invoke(app, ["train", "--preset", "default", "--stop-at", "3"])
    assert res.exit_code != 0 and "one stage" in res.output
