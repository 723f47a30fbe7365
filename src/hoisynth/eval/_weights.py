"""Saved evaluator networks: ``NAME.safetensors`` weights next to a ``NAME.json`` sidecar.

Shared by the action recognizer and the motion-text evaluator: where the two files of a path
are, and writing them (weights first, so a crash between the writes leaves a sidecar whose
``weights_sha256`` does not match).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from torch import nn

from hoisynth._io import atomic_write_bytes, atomic_write_text


def weight_paths(path: str | Path, stem: str) -> tuple[Path, Path]:
    """(weights, sidecar): ``X.safetensors`` + ``X.json``, or ``stem.*`` inside a folder."""
    path = Path(path)
    if path.suffix == ".safetensors":
        return path, path.with_suffix(".json")
    return path / f"{stem}.safetensors", path / f"{stem}.json"


def save_with_sidecar(model: nn.Module, weights: Path, sidecar: Path, meta: dict[str, Any]) -> Path:
    """Write ``model``'s state and ``meta`` (plus the weights' SHA-256) atomically."""
    from safetensors.torch import save

    weights.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    data = save(state)
    meta = {**meta, "weights_sha256": hashlib.sha256(data).hexdigest()}
    atomic_write_bytes(weights, data)
    atomic_write_text(sidecar, json.dumps(meta, indent=1) + "\n")
    return weights
