"""The training loop: AdamW + warm-up/decay, EMA, clipping, mixed precision, DDP, exact resume.

One update ``s`` (0-based) does, in this order:

1. take the global batch ``s`` from :class:`~.distributed.SeededBatchSampler` (this rank's slice);
2. draw, from a generator seeded by ``(seed, s)``, the condition-dropout mask, the process times
   and the noise for the *whole global batch* and keep this rank's slice (so W processes with
   batch b reproduce one process with batch W b);
3. loss = the process's masked loss (+ ``weight * L_align`` when the alignment loss is on),
   under autocast on GPU (bf16, or fp16 with a GradScaler);
4. backward, unscale, clip the global gradient norm, set ``lr = schedule(s)``, AdamW step;
5. EMA update; CSV row every ``log_every`` steps; checkpoint every ``ckpt_every`` steps.

Since every random draw of step ``s`` depends on ``(seed, s)`` only, and the checkpoint holds the
weights, EMA, optimizer, torch/numpy/python RNG states (network dropout) and the logging window,
a resumed run continues bit for bit (CPU) like an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from safetensors.torch import load_file
from torch import nn
from torch.utils.data import DataLoader, Dataset

from hoisynth.errors import CheckpointError, TrainingConfigError
from hoisynth.generative import (
    FlowMatching,
    GaussianDiffusion,
    MotionTextAlignment,
    drop_mask,
)
from hoisynth.models.conditioning import Condition
from hoisynth.models.registry import backbone_spec
from hoisynth.training.checkpoint import (
    EMA_FILE,
    CheckpointPayload,
    list_checkpoints,
    load_checkpoint,
    load_weights,
    read_checkpoint_config,
    resolve_checkpoint,
    save_checkpoint,
)
from hoisynth.training.config import TrainConfig, build_network, build_process
from hoisynth.training.data import batch_to_condition, build_dataset, collate_dicts, infer_data_info
from hoisynth.training.distributed import (
    DistInfo,
    SeededBatchSampler,
    barrier,
    cleanup_distributed,
    init_distributed,
    mean_across_ranks,
    step_generator,
)
from hoisynth.training.ema import EMA
from hoisynth.training.logging import MetricsLogger
from hoisynth.training.schedule import LRSchedule

CHECKPOINT_SUBDIR = "checkpoints"


class TrainableProcess(Protocol):
    """What the trainer needs from a generative process."""

    def training_loss(
        self,
        net: nn.Module,
        x0: torch.Tensor,
        cond: Condition | None,
        frame_mask: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """x0: (B, T, D); frame_mask: (B, T) bool. Returns (scalar loss, float logs)."""
        ...


@dataclass
class TrainResult:
    """Outcome of :meth:`Trainer.fit`.

    Attributes:
        out_dir: run folder.
        start_step, step: first and last step of this call (``losses[i]`` is step
            ``start_step + i + 1``'s loss, averaged over processes).
        losses: per-step losses of this call.
        checkpoint: last checkpoint written (None if none).
        config: effective config (data dims filled in).
    """

    out_dir: Path
    start_step: int
    step: int
    losses: list[float] = field(default_factory=list)
    checkpoint: Path | None = None
    config: TrainConfig | None = None


def clip_gradients(parameters: list[nn.Parameter], max_norm: float | None) -> float:
    """Global L2 norm of the gradients before clipping; scales them to ``max_norm`` if above.

    ``coef = min(1, max_norm / (norm + 1e-6))``; ``max_norm`` None or <= 0 only measures.
    """
    grads = [p.grad for p in parameters if p.grad is not None]
    if not grads:
        return 0.0
    norms = torch.stack([torch.linalg.vector_norm(g.detach().float()) for g in grads])
    total = torch.linalg.vector_norm(norms)
    if max_norm is not None and max_norm > 0:
        coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(coef.to(g.dtype))
    return float(total)


def resolve_device(name: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainingConfigError("device=cuda but no CUDA GPU is visible; use device=cpu or auto")
    return torch.device(name)


def resolve_precision(precision: str, device: torch.device) -> torch.dtype | None:
    """Autocast dtype (None = full fp32). Mixed precision is GPU-only; CPU always runs fp32."""
    if device.type != "cuda" or precision == "fp32":
        return None
    if precision == "fp16":
        return torch.float16
    if precision == "bf16" or torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return None


def _accepts(fn: Callable[..., Any], name: str) -> bool:
    params = inspect.signature(fn).parameters
    return name in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


class _LossModule(nn.Module):
    """Network (+ alignment head) and the loss, as one module so that DDP wraps the forward."""

    def __init__(
        self, net: nn.Module, process: TrainableProcess, alignment: nn.Module | None, weight: float
    ) -> None:
        super().__init__()
        self.net = net
        self.alignment = alignment
        self.process = process
        self.align_weight = float(weight)

    def forward(
        self,
        x: torch.Tensor,
        cond: Condition,
        frame_mask: torch.Tensor | None,
        kwargs: dict[str, Any],
        scene: Any = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        # A batch with a ``scene`` (scene-conditioned networks): the process calls the network
        # bound to it, ``net.bind(scene)(x, t, cond)``, so the scene encoder trains with it.
        net = self.net if scene is None else self.net.bind(scene)
        step_fn = getattr(self.process, "training_step", None)
        if step_fn is not None:
            out = step_fn(net, x, cond, frame_mask, **kwargs)
            loss, logs, prediction = out.loss, dict(out.logs), out.prediction
        else:
            loss, logs = self.process.training_loss(net, x, cond, frame_mask, **kwargs)
            logs, prediction = dict(logs), None
        if self.alignment is not None:
            if prediction is None:
                raise TrainingConfigError(
                    "the alignment loss needs a process with training_step (a clean prediction)"
                )
            align = self.alignment(prediction.float(), dataclasses.replace(cond, drop=None))
            logs["loss_gen"] = float(loss.detach())
            loss = loss + self.align_weight * align.loss
            logs.update(align.logs)
            logs["loss"] = float(loss.detach())
        return loss, logs


def _rng_state(device: torch.device) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors = {"torch_cpu": torch.get_rng_state()}
    if device.type == "cuda":
        tensors["cuda"] = torch.cuda.get_rng_state(device)
    # The legacy global numpy RNG is what user/data code may use; save it as is.
    np_state = np.random.get_state(legacy=True)  # noqa: NPY002
    py_state = random.getstate()
    return tensors, {
        "numpy_rng": [np_state[0], np_state[1].tolist(), *(float(v) for v in np_state[2:])],
        "python_rng": [py_state[0], list(py_state[1]), py_state[2]],
    }


def _set_rng_state(tensors: dict[str, torch.Tensor], state: dict[str, Any], device) -> None:
    torch.set_rng_state(tensors["torch_cpu"].to(torch.uint8))
    if device.type == "cuda" and "cuda" in tensors:
        torch.cuda.set_rng_state(tensors["cuda"].to(torch.uint8), device)
    if "numpy_rng" in state:
        name, keys, pos, has_gauss, cached = state["numpy_rng"]
        np.random.set_state(  # noqa: NPY002
            (name, np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss), float(cached))
        )
    if "python_rng" in state:
        version, internal, gauss = state["python_rng"]
        random.setstate((version, tuple(internal), gauss))


class Trainer:
    """Trains a backbone with a generative process on a dict dataset.

    Args:
        config: :class:`TrainConfig`.
        dataset: training set (default: built from ``config.data``); see
            :mod:`hoisynth.training.data` for the item format.
        collate_fn: batch builder (default: ``dataset.collate`` or :func:`collate_dicts`).
        out_dir: run folder (default ``config.out_dir``).
        resume: False, True (latest checkpoint in ``out_dir``) or a checkpoint path.
        dist_info: data-parallel placement (default: single process).
        process: use this process instead of the one ``config`` names (any
            :class:`TrainableProcess`; it is not saved in checkpoints).
        network: train this module instead of ``config.backbone``'s (a kind registered with
            :func:`~hoisynth.models.registry.register_backbone_kind`, e.g. a scene-conditioned
            DiT; with ``init_from`` it is loaded through its ``load_init_weights(state)`` when
            it has one). Batches with a ``scene`` entry call ``network.bind(scene)``.
    """

    def __init__(
        self,
        config: TrainConfig,
        dataset: Dataset | None = None,
        *,
        collate_fn: Callable[[list[dict[str, Any]]], dict[str, Any]] | None = None,
        out_dir: str | Path | None = None,
        resume: bool | str | Path = False,
        dist_info: DistInfo | None = None,
        process: TrainableProcess | None = None,
        network: nn.Module | None = None,
    ) -> None:
        if out_dir is not None:
            config = config.with_overrides({"out_dir": str(out_dir)})
        self.dist = dist_info or DistInfo()
        self.out_dir = Path(config.out_dir)
        self.ckpt_root = self.out_dir / CHECKPOINT_SUBDIR
        self.device = resolve_device(config.device)
        if self.device.type == "cuda" and self.dist.enabled:
            self.device = torch.device("cuda", self.dist.local_rank)
        self.amp_dtype = resolve_precision(config.precision, self.device)

        self.dataset = dataset if dataset is not None else build_dataset(config.data)
        self.collate = collate_fn or getattr(self.dataset, "collate", None) or collate_dicts
        self.data_info = infer_data_info(self.dataset)
        self.config = self._with_data_dims(config, self.data_info)
        cfg = self.config

        torch.manual_seed(cfg.seed)  # identical initial weights on every rank
        self.net = (build_network(cfg) if network is None else network).to(self.device)
        if cfg.init_from and not resume:
            self._init_weights(cfg.init_from)
        self.process = process if process is not None else build_process(cfg)
        self.alignment: nn.Module | None = None
        acfg = cfg.alignment_config()
        if acfg.enabled:
            if not cfg.data.text_dim:
                raise TrainingConfigError(
                    "alignment.enabled needs text conditions (data text_dim is 0); "
                    "disable it with alignment.enabled=false"
                )
            self.alignment = MotionTextAlignment(cfg.data.feature_dim, cfg.data.text_dim, acfg)
            self.alignment.to(self.device)
        self.loss_module = _LossModule(self.net, self.process, self.alignment, acfg.weight)
        self.params = [p for p in self.loss_module.parameters() if p.requires_grad]
        self.optimizer = torch.optim.AdamW(
            self.params,
            lr=cfg.lr,
            betas=tuple(cfg.adam_betas),
            eps=cfg.adam_eps,
            weight_decay=cfg.weight_decay,
        )
        self.schedule = LRSchedule(
            cfg.lr, cfg.warmup_steps, cfg.max_steps, cfg.lr_decay, cfg.min_lr_ratio
        )
        self.ema = EMA(self.net, cfg.ema_decay, cfg.ema_warmup)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.feature_weights = (
            torch.tensor(cfg.feature_weights, dtype=torch.float32, device=self.device)
            if cfg.feature_weights is not None
            else None
        )
        self.step = 0
        self.window: dict[str, float] = {}
        self.window_count = 0
        self.elapsed = 0.0
        torch.manual_seed(cfg.seed + 1 + self.dist.rank)  # network dropout stream

        if resume:
            self._resume(resume)
        elif list_checkpoints(self.ckpt_root):  # every rank checks, so none is left waiting
            raise TrainingConfigError(
                f"{self.out_dir} already holds checkpoints; pass --resume to continue that run "
                "or choose another --out"
            )
        self.model: nn.Module = self.loss_module
        if self.dist.enabled:
            self.model = nn.parallel.DistributedDataParallel(
                self.loss_module,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
            )
        self.logger: MetricsLogger | None = None

    # ------------------------------------------------------------------ setup helpers
    @staticmethod
    def _with_data_dims(config: TrainConfig, info: dict[str, Any]) -> TrainConfig:
        updates: dict[str, Any] = {}
        for key in ("feature_dim", "text_dim", "object_dim", "extra_dim"):
            have = getattr(config.data, key)
            got = int(info.get(key, 0))
            if have is None:
                updates[f"data.{key}"] = got
            elif int(have) != got:
                raise TrainingConfigError(
                    f"the data set gives {key} {got} but the config expects {have}; prepare data "
                    f"with the config's feature variant or set data.{key}={got}"
                )
        if info.get("normalization") is not None and config.data.normalization is None:
            updates["data.normalization"] = info["normalization"]
        # What the data set is: its hand model and frame rate go with the checkpoint.
        if info.get("hand_model") is not None and config.data.hand_model != info["hand_model"]:
            updates["data.hand_model"] = str(info["hand_model"])
        if info.get("fps") is not None and float(config.data.fps) != float(info["fps"]):
            updates["data.fps"] = float(info["fps"])
        return config.with_overrides(updates) if updates else config

    def checkpoint_config(self) -> dict[str, Any]:
        """The ``config.json`` content of this run's checkpoints."""
        from hoisynth._version import __version__

        pc = getattr(self.process, "config", None)
        return {
            "hoisynth_version": __version__,
            "train_config": self.config.to_dict(),
            "backbone_spec": backbone_spec(self.net),
            "process": {
                "type": self.config.process,
                "config": dataclasses.asdict(pc) if dataclasses.is_dataclass(pc) else None,
            },
            "data_info": {k: v for k, v in self.data_info.items() if k != "normalization"},
        }

    def _init_weights(self, source: str) -> None:
        """Start from the EMA weights of another run or exported stage (``init_from``)."""
        ckpt = resolve_checkpoint(source)
        meta = read_checkpoint_config(ckpt)
        state = load_file(str(ckpt / EMA_FILE)) if (ckpt / EMA_FILE).is_file() else None
        if state is None:
            raise CheckpointError(
                f"init_from={source}: {ckpt} has no {EMA_FILE}; give a run, checkpoint or "
                "exported model stage folder"
            )
        own = getattr(self.net, "load_init_weights", None)
        if callable(own):  # e.g. a scene DiT started from a scene-less one
            own(state, ckpt)
            return
        load_weights(
            self.net,
            state,
            ckpt=ckpt,
            what="init_from weights",
            saved_spec=meta.get("backbone_spec"),
            wanted_spec=backbone_spec(self.net),
        )

    def _resume(self, resume: bool | str | Path) -> None:
        where = self.ckpt_root if resume is True else Path(resume)
        if resume is True and not list_checkpoints(self.ckpt_root):
            raise CheckpointError(
                f"nothing to resume: {self.ckpt_root} holds no checkpoint; drop --resume to start"
            )
        ckpt = load_checkpoint(where, map_location=self.device)
        saved_spec = ckpt.config["backbone_spec"]
        wanted = backbone_spec(self.net)
        load_weights(
            self.net,
            ckpt.model,
            ckpt=ckpt.path,
            what="model weights",
            saved_spec=saved_spec,
            wanted_spec=wanted,
        )
        state = ckpt.trainer_state
        self.ema.load_state_dict(ckpt.ema, int(state.get("ema_updates", ckpt.step)))
        if self.alignment is not None:
            if ckpt.alignment is None:
                raise CheckpointError(
                    f"checkpoint {ckpt.path} has no alignment head but alignment is enabled; "
                    "resume with alignment.enabled=false"
                )
            load_weights(self.alignment, ckpt.alignment, ckpt=ckpt.path, what="alignment weights")
        try:
            self.optimizer.load_state_dict(ckpt.optimizer["optimizer"])  # type: ignore[index]
            if ckpt.optimizer.get("scaler"):  # type: ignore[union-attr]
                self.scaler.load_state_dict(ckpt.optimizer["scaler"])  # type: ignore[index]
        except (KeyError, ValueError, TypeError) as exc:
            raise CheckpointError(
                f"optimizer state in {ckpt.path} does not fit this model ({exc}); "
                "the checkpoint is from another configuration"
            ) from exc
        _set_rng_state(ckpt.rng, state, self.device)
        self.step = int(ckpt.step)
        window = state.get("log_window", {})
        self.window = {k: float(v) for k, v in window.get("sums", {}).items()}
        self.window_count = int(window.get("count", 0))
        self.elapsed = float(state.get("elapsed_s", 0.0))

    # ------------------------------------------------------------------ one step
    def _draws(self, step: int, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, Any]]:
        """Condition-drop mask (B,) and process kwargs for this rank, from the global draw."""
        b = x.shape[0]
        world, rank = self.dist.world_size, self.dist.rank
        bg = b * world
        sl = slice(rank * b, (rank + 1) * b)
        gen = step_generator(self.config.seed, step)
        drop = drop_mask(bg, self.config.cond_drop_prob, gen)[sl].to(self.device)
        shape = (bg, *x.shape[1:])
        proc = self.process
        if isinstance(proc, GaussianDiffusion):
            t = proc.sample_timesteps(bg, gen)[sl].to(self.device)
            noise = torch.randn(shape, generator=gen)[sl].to(self.device)
            return drop, {"t_int": t, "noise": noise}
        if isinstance(proc, FlowMatching):
            tau = proc.sample_time(bg, gen)[sl].to(self.device)
            noise = torch.randn(shape, generator=gen)[sl].to(self.device)
            return drop, {"tau": tau, "noise": noise}
        # Any other process draws its own randomness from a per-(step, rank) generator.
        kwargs: dict[str, Any] = {}
        fn = getattr(proc, "training_step", None) or proc.training_loss
        if _accepts(fn, "generator"):
            kwargs["generator"] = step_generator(self.config.seed, step, 1 + rank)
        return drop, kwargs

    def _prepare(
        self, batch: dict[str, Any], step: int
    ) -> tuple[torch.Tensor, Condition, torch.Tensor | None, dict[str, Any]]:
        x = batch["x"].to(self.device, dtype=torch.float32)
        cond = batch_to_condition(batch, self.device)
        frame_mask = cond.frame_mask
        drop, kwargs = self._draws(step, x)
        if self.config.cond_drop_prob > 0:
            cond = dataclasses.replace(cond, drop=drop if cond.drop is None else drop | cond.drop)
        known = batch.get("known_mask")
        if known is None and self.config.data.known_prefix_frames > 0:
            known = torch.zeros(x.shape[:2], dtype=torch.bool)
            known[:, : self.config.data.known_prefix_frames] = True
        if known is not None:
            kwargs["known_mask"] = known.to(self.device, dtype=torch.bool)
        if self.feature_weights is not None:
            kwargs["feature_weights"] = self.feature_weights
        return x, cond, frame_mask, kwargs

    def compute_gradients(self, batch: dict[str, Any]) -> tuple[float, float, dict[str, float]]:
        """Forward + backward of step ``self.step`` and gradient clipping (no update).

        Returns:
            ``(loss, grad_norm before clipping, logs)``; loss and logs averaged over processes.
        """
        x, cond, frame_mask, kwargs = self._prepare(batch, self.step)
        autocast = (
            torch.autocast(device_type="cuda", dtype=self.amp_dtype)
            if self.amp_dtype is not None
            else contextlib.nullcontext()
        )
        scene = batch.get("scene")
        if scene is not None and hasattr(scene, "to"):
            scene = scene.to(self.device)
        with autocast:
            loss, logs = self.model(x, cond, frame_mask, kwargs, scene)
        value = float(loss.detach())
        if not math.isfinite(value) and not self.scaler.is_enabled():
            raise TrainingConfigError(
                f"the loss is {value} at step {self.step}; lower lr or set grad_clip"
            )
        self.scaler.scale(loss).backward()
        if self.scaler.is_enabled():
            self.scaler.unscale_(self.optimizer)
        grad_norm = clip_gradients(self.params, self.config.grad_clip)
        if self.dist.enabled:
            keys = sorted(logs)
            vec = torch.tensor(
                [value, *(logs[k] for k in keys)],
                dtype=torch.float64,
                device=self.device if self.dist.backend == "nccl" else "cpu",
            )
            vec = mean_across_ranks(vec, self.dist).tolist()
            value, logs = vec[0], dict(zip(keys, vec[1:], strict=True))
        return value, grad_norm, logs

    def train_step(self, batch: dict[str, Any]) -> tuple[float, dict[str, float]]:
        """One full update; returns the step's loss and logs (with ``lr`` and ``grad_norm``)."""
        loss, grad_norm, logs = self.compute_gradients(batch)
        lr = self.schedule(self.step)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        self.ema.update(self.net)
        self.step += 1
        return loss, {**logs, "lr": lr, "grad_norm": grad_norm}

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> Path | None:
        """Write a checkpoint of the current step (main process only; others wait)."""
        path = None
        if self.dist.is_main:
            tensors, rng_json = _rng_state(self.device)
            payload = CheckpointPayload(
                step=self.step,
                model=self.net.state_dict(),
                ema=self.ema.state_dict(),
                optimizer={
                    "optimizer": self.optimizer.state_dict(),
                    "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else {},
                },
                config=self.checkpoint_config(),
                trainer_state={
                    "ema_updates": self.ema.num_updates,
                    "world_size": self.dist.world_size,
                    "global_batch": self.config.batch_size,
                    "seed": self.config.seed,
                    "elapsed_s": self.elapsed,
                    "log_window": {"sums": self.window, "count": self.window_count},
                    **rng_json,
                },
                rng=tensors,
                alignment=self.alignment.state_dict() if self.alignment is not None else None,
            )
            path = save_checkpoint(self.ckpt_root, payload, self.config.keep_last)
            if self.logger is not None:
                self.logger.plot()
        barrier(self.dist)
        return path

    # ------------------------------------------------------------------ loop
    def _loader(self, stop: int) -> DataLoader:
        sampler = SeededBatchSampler(
            len(self.dataset),  # type: ignore[arg-type]
            self.config.batch_size,
            self.config.seed,
            start_step=self.step,
            stop_step=stop,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
            with_epoch=bool(getattr(self.dataset, "epoch_indexed", False)),
        )
        return DataLoader(
            self.dataset,
            batch_sampler=sampler,
            collate_fn=self.collate,
            num_workers=self.config.num_workers,
            pin_memory=self.device.type == "cuda",
            # Own generator: creating the iterator must not consume the global RNG (which drives
            # network dropout and was restored from the checkpoint).
            generator=torch.Generator().manual_seed(self.config.seed),
        )

    def _log(self, logs: dict[str, float], it_per_s: float) -> None:
        for k, v in logs.items():
            self.window[k] = self.window.get(k, 0.0) + float(v)
        self.window_count += 1
        if self.step % self.config.log_every == 0 and self.window_count:
            row = {k: v / self.window_count for k, v in self.window.items()}
            row["it_per_s"] = it_per_s
            if self.logger is not None:
                self.logger.log(self.step, row)
            self.window, self.window_count = {}, 0

    def fit(self, stop_at: int | None = None, *, save_final: bool = True) -> TrainResult:
        """Train from ``self.step`` to ``min(stop_at, max_steps)``.

        Args:
            stop_at: stop early at this step (the schedule still ends at ``max_steps``).
            save_final: write a checkpoint at the last step (a killed run would not).
        """
        cfg = self.config
        stop = min(cfg.max_steps, stop_at if stop_at is not None else cfg.max_steps)
        start = self.step
        result = TrainResult(self.out_dir, start, start, config=cfg)
        if self.dist.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            cfg.save(self.out_dir / "config.json")
            self.logger = MetricsLogger(
                self.out_dir, resume_step=start if start else None, tensorboard=cfg.tensorboard
            )
        self.loss_module.train()
        bar = None
        if self.dist.is_main and cfg.progress and stop > start:
            from tqdm.auto import tqdm

            bar = tqdm(
                total=cfg.max_steps,
                initial=start,
                desc=cfg.name,
                unit="step",
                dynamic_ncols=True,
                leave=True,
            )
        last_ckpt: Path | None = None
        t0 = time.perf_counter()
        try:
            for batch in self._loader(stop):
                tick = time.perf_counter()
                loss, logs = self.train_step(batch)
                dt = time.perf_counter() - tick
                self.elapsed += dt
                result.losses.append(loss)
                self._log(logs, 1.0 / max(dt, 1e-9))
                if bar is not None:
                    bar.update(1)
                    if self.step % max(1, min(cfg.log_every, 10)) == 0 or self.step == stop:
                        bar.set_postfix(loss=f"{loss:.4f}", lr=f"{logs['lr']:.2e}")
                if self.step % cfg.ckpt_every == 0:
                    last_ckpt = self.save() or last_ckpt
            if save_final and (last_ckpt is None or self.step % cfg.ckpt_every != 0):
                last_ckpt = self.save() or last_ckpt
        finally:
            if bar is not None:
                bar.close()
            if self.logger is not None:
                self.logger.plot()
                self.logger.close()
        result.step = self.step
        result.checkpoint = last_ckpt
        if self.dist.is_main and cfg.progress and stop > start:
            rate = (self.step - start) / max(time.perf_counter() - t0, 1e-9)
            print(
                f"trained {cfg.name}: step {self.step}/{cfg.max_steps}, "
                f"{rate:.1f} it/s, out {self.out_dir}"
            )
        return result


# ---------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate_loss(
    net: nn.Module,
    process: TrainableProcess,
    batch: dict[str, Any],
    seed: int = 0,
    repeats: int = 4,
) -> float:
    """Mean training loss of ``net`` on ``batch`` with fixed-seed times/noise (no dropout).

    Comparable across networks (same draws for the same ``seed``): use it to check that
    training lowered the loss.
    """
    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    x = batch["x"].to(device, dtype=torch.float32)
    cond = batch_to_condition(batch, device)
    total = 0.0
    for r in range(repeats):
        gen = step_generator(seed, r, 99)
        kwargs: dict[str, Any] = {}
        if isinstance(process, GaussianDiffusion):
            kwargs = {
                "t_int": process.sample_timesteps(x.shape[0], gen).to(device),
                "noise": torch.randn(x.shape, generator=gen).to(device),
            }
        elif isinstance(process, FlowMatching):
            kwargs = {
                "tau": process.sample_time(x.shape[0], gen).to(device),
                "noise": torch.randn(x.shape, generator=gen).to(device),
            }
        loss, _ = process.training_loss(net, x, cond, cond.frame_mask, **kwargs)
        total += float(loss)
    net.train(was_training)
    return total / repeats


# ---------------------------------------------------------------------- entry points
def train(
    config: TrainConfig,
    dataset: Dataset | None = None,
    *,
    resume: bool | str | Path = False,
    out_dir: str | Path | None = None,
    collate_fn: Callable[[list[dict[str, Any]]], dict[str, Any]] | None = None,
    stop_at: int | None = None,
    save_final: bool = True,
    network: torch.nn.Module | None = None,
) -> TrainResult:
    """Train ``config`` in this process or, under ``torchrun``, data-parallel.

    Detects ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK``; joins (and afterwards leaves) the process
    group with NCCL on CUDA or gloo on CPU; only rank 0 writes checkpoints and logs.

    Args:
        config: the run's settings.
        dataset: training set (default: ``config.data`` via the data-source registry).
        resume: False, True (latest checkpoint of the run folder) or a checkpoint path.
        out_dir: run folder (overrides ``config.out_dir``).
        collate_fn: batch builder.
        stop_at: stop at this step (for a time-boxed run; resume continues it).
        save_final: write a checkpoint at the end.
        network: train this module instead of ``config.backbone``'s (see :class:`Trainer`).

    Returns:
        :class:`TrainResult`.
    """
    device = resolve_device(config.device)
    if config.num_threads > 0:
        torch.set_num_threads(int(config.num_threads))
    created = not torch.distributed.is_initialized()
    info = init_distributed(device.type)
    try:
        trainer = Trainer(
            config,
            dataset,
            collate_fn=collate_fn,
            out_dir=out_dir,
            resume=resume,
            dist_info=info,
            network=network,
        )
        return trainer.fit(stop_at, save_final=save_final)
    finally:
        if info.enabled and created:
            cleanup_distributed()


def resolve_train_config(
    config_file: str | Path | None = None,
    preset: str | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    resume: bool | str | Path = False,
    out: str | Path | None = None,
) -> TrainConfig:
    """The config of ``hoisynth train``: file or preset, else (when resuming) the checkpoint's
    saved config; then ``key=value`` overrides and ``--out``."""
    if config_file is not None and preset is not None:
        raise TrainingConfigError("give either --config FILE or --preset NAME, not both")
    if config_file is not None:
        cfg = TrainConfig.load(config_file)
    elif preset is not None:
        cfg = TrainConfig.from_preset(preset)
    elif resume:
        from hoisynth.training.checkpoint import read_checkpoint_config

        where = Path(resume) if not isinstance(resume, bool) else Path(out or "")
        if resume is True and out is None:
            raise TrainingConfigError("--resume without --config/--preset needs --out DIR")
        meta = read_checkpoint_config(resolve_checkpoint(where))
        cfg = TrainConfig.from_dict(meta["train_config"])
    else:
        raise TrainingConfigError("give --config FILE or --preset NAME (or --resume with --out)")
    if overrides:
        cfg = cfg.with_overrides(list(overrides))
    if out is not None:
        cfg = cfg.with_overrides({"out_dir": str(out)})
    return cfg


def train_command(
    config_file: str | Path | None = None,
    preset: str | None = None,
    resume: bool = False,
    out: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    stop_at: int | None = None,
) -> TrainResult:
    """What ``hoisynth train --config FILE | --preset NAME [--resume] [--out DIR] [--stop-at N]
    [k=v ...]`` runs (also under ``torchrun``)."""
    cfg = resolve_train_config(config_file, preset, overrides, resume, out)
    return train(cfg, resume=resume, stop_at=stop_at)
