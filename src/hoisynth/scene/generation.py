"""What ``hoisynth generate --scene`` does: read the scene, decide how it is used, encode it.

The scene file is read first (a broken file gets its own message), then the model is checked
from its ``full/config.json`` alone, before any weights load. A model whose interaction stage
has no scene input (the shipped one, whose DiTs are built with ``context_dim = scene_dim = 0``,
or the ``none``-encoder control of a scene fine-tune) runs **scene guidance** by default
(:mod:`hoisynth.scene.guidance`, ``--scene-guidance auto``; every prompt is checked against the
scene's goals here); ``--scene-guidance off`` with such a model is refused in one line. A scene
model (:mod:`hoisynth.scene.training`) gets the scene's encoder input, prepared like its
training data (:func:`~hoisynth.scene.features.prepare_scene_input`, the training run's point
count), and guidance too when ``full`` or ``goal`` is asked for. Each generated sequence keeps
the scene in ``metadata["scene"]`` (a scene file) or the file's name (``metadata["scene_file"]``,
points or meshes), so the scene metrics can be recomputed from the saved samples.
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


#: ``generate --scene-guidance`` choices: ``auto`` is guidance (preset ``full``) for a model
#: without a scene input and the learned encoder alone for a scene model.
GUIDANCE_CHOICES = ("auto", "full", "goal", "off")


def check_scene_generation(
    scene_path: Path, checkpoint: str, guidance: str = "auto", prompts: list[str] | None = None
) -> tuple[dict[str, Any] | None, str | None]:
    """Read the scene file and decide how the scene is used: ``(encoder info, guidance preset)``.

    The encoder info (:func:`model_scene_info`) is None for a model without a scene input; the
    preset is None when no guidance runs. ``guidance``: one of :data:`GUIDANCE_CHOICES`. Scene
    guidance needs a scene file (.json/.npz with parts), not points or a mesh; ``off`` with a
    model without a scene input is refused (the scene would be ignored). ``prompts``: each must
    name a goal the scene has, or none (checked here, before the model loads)."""
    from hoisynth.scene.features import to_scene_points

    if guidance not in GUIDANCE_CHOICES:
        raise SceneError(
            f"unknown --scene-guidance {guidance!r}; use {', '.join(GUIDANCE_CHOICES)}"
        )
    path = Path(scene_path)
    to_scene_points(path, n_surface=2000)
    info = model_scene_info(checkpoint)
    preset = None if guidance == "off" else guidance
    if guidance == "auto":
        preset = "full" if info is None else None
    if preset is None and info is None:
        which = "the shipped model" if checkpoint == "default" else f"model folder {checkpoint}"
        raise SceneError(
            f"{which} has no scene input and --scene-guidance is off, so the scene would be "
            "ignored; leave --scene-guidance at auto (or full/goal), or pass a scene model"
        )
    if preset is not None:
        from hoisynth.scene.guidance import resolve_goal

        if not (path.suffix.lower() == ".json" or _is_scene_npz(path)):
            raise SceneError(
                f"scene guidance needs a scene file with parts (.json/.npz written by "
                f"Scene.save), not {path.name}; use a scene model for points and meshes"
            )
        from hoisynth.scene.format import load_scene

        scene = load_scene(path)
        for text in prompts or []:
            resolve_goal(text, scene)  # a place the scene lacks fails here, in one line
    return info, preset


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
