"""What ``hoisynth generate --scene`` does: read the scene, check the model takes one, encode it.

The scene file is read first (a broken file gets its own message), then the model is checked
from its ``full/config.json`` alone, before any weights load: a model whose interaction stage
has no scene input (the shipped one, whose DiTs are built with ``context_dim = scene_dim = 0``,
or the ``none``-encoder control of a scene fine-tune) is refused in one line. A scene model
(:mod:`hoisynth.scene.training`) gets the scene's encoder input, prepared like its training
data (:func:`~hoisynth.scene.features.prepare_scene_input`, the training run's point count), and
each generated sequence keeps the scene in ``metadata["scene"]`` (a scene file) or the file's
name (``metadata["scene_file"]``, points or meshes), so the scene metrics can be recomputed
from the saved samples.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hoisynth.scene.features import SceneBatch
from hoisynth.scene.format import Scene, SceneError


def model_scene_info(checkpoint: str | Path) -> dict[str, Any] | None:
    """``{"encoder": kind, "points": N}`` of a model folder whose interaction stage takes a
    scene, else None (read from ``full/config.json``; no weights are loaded)."""
    if str(checkpoint) == "default":
        return None
    from hoisynth.training.checkpoint import read_checkpoint_config, resolve_checkpoint

    try:
        meta = read_checkpoint_config(resolve_checkpoint(Path(checkpoint) / "full"))
    except Exception:
        return None
    spec = meta.get("backbone_spec") or {}
    encoder = (spec.get("encoder") or {}).get("kind", "none")
    if spec.get("kind") != "scene_dit" or encoder == "none":
        return None
    options = (meta.get("train_config") or {}).get("data", {}).get("options") or {}
    return {"encoder": encoder, "points": int(options.get("scene_points", 1024))}


def check_scene_generation(scene_path: Path, checkpoint: str) -> dict[str, Any]:
    """Read the scene file, then raise :class:`SceneError` when the model has no scene input;
    returns :func:`model_scene_info` of a model that has one."""
    from hoisynth.scene.features import to_scene_points

    to_scene_points(Path(scene_path), n_surface=2000)
    info = model_scene_info(checkpoint)
    if info is None:
        which = "the shipped model" if checkpoint == "default" else f"model folder {checkpoint}"
        raise SceneError(
            f"{which} has no scene input (its interaction stage was trained without a scene); "
            "run generate without --scene or pass a scene model (docs/scenes.md)"
        )
    return info


def scene_for_generation(
    scene_path: str | Path, num_points: int = 1024, text_encoder: Any = None
) -> tuple[SceneBatch, dict[str, Any]]:
    """The encoder input of one scene file (batch of 1) and the metadata its samples keep."""
    from hoisynth.scene.features import collate_scene_inputs, prepare_scene_input
    from hoisynth.scene.format import load_scene

    path = Path(scene_path)
    source: Any = path
    meta: dict[str, Any] = {"scene_file": path.name}
    if path.suffix.lower() == ".json" or _is_scene_npz(path):
        scene: Scene = load_scene(path)
        source, meta = scene, {"scene": scene.to_dict()}
    batch = collate_scene_inputs([prepare_scene_input(source, num_points, text_encoder)])
    return batch, meta


def _is_scene_npz(path: Path) -> bool:
    if path.suffix.lower() != ".npz":
        return False
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            return "part_center" in z.files
    except (OSError, ValueError):
        return False
