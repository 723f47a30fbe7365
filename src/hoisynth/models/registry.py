"""Named backbone presets, ``build_backbone`` and JSON-able backbone specs for checkpoints.

Paper presets: ``unet1d-diffh2o-interaction`` / ``unet1d-diffh2o-grasp`` (DiffH2O Table 6;
``unet1d-diffh2o`` is the interaction model), ``transformer-mdm`` (MDM sizes, the transformer
backbone of DiffH2O Sec. 5.4.1), ``dit-flowhoi-512`` / ``dit-flowhoi-256`` (FlowHOI Supp. Sec. A,
manipulation / grasping). ``*-tiny`` presets are small enough to train on a CPU in seconds.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any

from torch import nn

from hoisynth.errors import ModelConfigError
from hoisynth.models.dit import DiT, DiTConfig
from hoisynth.models.transformer import TransformerConfig, TransformerDenoiser
from hoisynth.models.unet1d import UNet1D, UNet1DConfig

BACKBONE_CLASSES: dict[str, tuple[type[nn.Module], type]] = {
    "unet1d": (UNet1D, UNet1DConfig),
    "transformer": (TransformerDenoiser, TransformerConfig),
    "dit": (DiT, DiTConfig),
}

#: Backbone kinds defined in higher layers (e.g. ``scene_dit`` in :mod:`hoisynth.scene.model`):
#: kind -> ``builder(spec) -> module``, registered by the module that defines them.
SPEC_BUILDERS: dict[str, Any] = {}
#: The module that registers each such kind (imported on first use).
_KIND_MODULES = {"scene_dit": "hoisynth.scene.model"}

_DIFFH2O_INTERACTION = {"base_channels": 512, "channel_mults": (2, 2, 2, 2), "emb_dim": 512}

# name -> (kind, config fields other than the data dims)
PRESETS: dict[str, tuple[str, dict[str, Any]]] = {
    "unet1d-diffh2o": ("unet1d", _DIFFH2O_INTERACTION),
    "unet1d-diffh2o-interaction": ("unet1d", _DIFFH2O_INTERACTION),
    "unet1d-diffh2o-grasp": (
        "unet1d",
        {"base_channels": 256, "channel_mults": (1, 1, 1), "emb_dim": 256},
    ),
    "unet1d-tiny": (
        "unet1d",
        {"base_channels": 16, "channel_mults": (1, 2), "emb_dim": 32, "norm_groups": 8},
    ),
    "transformer-mdm": (
        "transformer",
        {"dim": 512, "ff_dim": 1024, "num_layers": 8, "num_heads": 4, "dropout": 0.1},
    ),
    "transformer-tiny": (
        "transformer",
        {"dim": 64, "ff_dim": 128, "num_layers": 2, "num_heads": 4, "dropout": 0.0},
    ),
    "dit-flowhoi-512": (
        "dit",
        {"dim": 512, "ff_dim": 1024, "num_layers": 8, "num_heads": 8, "dropout": 0.1},
    ),
    "dit-flowhoi-256": (
        "dit",
        {"dim": 256, "ff_dim": 512, "num_layers": 8, "num_heads": 4, "dropout": 0.1},
    ),
    "dit-tiny": (
        "dit",
        {
            "dim": 64,
            "ff_dim": 128,
            "num_layers": 2,
            "num_heads": 4,
            "dropout": 0.0,
            "object_proj_dim": 16,
            "time_freq_dim": 64,
        },
    ),
}


def list_backbones() -> list[str]:
    """Names accepted by :func:`build_backbone`."""
    return sorted(PRESETS)


def _make(kind: str, fields: dict[str, Any]) -> nn.Module:
    cls, config_cls = BACKBONE_CLASSES[kind]
    valid = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(fields) - valid)
    if unknown:
        raise ModelConfigError(
            f"unknown {kind} setting(s) {', '.join(unknown)}; "
            f"valid ones: {', '.join(sorted(valid))}"
        )
    return cls(config_cls(**fields))


def build_backbone(
    name: str,
    feature_dim: int,
    text_dim: int,
    object_dim: int,
    extra_dim: int = 0,
    **overrides: Any,
) -> nn.Module:
    """Build a preset backbone for motions of width ``feature_dim``.

    Args:
        name: a preset from :func:`list_backbones` (e.g. ``"dit-tiny"``).
        feature_dim: D of x (B, T, D).
        text_dim: width of the text encoder's tokens / pooled vector (0 = unconditional on text).
        object_dim: width of the object code (e.g. number of BPS points; 0 = none).
        extra_dim: width of ``cond.extra`` (0 = none).
        **overrides: any field of the backbone's config dataclass (e.g. ``num_layers=4``).

    Returns:
        The module; it has ``.config`` (dataclass) and ``.kind`` and follows ``Denoiser``.
    """
    if name not in PRESETS:
        raise ModelConfigError(
            f"unknown backbone {name!r}; choose one of: {', '.join(list_backbones())}"
        )
    kind, preset = PRESETS[name]
    fields = {
        **preset,
        "feature_dim": feature_dim,
        "text_dim": text_dim,
        "object_dim": object_dim,
        "extra_dim": extra_dim,
        **overrides,
    }
    return _make(kind, fields)


def register_backbone_kind(kind: str, builder: Any) -> None:
    """Let :func:`build_backbone_from_spec` rebuild networks of ``kind`` with
    ``builder(spec)``; such a network describes itself with a ``backbone_spec()`` method."""
    SPEC_BUILDERS[kind] = builder


def backbone_spec(net: nn.Module) -> dict[str, Any]:
    """JSON-able ``{"kind": ..., "config": {...}}`` that rebuilds ``net``'s architecture."""
    own = getattr(net, "backbone_spec", None)
    if callable(own):  # a kind registered from a higher layer
        return own()
    kind = getattr(net, "kind", None)
    if kind not in BACKBONE_CLASSES:
        raise ModelConfigError(
            f"{type(net).__name__} is not a hoisynth backbone; cannot describe it"
        )
    config = dataclasses.asdict(net.config)
    return {
        "kind": kind,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in config.items()},
    }


def build_backbone_from_spec(spec: dict[str, Any]) -> nn.Module:
    """Inverse of :func:`backbone_spec` (weights are loaded separately)."""
    kind = spec.get("kind") if isinstance(spec, dict) else None
    if kind in _KIND_MODULES and kind not in SPEC_BUILDERS:
        # Kinds defined in a higher layer register themselves on import: import it here so a
        # checkpoint loads without the caller knowing which module defines its network.
        importlib.import_module(_KIND_MODULES[kind])
    if kind in SPEC_BUILDERS and isinstance(spec.get("config"), dict):
        return SPEC_BUILDERS[kind](spec)
    if kind not in BACKBONE_CLASSES or not isinstance(spec.get("config"), dict):
        raise ModelConfigError(
            f"backbone spec {spec!r} is invalid; expected {{'kind': one of "
            f"{sorted(BACKBONE_CLASSES)}, 'config': {{...}}}} as written by backbone_spec"
        )
    return _make(kind, dict(spec["config"]))


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) scalar parameters; works on meta-device modules too."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
