"""Training checkpoints: atomic directories of safetensors + JSON, and loading with clear errors.

Layout of a run's ``checkpoints/`` folder::

    checkpoints/
      latest                   # one line: name of the newest complete checkpoint
      step_000100/
        model.safetensors      # network weights
        ema.safetensors        # EMA weights (what sampling uses)
        optimizer.pt           # AdamW (+ GradScaler) state: plain tensors/dicts, weights_only
        rng.safetensors        # torch CPU / CUDA RNG states as uint8 tensors
        config.json            # format version, TrainConfig, backbone spec, process, data info
        trainer_state.json     # step, EMA update count, log window, numpy / python RNG states
        alignment.safetensors  # only with the alignment loss (training-only head)

A checkpoint is written into ``checkpoints/ckpt.tmp-XXXX`` and renamed to ``step_NNNNNN`` with
``os.replace`` only when every file is on disk, then ``latest`` is replaced atomically. A crash at
any point leaves the previous checkpoint (and ``latest``) intact; stale ``ckpt.tmp-*`` folders
are ignored and removed by the next save. Nothing is unpickled: weights come from safetensors and
``optimizer.pt`` is read with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from hoisynth._io import atomic_write_text, read_json
from hoisynth.errors import CheckpointError, HoisynthError

if TYPE_CHECKING:
    from hoisynth.generative import FlowMatching, GaussianDiffusion
    from hoisynth.training.config import TrainConfig

FORMAT_VERSION = 1
MODEL_FILE = "model.safetensors"
EMA_FILE = "ema.safetensors"
OPTIMIZER_FILE = "optimizer.pt"
RNG_FILE = "rng.safetensors"
CONFIG_FILE = "config.json"
STATE_FILE = "trainer_state.json"
ALIGNMENT_FILE = "alignment.safetensors"
LATEST_FILE = "latest"
RESUME_FILES = (MODEL_FILE, EMA_FILE, OPTIMIZER_FILE, RNG_FILE, CONFIG_FILE, STATE_FILE)
_STEP_RE = re.compile(r"^step_(\d+)$")
_TMP_PREFIX = "ckpt.tmp-"


def step_dir_name(step: int) -> str:
    return f"step_{int(step):06d}"


@dataclass
class CheckpointPayload:
    """Everything one checkpoint holds.

    Attributes:
        step: optimizer updates done.
        model, ema: state dicts (name -> tensor).
        optimizer: ``{"optimizer": optimizer.state_dict(), "scaler": ...}`` (plain containers).
        config: the ``config.json`` content (``format_version`` is added on save).
        trainer_state: JSON-able dict (``step`` and ``format_version`` are added on save).
        rng: name -> uint8 tensor RNG states.
        alignment: state dict of the alignment head, or None.
    """

    step: int
    model: dict[str, torch.Tensor]
    ema: dict[str, torch.Tensor]
    optimizer: dict[str, Any]
    config: dict[str, Any]
    trainer_state: dict[str, Any]
    rng: dict[str, torch.Tensor]
    alignment: dict[str, torch.Tensor] | None = None


def _fsync_file(path: Path) -> None:
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):  # not supported everywhere (e.g. some network FS)
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _save_tensors(tensors: dict[str, torch.Tensor], path: Path) -> None:
    # clone(): safetensors refuses tensors that share storage (tied or viewed weights).
    plain = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    save_file(plain, str(path), metadata={"format": "pt", "hoisynth_format": str(FORMAT_VERSION)})


def _write_json(data: dict[str, Any], path: Path) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def list_checkpoints(root: str | Path) -> list[tuple[int, Path]]:
    """Complete ``step_*`` folders under ``root`` as ``(step, path)``, oldest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = []
    for child in root.iterdir():
        m = _STEP_RE.match(child.name)
        if m and child.is_dir():
            found.append((int(m.group(1)), child))
    return sorted(found)


def prune_checkpoints(root: str | Path, keep_last: int) -> None:
    """Delete all but the newest ``keep_last`` checkpoints (never the one ``latest`` names)."""
    root = Path(root)
    keep_name = None
    latest = root / LATEST_FILE
    if latest.is_file():
        keep_name = latest.read_text().strip()
    ckpts = list_checkpoints(root)
    for _, path in ckpts[: max(0, len(ckpts) - keep_last)]:
        if path.name != keep_name:
            shutil.rmtree(path, ignore_errors=True)


def save_checkpoint(root: str | Path, payload: CheckpointPayload, keep_last: int = 3) -> Path:
    """Write ``payload`` as ``root/step_NNNNNN`` atomically and point ``root/latest`` at it.

    Returns:
        The checkpoint folder.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(_TMP_PREFIX + "*"):  # left by a crashed save
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=root))
    final = root / step_dir_name(payload.step)
    try:
        _save_tensors(payload.model, tmp / MODEL_FILE)
        _save_tensors(payload.ema, tmp / EMA_FILE)
        if payload.alignment is not None:
            _save_tensors(payload.alignment, tmp / ALIGNMENT_FILE)
        torch.save(payload.optimizer, tmp / OPTIMIZER_FILE)
        _save_tensors(payload.rng, tmp / RNG_FILE)
        _write_json({"format_version": FORMAT_VERSION, **payload.config}, tmp / CONFIG_FILE)
        state = {
            "format_version": FORMAT_VERSION,
            "step": int(payload.step),
            **payload.trainer_state,
        }
        _write_json(state, tmp / STATE_FILE)
        for f in tmp.iterdir():
            _fsync_file(f)
        _fsync_dir(tmp)
        if final.exists():  # re-saving a step: move the old one aside first
            old = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=root))
            os.replace(final, old / final.name)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_text(root / LATEST_FILE, final.name + "\n")
    prune_checkpoints(root, keep_last)
    return final


# ---------------------------------------------------------------------- loading
def _hint() -> str:
    return "pass a run folder written by `hoisynth train --out DIR` or one of its step_* folders"


def resolve_checkpoint(path: str | Path) -> Path:
    """The checkpoint folder meant by ``path`` (a step folder, a ``checkpoints/`` folder with
    ``latest``, or a run folder containing ``checkpoints/``)."""
    p = Path(path)
    if not p.exists():
        raise CheckpointError(f"checkpoint directory {p} does not exist; {_hint()}")
    if not p.is_dir():
        raise CheckpointError(f"checkpoint path {p} is a file, not a directory; {_hint()}")
    if (p / LATEST_FILE).is_file():
        name = (p / LATEST_FILE).read_text().strip()
        target = p / name
        if not _STEP_RE.match(name) or not target.is_dir():
            raise CheckpointError(
                f"{p / LATEST_FILE} names {name!r}, which is not a checkpoint folder there; "
                "delete the latest file to fall back to the newest step_* folder"
            )
        return target
    if (p / "checkpoints").is_dir():
        return resolve_checkpoint(p / "checkpoints")
    ckpts = list_checkpoints(p)
    if ckpts:
        return ckpts[-1][1]
    if any((p / name).exists() for name in (*RESUME_FILES, ALIGNMENT_FILE)):
        return p  # a (possibly incomplete) checkpoint folder: missing files are reported later
    raise CheckpointError(f"{p} contains no checkpoint (no step_* folder, no latest); {_hint()}")


def _require(ckpt: Path, name: str) -> Path:
    f = ckpt / name
    if not f.is_file():
        raise CheckpointError(
            f"checkpoint {ckpt} is missing {name}; it is incomplete or not a hoisynth checkpoint, "
            "use another step_* folder"
        )
    return f


def _read_json(ckpt: Path, name: str) -> dict[str, Any]:
    f = _require(ckpt, name)
    data = read_json(f, CheckpointError, "use another checkpoint")
    if not isinstance(data, dict):
        raise CheckpointError(f"{f} is corrupt (not a JSON object); use another checkpoint")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {ckpt} has format version {version!r} but this hoisynth reads version "
            f"{FORMAT_VERSION}; use a matching hoisynth release or retrain"
        )
    return data


def read_checkpoint_config(path: str | Path) -> dict[str, Any]:
    """The ``config.json`` of a checkpoint (format version checked)."""
    ckpt = resolve_checkpoint(path)
    data = _read_json(ckpt, CONFIG_FILE)
    for key in ("train_config", "backbone_spec", "process"):
        if key not in data:
            raise CheckpointError(f"{ckpt / CONFIG_FILE} lacks {key!r}; the checkpoint is corrupt")
    return data


def _load_tensors(
    ckpt: Path, name: str, device: str | torch.device = "cpu"
) -> dict[str, torch.Tensor]:
    f = _require(ckpt, name)
    try:
        return load_file(str(f), device=str(device))
    except Exception as exc:  # safetensors raises its own error types for bad headers / sizes
        first_line = str(exc).splitlines()[0] if str(exc) else ""
        raise CheckpointError(
            f"{f} is corrupt ({type(exc).__name__}: {first_line}); use another checkpoint"
        ) from exc


@dataclass
class LoadedCheckpoint:
    """What :func:`load_checkpoint` read (tensors on ``map_location``)."""

    path: Path
    step: int
    config: dict[str, Any]
    model: dict[str, torch.Tensor]
    ema: dict[str, torch.Tensor]
    optimizer: dict[str, Any] | None
    trainer_state: dict[str, Any]
    rng: dict[str, torch.Tensor]
    alignment: dict[str, torch.Tensor] | None


def load_checkpoint(
    path: str | Path, *, with_optimizer: bool = True, map_location: str | torch.device = "cpu"
) -> LoadedCheckpoint:
    """Read every file of a checkpoint (for ``--resume``)."""
    ckpt = resolve_checkpoint(path)
    for name in RESUME_FILES:
        _require(ckpt, name)
    config = read_checkpoint_config(ckpt)
    state = _read_json(ckpt, STATE_FILE)
    optimizer = None
    if with_optimizer:
        f = _require(ckpt, OPTIMIZER_FILE)
        try:
            optimizer = torch.load(f, map_location=map_location, weights_only=True)
        except Exception as exc:  # unpickling / zip errors
            raise CheckpointError(
                f"{f} is corrupt or not a plain state dict ({type(exc).__name__}); "
                "use another checkpoint"
            ) from exc
    alignment = None
    if (ckpt / ALIGNMENT_FILE).exists():
        alignment = _load_tensors(ckpt, ALIGNMENT_FILE, map_location)
    return LoadedCheckpoint(
        path=ckpt,
        step=int(state.get("step", -1)),
        config=config,
        model=_load_tensors(ckpt, MODEL_FILE, map_location),
        ema=_load_tensors(ckpt, EMA_FILE, map_location),
        optimizer=optimizer,
        trainer_state=state,
        rng=_load_tensors(ckpt, RNG_FILE),
        alignment=alignment,
    )


def _spec_differences(saved: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    if saved.get("kind") != wanted.get("kind"):
        return [
            f"backbone kind {saved.get('kind')} but the requested model is {wanted.get('kind')}"
        ]
    a, b = saved.get("config", {}), wanted.get("config", {})
    return [
        f"{k} {a.get(k)} but the requested model has {k} {b.get(k)}"
        for k in sorted(set(a) | set(b))
        if a.get(k) != b.get(k)
    ]


def load_weights(
    module: nn.Module,
    state: dict[str, torch.Tensor],
    *,
    ckpt: Path,
    what: str = "weights",
    saved_spec: dict[str, Any] | None = None,
    wanted_spec: dict[str, Any] | None = None,
) -> None:
    """``module.load_state_dict(state)`` with a one-line :class:`CheckpointError` on mismatch.

    When the specs are given and differ, the message names the differing setting, e.g.
    ``checkpoint ... was trained with feature_dim 117 but the requested model has feature_dim
    108``.
    """
    current = module.state_dict()
    missing = sorted(set(current) - set(state))
    unexpected = sorted(set(state) - set(current))
    wrong = [k for k in current if k in state and tuple(current[k].shape) != tuple(state[k].shape)]
    if not (missing or unexpected or wrong):
        module.load_state_dict(state)
        return
    diffs = _spec_differences(saved_spec, wanted_spec) if saved_spec and wanted_spec else []
    if diffs:
        raise CheckpointError(
            f"checkpoint {ckpt} was trained with {diffs[0]}"
            + (f" (and {len(diffs) - 1} more differences)" if len(diffs) > 1 else "")
            + "; drop the override or use a checkpoint trained for it"
        )
    if wrong:
        k = wrong[0]
        detail = (
            f"parameter {k!r} has shape {tuple(state[k].shape)} in the checkpoint but "
            f"{tuple(current[k].shape)} in the model"
        )
    elif missing:
        detail = f"it lacks {len(missing)} parameter(s) such as {missing[0]!r}"
    else:
        detail = f"it has {len(unexpected)} unknown parameter(s) such as {unexpected[0]!r}"
    raise CheckpointError(
        f"{what} in {ckpt} do not fit the model described by its config: {detail}; "
        "the checkpoint is corrupt or from another model"
    )


def load_for_inference(
    ckpt_dir: str | Path,
    overrides: dict[str, Any] | None = None,
    device: str | torch.device = "cpu",
) -> tuple[torch.nn.Module, GaussianDiffusion | FlowMatching, TrainConfig]:
    """Network with EMA weights, generative process and config of a checkpoint, for sampling.

    The checkpoint's saved config is used; ``overrides`` (dotted or nested ``TrainConfig`` keys,
    e.g. ``{"process_settings.eps_guard": 0.05}``) win over it. Overrides that change the
    architecture (``backbone``, ``backbone_overrides.*``, ``data.feature_dim`` ...) are applied
    too, and then fail with a one-line :class:`CheckpointError` naming the mismatch.

    Args:
        ckpt_dir: a run folder, its ``checkpoints/`` folder or a ``step_*`` folder.
        overrides: settings that replace the saved ones.
        device: where to put the network.

    Returns:
        ``(net, process, config)``: the backbone in eval mode with EMA weights, the
        process, and the effective :class:`~hoisynth.training.config.TrainConfig` (its
        ``data`` holds dims, feature variant and normalisation statistics).
    """
    from hoisynth.models.registry import backbone_spec, build_backbone, build_backbone_from_spec
    from hoisynth.training.config import TrainConfig, build_process, data_dims

    ckpt = resolve_checkpoint(ckpt_dir)
    meta = read_checkpoint_config(ckpt)
    try:
        saved_cfg = TrainConfig.from_dict(meta["train_config"])
        cfg = saved_cfg.with_overrides(dict(overrides)) if overrides else saved_cfg
    except HoisynthError as exc:
        raise CheckpointError(f"cannot use the config of {ckpt}: {exc}") from exc
    saved_spec = meta["backbone_spec"]
    if cfg.backbone == saved_cfg.backbone:
        wanted_spec = copy.deepcopy(saved_spec)
        wanted_spec["config"].update(
            {k: v for k, v in cfg.data.__dict__.items() if k in _DIM_KEYS and v is not None}
        )
        wanted_spec["config"].update(cfg.backbone_overrides)
    else:
        with torch.device("meta"):
            wanted_spec = backbone_spec(
                build_backbone(cfg.backbone, **data_dims(cfg), **cfg.backbone_overrides)
            )
    try:
        net = build_backbone_from_spec(wanted_spec)
    except (HoisynthError, TypeError) as exc:
        raise CheckpointError(f"cannot build the network of {ckpt}: {exc}") from exc
    ema = _load_tensors(ckpt, EMA_FILE)
    load_weights(
        net, ema, ckpt=ckpt, what="EMA weights", saved_spec=saved_spec, wanted_spec=wanted_spec
    )
    net.to(device).eval()
    return net, build_process(cfg), cfg


_DIM_KEYS = ("feature_dim", "text_dim", "object_dim", "extra_dim")
