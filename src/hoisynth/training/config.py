"""Typed training configuration, presets, JSON load/save and ``key=value`` overrides.

A :class:`TrainConfig` fixes everything a run needs: backbone (a name from
:func:`hoisynth.models.registry.list_backbones` plus field overrides), generative process
(``"diffusion"`` with :class:`~hoisynth.generative.DiffusionConfig` settings or ``"flow"`` with
:class:`~hoisynth.generative.FlowConfig` settings), optional motion-text alignment loss, data
(:class:`DataConfig`) and optimisation. Presets (:data:`PRESETS`, :meth:`TrainConfig.from_preset`):

==========================  ============================  ===========  =====================
preset                      backbone                      process      data
==========================  ============================  ===========  =====================
``diffh2o-grasp``           ``unet1d-diffh2o-grasp``      eps, T=400   grasp, offsets (192)
``diffh2o-interaction``     ``unet1d-diffh2o-interaction``  x0, T=400  full, offsets (201)
``flowhoi-grasp``           ``dit-flowhoi-256``           flow x-pred  grasp, scalar (108)
``flowhoi-manipulation``    ``dit-flowhoi-512``           flow x-pred  full, scalar (117)
``single-stage``            ``transformer-mdm``           x0, T=400    full, scalar (117)
==========================  ============================  ===========  =====================

Paper numbers: DiffH2O Tab. 6 (batch 32, AdamW lr 1e-4 wd 1e-2, cosine betas, T = 400, eps for
grasping / x0 for interaction, fixed-small variance, EMA 0.9999); FlowHOI supp. Sec. A (AdamW lr
1e-4 wd 0.01 with linear annealing, 500K grasping / 200K manipulation steps, batch 64 (Sec. V-B),
logit-normal times, x-prediction, condition drop 0.1, N = 200 frames with N_g = 50 grasp frames,
alignment loss weight 0.1). Not given by the papers, our choices: DiffH2O's step count (300K) and
lr decay (cosine to 10 %), warm-up (1000 steps), gradient clipping (1.0), the DiffH2O stage
lengths (50 grasp / 150 interaction frames, FlowHOI's split) and the single-stage baseline
(MDM-style transformer, x0, T = 400 like DiffH2O so it differs only in staging and backbone).
Each preset has a ``-cpu`` variant with a tiny backbone, short sequences and a few hundred steps.
``default`` names the shipped model's two stages (``default-grasp`` and ``default-full``, see
:data:`TWO_STAGE_PRESETS`).

Overrides are ``key=value`` strings with dotted keys (``lr=3e-4``, ``data.path=data/synth``,
``process_settings.prediction=v``); values are parsed as JSON when possible.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hoisynth._io import atomic_write_text, read_json
from hoisynth.errors import GenerativeConfigError, HoisynthError, TrainingConfigError

if TYPE_CHECKING:  # imported where used: a config is read before torch is needed
    import torch

    from hoisynth.data.features import FeatureConfig
    from hoisynth.generative import (
        AlignmentConfig,
        DiffusionConfig,
        FlowConfig,
        FlowMatching,
        GaussianDiffusion,
    )

PROCESSES = ("diffusion", "flow")
PRECISIONS = ("auto", "fp32", "bf16", "fp16")
DEVICES = ("auto", "cpu", "cuda")
STAGES = ("grasp", "full")


@dataclass
class DataConfig:
    """Where the training motions come from and which feature variant they use.

    Attributes:
        source: data-source name (``"folder"``: a prepared HOI folder, provided by
            :mod:`hoisynth.data`; ``"toy"``: :class:`~hoisynth.training.toy.ToyMotionDataset`).
        path: folder of the prepared data set (``"folder"`` source).
        split: which split to train on.
        stage: ``"grasp"`` (hands only, object static) or ``"full"`` (object + hands).
        num_frames: T of a training window.
        known_prefix_frames: first frames given as clean context and left out of the loss
            (FlowHOI eq. 25: the grasp prefix of the manipulation model; flow only).
        distance_mode, num_pca_comps: feature variant (see :mod:`hoisynth.data.features`).
        text_encoder, text_level: text embeddings used as condition.
        hand_model: hand model of the features (``"openhand"``, ``"mano"``); None = the data
            set's (filled in the saved config). MANO files come from ``options.mano_dir`` or
            ``$HOISYNTH_MANO_DIR``.
        fps: frame rate of the data (the data set's is filled in the saved config).
        feature_dim, text_dim, object_dim, extra_dim: data dims; None = take them from the data
            set (they are always filled in the saved config).
        normalization: per-feature statistics reported by the data set (saved for sampling).
        options: extra keyword arguments of the data source.
    """

    source: str = "folder"
    path: str | None = None
    split: str = "train"
    stage: str = "full"
    num_frames: int = 200
    known_prefix_frames: int = 0
    distance_mode: str = "scalar"
    num_pca_comps: int = 24
    text_encoder: str = "minilm"
    text_level: str = "detailed"
    hand_model: str | None = None
    fps: float = 20.0
    feature_dim: int | None = None
    text_dim: int | None = None
    object_dim: int | None = None
    extra_dim: int | None = None
    normalization: dict[str, Any] | None = None
    options: dict[str, Any] = field(default_factory=dict)

    def feature_config(self) -> FeatureConfig:
        """The :class:`~hoisynth.data.features.FeatureConfig` of this variant."""
        from hoisynth.data.features import FeatureConfig

        return FeatureConfig(
            distance_mode=self.distance_mode,  # type: ignore[arg-type]
            num_pca_comps=self.num_pca_comps,
            include_object=self.stage == "full",
        )


@dataclass
class TrainConfig:
    """Everything a training run needs (saved in every checkpoint's ``config.json``).

    Attributes:
        name: run / preset name.
        seed: seeds weights, data order and all training noise.
        backbone: backbone preset name; ``backbone_overrides``: its config fields.
        process: ``"diffusion"`` or ``"flow"``; ``process_settings``: fields of
            ``DiffusionConfig`` / ``FlowConfig``.
        alignment: fields of ``AlignmentConfig`` (``enabled`` False = no alignment loss).
        data: :class:`DataConfig`.
        batch_size: global batch (summed over data-parallel processes).
        max_steps: optimizer updates; the lr schedule ends there.
        lr, weight_decay, adam_betas, adam_eps: AdamW.
        warmup_steps, lr_decay, min_lr_ratio: see :mod:`.schedule`.
        grad_clip: max global gradient norm (None or 0 = no clipping).
        ema_decay, ema_warmup: see :mod:`.ema`.
        cond_drop_prob: classifier-free-guidance condition dropout p.
        feature_weights: (D,) per-feature loss weights or None.
        init_from: a checkpoint, run folder or exported model stage folder whose EMA weights
            start the network (and its EMA) instead of random weights: fine-tuning on new
            data. Optimizer, schedule and step start afresh; ignored when resuming (the run's
            own checkpoint holds the weights then). The architecture must match.
        precision: ``"auto"`` (bf16 on CUDA if supported, else fp32), ``"fp32"``, ``"bf16"``,
            ``"fp16"``; mixed precision is used on GPU only.
        device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
        num_threads: CPU threads of torch (0: torch's default). Use 1 when several jobs share
            the cores: two-thread ops wait on a busy core and run ~20x slower.
        log_every: steps between CSV rows (mean over the window).
        ckpt_every: steps between checkpoints (a final one is always written).
        keep_last: checkpoints kept.
        num_workers: DataLoader workers.
        out_dir: run folder (metrics, plots, ``checkpoints/``).
        tensorboard: also log to TensorBoard when it is installed.
        progress: show a progress bar.
    """

    name: str = "custom"
    seed: int = 0
    backbone: str = "dit-tiny"
    backbone_overrides: dict[str, Any] = field(default_factory=dict)
    process: str = "flow"
    process_settings: dict[str, Any] = field(default_factory=dict)
    alignment: dict[str, Any] = field(default_factory=lambda: {"enabled": False})
    data: DataConfig = field(default_factory=DataConfig)
    batch_size: int = 32
    max_steps: int = 1000
    lr: float = 1e-4
    weight_decay: float = 0.01
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    warmup_steps: int = 1000
    lr_decay: str = "cosine"
    min_lr_ratio: float = 0.0
    grad_clip: float | None = 1.0
    ema_decay: float = 0.9999
    ema_warmup: bool = False
    cond_drop_prob: float = 0.1
    feature_weights: list[float] | None = None
    init_from: str | None = None
    precision: str = "auto"
    device: str = "auto"
    num_threads: int = 0
    log_every: int = 50
    ckpt_every: int = 5000
    keep_last: int = 3
    num_workers: int = 0
    out_dir: str = "runs/default"
    tensorboard: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.data, dict):
            self.data = _from_dict(DataConfig, self.data, "data.")
        self.adam_betas = tuple(float(b) for b in self.adam_betas)  # type: ignore[assignment]
        self.validate()

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise :class:`TrainingConfigError` for inconsistent settings."""

        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise TrainingConfigError(msg)

        need(self.process in PROCESSES, f"process must be one of {PROCESSES}, got {self.process!r}")
        need(self.precision in PRECISIONS, f"precision must be one of {PRECISIONS}")
        need(self.device in DEVICES, f"device must be one of {DEVICES}, got {self.device!r}")
        need(self.data.stage in STAGES, f"data.stage must be one of {STAGES}")
        need(self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}")
        need(self.max_steps >= 1, f"max_steps must be >= 1, got {self.max_steps}")
        need(self.lr > 0, f"lr must be > 0, got {self.lr}")
        need(self.log_every >= 1 and self.ckpt_every >= 1, "log_every and ckpt_every must be >= 1")
        need(self.keep_last >= 1, f"keep_last must be >= 1, got {self.keep_last}")
        need(0.0 <= self.cond_drop_prob <= 1.0, "cond_drop_prob must be in [0, 1]")
        need(0.0 <= self.ema_decay < 1.0, f"ema_decay must be in [0, 1), got {self.ema_decay}")
        need(len(self.adam_betas) == 2, "adam_betas must be two numbers")
        need(
            self.data.known_prefix_frames == 0 or self.process == "flow",
            "data.known_prefix_frames needs process=flow (diffusion has no masked-context loss)",
        )
        need(
            0 <= self.data.known_prefix_frames < self.data.num_frames,
            "data.known_prefix_frames must be in [0, num_frames)",
        )
        try:  # fail early on bad process / alignment settings
            self.process_config()
            self.alignment_config()
        except TypeError as exc:
            raise TrainingConfigError(f"invalid process or alignment setting: {exc}") from exc

    def process_config(self) -> DiffusionConfig | FlowConfig:
        """The process's config dataclass built from ``process_settings``."""
        from hoisynth.generative import DiffusionConfig, FlowConfig

        cls = DiffusionConfig if self.process == "diffusion" else FlowConfig
        _check_keys(cls, self.process_settings, "process_settings.")
        return cls(**self.process_settings)

    def alignment_config(self) -> AlignmentConfig:
        from hoisynth.generative import AlignmentConfig

        _check_keys(AlignmentConfig, self.alignment, "alignment.")
        return AlignmentConfig(**self.alignment)

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-able nested dict (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`TrainingConfigError`."""
        if not isinstance(data, dict):
            raise TrainingConfigError(f"a training config must be a JSON object, got {type(data)}")
        return _from_dict(cls, data, "")

    def save(self, path: str | Path) -> None:
        """Write the config as JSON (atomically)."""
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """Read a JSON file written by :meth:`save` (or by hand)."""
        p = Path(path)
        if not p.is_file():
            raise TrainingConfigError(f"config file {p} does not exist; pass an existing JSON file")
        return cls.from_dict(read_json(p, TrainingConfigError, "fix the config file"))

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> TrainConfig:
        """A preset (see :data:`PRESETS`) with keyword overrides (dotted keys via ``**{...}``)."""
        if name not in PRESETS:
            raise TrainingConfigError(
                f"unknown preset {name!r}; choose one of: {', '.join(list_presets())}"
            )
        base = copy.deepcopy(PRESETS[name])
        return cls.from_dict(_merge(base, overrides))

    def with_overrides(
        self, overrides: dict[str, Any] | list[str] | tuple[str, ...]
    ) -> TrainConfig:
        """A new config with overrides applied.

        Args:
            overrides: ``{"lr": 3e-4, "data.path": "x"}`` (dotted or nested keys) or CLI-style
                ``["lr=3e-4", "data.path=x"]``.
        """
        if isinstance(overrides, list | tuple):
            overrides = parse_overrides(overrides)
        return TrainConfig.from_dict(_merge(self.to_dict(), overrides))


# ---------------------------------------------------------------------- helpers
def _type_hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _check_keys(cls: type, data: dict[str, Any], prefix: str) -> None:
    if not isinstance(data, dict):
        raise TrainingConfigError(f"{prefix.rstrip('.') or 'config'} must be a JSON object")
    valid = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f"did you mean '{prefix}{close[0]}'?" if close else f"valid: {', '.join(valid)}"
            raise TrainingConfigError(f"unknown setting '{prefix}{key}'; {hint}")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check/convert a JSON value to the annotated type (int -> float allowed)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except TrainingConfigError as exc:
                errors.append(str(exc))
        raise TrainingConfigError(errors[0] if errors else f"{key} cannot be None")
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif origin is dict or tp is dict:
        if isinstance(value, dict):
            return dict(value)
    elif origin in (list, tuple) or tp in (list, tuple):
        if isinstance(value, list | tuple):
            args = [a for a in typing.get_args(tp) if a is not Ellipsis]
            inner = args[0] if args else Any
            out = [_coerce(v, inner, key) for v in value]
            return tuple(out) if origin is tuple else out
    elif dataclasses.is_dataclass(tp):
        if isinstance(value, dict):
            return _from_dict(tp, value, key + ".")
        if isinstance(value, tp):
            return value
    name = getattr(tp, "__name__", str(tp))
    raise TrainingConfigError(f"setting {key!r} must be {name}, got {value!r}")


def _from_dict(cls: type, data: dict[str, Any], prefix: str) -> Any:
    _check_keys(cls, data, prefix)
    hints = _type_hints(cls)
    kwargs = {k: _coerce(v, hints[k], prefix + k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except (GenerativeConfigError, TrainingConfigError):
        raise
    except HoisynthError as exc:
        raise TrainingConfigError(str(exc)) from exc


def _set_dotted(target: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node = target
    for part in parts[:-1]:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[parts[-1]] = value


def _merge(base: dict[str, Any], overrides: dict[str, Any], top: bool = True) -> dict[str, Any]:
    """Merge ``overrides`` into ``base`` (modified and returned).

    Dotted keys set one entry (``process_settings.prediction=x0``); a nested dict given for the
    ``data`` section is merged key by key; any other value (dict-valued settings such as
    ``process_settings`` included) replaces the old one.
    """
    for key, value in overrides.items():
        if "." in key:
            _set_dotted(base, key, value)
        elif top and key == "data" and isinstance(value, dict) and isinstance(base.get(key), dict):
            _merge(base[key], value, top=False)
        else:
            base[key] = value
    return base


def parse_value(text: str) -> Any:
    """CLI value: JSON if it parses (numbers, true/false/null, lists, objects), else the string."""
    lowered = {"True": True, "False": False, "None": None}
    if text in lowered:
        return lowered[text]
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """``["lr=3e-4", "data.stage=grasp"]`` -> ``{"lr": 0.0003, "data.stage": "grasp"}``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise TrainingConfigError(
                f"override {item!r} is not key=value; write e.g. lr=3e-4 or data.path=DIR"
            )
        out[key.strip()] = parse_value(value.strip())
    return out


# ---------------------------------------------------------------------- presets
def _preset(
    name: str,
    backbone: str,
    process: str,
    process_settings: dict[str, Any],
    data: dict[str, Any],
    **train: Any,
) -> dict[str, Any]:
    return {
        "name": name,
        "backbone": backbone,
        "process": process,
        "process_settings": process_settings,
        "data": data,
        "out_dir": f"runs/{name}",
        **train,
    }


_DIFF_EPS = {
    "num_train_steps": 400,
    "prediction": "epsilon",
    "schedule": "cosine",
    "variance": "fixed_small",
    "clip_x0": 5.0,  # normalised features: see DiffusionConfig.clip_x0
}
_DIFF_X0 = dict(_DIFF_EPS, prediction="x0")
_FLOW_X = {"prediction": "x", "time_sampling": "logit_normal"}
_DIFFH2O_OPT = {
    "batch_size": 32,
    "lr": 1e-4,
    "weight_decay": 1e-2,
    "ema_decay": 0.9999,
    "max_steps": 300_000,
    "warmup_steps": 1000,
    "lr_decay": "cosine",
    "min_lr_ratio": 0.1,
    "ckpt_every": 10_000,
}
_FLOWHOI_OPT = {
    "batch_size": 64,
    "lr": 1e-4,
    "weight_decay": 0.01,
    "ema_decay": 0.9999,
    "warmup_steps": 1000,
    "lr_decay": "linear",
    "min_lr_ratio": 0.0,
    "ckpt_every": 10_000,
}

PRESETS: dict[str, dict[str, Any]] = {
    "diffh2o-grasp": _preset(
        "diffh2o-grasp",
        "unet1d-diffh2o-grasp",
        "diffusion",
        _DIFF_EPS,
        {
            "stage": "grasp",
            "num_frames": 50,
            "distance_mode": "offset",
            "text_level": "grasp",
            "feature_dim": 192,
        },
        **_DIFFH2O_OPT,
    ),
    "diffh2o-interaction": _preset(
        "diffh2o-interaction",
        "unet1d-diffh2o-interaction",
        "diffusion",
        _DIFF_X0,
        {"stage": "full", "num_frames": 150, "distance_mode": "offset", "feature_dim": 201},
        **_DIFFH2O_OPT,
    ),
    "flowhoi-grasp": _preset(
        "flowhoi-grasp",
        "dit-flowhoi-256",
        "flow",
        _FLOW_X,
        {
            "stage": "grasp",
            "num_frames": 50,
            "distance_mode": "scalar",
            "text_level": "grasp",
            "feature_dim": 108,
        },
        max_steps=500_000,
        **_FLOWHOI_OPT,
    ),
    "flowhoi-manipulation": _preset(
        "flowhoi-manipulation",
        "dit-flowhoi-512",
        "flow",
        _FLOW_X,
        {
            "stage": "full",
            "num_frames": 200,
            "known_prefix_frames": 50,
            "distance_mode": "scalar",
            "feature_dim": 117,
        },
        max_steps=200_000,
        alignment={"enabled": True, "weight": 0.1},
        **_FLOWHOI_OPT,
    ),
    "single-stage": _preset(
        "single-stage",
        "transformer-mdm",
        "diffusion",
        _DIFF_X0,
        {"stage": "full", "num_frames": 200, "distance_mode": "scalar", "feature_dim": 117},
        **_DIFFH2O_OPT,
    ),
}

_TINY_BACKBONE = {"unet1d": "unet1d-tiny", "dit": "dit-tiny", "transformer": "transformer-tiny"}
_CPU_FRAMES = {"grasp": 16, "full": 32}
_TINY_ALIGNMENT = {
    "embed_dim": 32,
    "d_model": 32,
    "num_layers": 1,
    "num_heads": 2,
    "ff_dim": 64,
    "dropout": 0.0,
    "text_hidden": 32,
}


def _cpu_variant(name: str, full: dict[str, Any]) -> dict[str, Any]:
    cfg = copy.deepcopy(full)
    kind = cfg["backbone"].split("-")[0]
    stage = cfg["data"]["stage"]
    cfg.update(
        name=f"{name}-cpu",
        backbone=_TINY_BACKBONE[kind],
        batch_size=16,
        max_steps=300,
        warmup_steps=20,
        ema_decay=0.99,
        log_every=10,
        ckpt_every=100,
        out_dir=f"runs/{name}-cpu",
        device="cpu",
    )
    cfg["data"]["num_frames"] = _CPU_FRAMES[stage]
    if cfg["data"].get("known_prefix_frames"):
        cfg["data"]["known_prefix_frames"] = _CPU_FRAMES[stage] // 4
    if cfg["process"] == "diffusion":
        cfg["process_settings"] = dict(cfg["process_settings"], num_train_steps=100)
    if cfg.get("alignment", {}).get("enabled"):
        cfg["alignment"] = dict(cfg["alignment"], **_TINY_ALIGNMENT)
    return cfg


for _name in list(PRESETS):
    PRESETS[f"{_name}-cpu"] = _cpu_variant(_name, PRESETS[_name])

# The model shipped in the package (trained on the synthetic dataset; see docs/default_model.md):
# FlowHOI-style x-prediction flow in both stages with a small DiT (AdaLN-Zero + cross-attention
# to the text tokens), sized so that it trains in minutes and samples a sequence in well under a
# second on a laptop CPU. A DiT rather than the MDM-style transformer because its AdaLN
# modulation lets the condition reach every token: the prefix-token transformer of v1 all but
# ignored the text (loss with shuffled texts within 1% of the true ones, hands chosen at
# random), the DiT follows the named hands after 500 steps. The prompt code
# (:mod:`hoisynth.text.prompt_code`) joins the AdaLN vector.
_DEFAULT_BACKBONE = {
    "dim": 128,
    "ff_dim": 256,
    "num_layers": 4,
    "num_heads": 4,
    "dropout": 0.0,
    "use_pooled_text": True,
    "object_proj_dim": 64,
}
_DEFAULT_OPT = {
    "batch_size": 32,
    "lr": 5e-4,
    "weight_decay": 0.01,
    "ema_decay": 0.995,
    "warmup_steps": 100,
    "lr_decay": "cosine",
    "min_lr_ratio": 0.05,
    "max_steps": 3000,
    "log_every": 25,
    "ckpt_every": 500,
    "device": "cpu",
}
PRESETS["default-grasp"] = _preset(
    "default-grasp",
    "dit-tiny",
    "flow",
    _FLOW_X,
    {
        "stage": "grasp",
        "num_frames": 50,
        "distance_mode": "scalar",
        "feature_dim": 108,
        "options": {"text_codes": True},
    },
    backbone_overrides=dict(_DEFAULT_BACKBONE),
    **_DEFAULT_OPT,
)
PRESETS["default-full"] = _preset(
    "default-full",
    "dit-tiny",
    "flow",
    _FLOW_X,
    {
        "stage": "full",
        "num_frames": 200,
        "distance_mode": "scalar",
        "feature_dim": 117,
        "options": {"text_codes": True},
    },
    backbone_overrides=dict(_DEFAULT_BACKBONE),
    **_DEFAULT_OPT,
)

# ---- the benchmark models (docs/benchmark.md): every row trained with the same small CPU budget
# (BENCH_STEPS optimiser steps of batch 32 per stage; the single-stage model gets both stages'
# steps), the same optimiser, data and prompt code, and backbones of similar size (1-2 M params).
BENCH_STEPS = 1000
_BENCH_OPT = dict(_DEFAULT_OPT, max_steps=BENCH_STEPS, ckpt_every=250)
_BENCH_DATA = {"distance_mode": "scalar", "feature_dim": 117, "options": {"text_codes": True}}
# An epsilon (noise) target needs an output layer at least as wide as the features (a narrower
# one cannot reach every noise direction, so samples keep noise there; see
# tests/test_learning_hoi.py): 128 channels for the 108/117 scalar-distance features.
_BENCH_UNET = {"base_channels": 128, "channel_mults": (1, 1), "emb_dim": 128, "norm_groups": 8}
_BENCH_DIFF = {
    "num_train_steps": 400,
    "schedule": "cosine",
    "variance": "fixed_small",
    "clip_x0": 5.0,
}
PRESETS["bench-diffh2o-grasp"] = _preset(
    "bench-diffh2o-grasp",
    "unet1d-tiny",
    "diffusion",
    dict(_BENCH_DIFF, prediction="epsilon"),
    {"stage": "grasp", "num_frames": 50, **_BENCH_DATA, "feature_dim": 108},
    backbone_overrides=dict(_BENCH_UNET),
    **_BENCH_OPT,
)
PRESETS["bench-diffh2o-interaction"] = _preset(
    "bench-diffh2o-interaction",
    "unet1d-tiny",
    "diffusion",
    dict(_BENCH_DIFF, prediction="x0"),
    {"stage": "full", "num_frames": 200, **_BENCH_DATA},
    backbone_overrides=dict(_BENCH_UNET),
    **_BENCH_OPT,
)
PRESETS["bench-flowhoi-grasp"] = _preset(
    "bench-flowhoi-grasp",
    "dit-tiny",
    "flow",
    _FLOW_X,
    {"stage": "grasp", "num_frames": 50, **_BENCH_DATA, "feature_dim": 108},
    backbone_overrides=dict(_DEFAULT_BACKBONE),
    **_BENCH_OPT,
)
PRESETS["bench-flowhoi-manipulation"] = _preset(
    "bench-flowhoi-manipulation",
    "dit-tiny",
    "flow",
    _FLOW_X,
    {"stage": "full", "num_frames": 200, **_BENCH_DATA},
    backbone_overrides=dict(_DEFAULT_BACKBONE),
    alignment=dict(_TINY_ALIGNMENT, enabled=True, weight=0.1),
    **_BENCH_OPT,
)
# MDM-like single stage: x0-diffusion transformer with the condition as one summed token.
PRESETS["bench-single-stage"] = _preset(
    "bench-single-stage",
    "transformer-tiny",
    "diffusion",
    dict(_BENCH_DIFF, prediction="x0"),
    {"stage": "full", "num_frames": 200, **_BENCH_DATA},
    backbone_overrides={"dim": 192, "ff_dim": 384, "num_layers": 4, "num_heads": 4, "dropout": 0.0},
    **dict(_BENCH_OPT, max_steps=2 * BENCH_STEPS),
)

#: Two-stage presets: ``hoisynth train --preset NAME`` trains both stages into OUT/grasp and
#: OUT/full and writes OUT/bps.npz, a folder that ``HOIPipeline.from_pretrained`` loads.
TWO_STAGE_PRESETS: dict[str, tuple[str, str]] = {
    "default": ("default-grasp", "default-full"),
    "diffh2o": ("diffh2o-grasp", "diffh2o-interaction"),
    "flowhoi": ("flowhoi-grasp", "flowhoi-manipulation"),
    "diffh2o-cpu": ("diffh2o-grasp-cpu", "diffh2o-interaction-cpu"),
    "flowhoi-cpu": ("flowhoi-grasp-cpu", "flowhoi-manipulation-cpu"),
    "bench-diffh2o": ("bench-diffh2o-grasp", "bench-diffh2o-interaction"),
    "bench-flowhoi": ("bench-flowhoi-grasp", "bench-flowhoi-manipulation"),
}
#: Single-stage model presets: ``hoisynth train --preset NAME`` trains OUT/full only and marks
#: the folder single-stage in OUT/model.json.
SINGLE_STAGE_PRESETS: dict[str, str] = {"bench-single": "bench-single-stage"}


def list_presets() -> list[str]:
    """Preset names: those of :meth:`TrainConfig.from_preset` and the two-stage and single-stage
    ones of ``hoisynth train --preset``."""
    return sorted([*PRESETS, *TWO_STAGE_PRESETS, *SINGLE_STAGE_PRESETS])


# ---------------------------------------------------------------------- builders
def build_process(config: TrainConfig) -> GaussianDiffusion | FlowMatching:
    """The generative process named by ``config.process`` with ``config.process_settings``."""
    from hoisynth.generative import FlowMatching, GaussianDiffusion

    pc = config.process_config()
    return GaussianDiffusion(pc) if config.process == "diffusion" else FlowMatching(pc)


def data_dims(config: TrainConfig) -> dict[str, int]:
    """``feature_dim``, ``text_dim``, ``object_dim``, ``extra_dim`` of ``config.data``."""
    d = config.data
    dims = {
        "feature_dim": d.feature_dim,
        "text_dim": d.text_dim,
        "object_dim": d.object_dim,
        "extra_dim": d.extra_dim,
    }
    missing = [k for k, v in dims.items() if v is None]
    if missing:
        raise TrainingConfigError(
            f"data.{missing[0]} is unknown; set it or let train() read it from the data set"
        )
    return {k: int(v) for k, v in dims.items()}  # type: ignore[arg-type]


def build_network(config: TrainConfig) -> torch.nn.Module:
    """The backbone of ``config`` (data dims must be known)."""
    from hoisynth.models.registry import build_backbone

    try:
        return build_backbone(config.backbone, **data_dims(config), **config.backbone_overrides)
    except TypeError as exc:
        raise TrainingConfigError(f"invalid backbone_overrides: {exc}") from exc
