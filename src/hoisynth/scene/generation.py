"""What ``hoisynth generate --scene`` does today: read the scene, then refuse in one line.

No scene-conditioned generation model is trained yet (the shipped two-stage model has no scene
input: its DiTs are built with ``context_dim = scene_dim = 0``), so a scene cannot change what it
generates. The scene file is still read first, so a broken file gets its own message.
"""

from __future__ import annotations

from pathlib import Path

from hoisynth.scene.format import SceneError


def check_scene_generation(scene_path: Path, checkpoint: str) -> None:
    """Raise :class:`SceneError`: the model has no scene input (after validating the file)."""
    from hoisynth.scene.features import to_scene_points

    to_scene_points(Path(scene_path), n_surface=2000)
    which = "the shipped model" if checkpoint == "default" else f"model folder {checkpoint}"
    raise SceneError(
        f"{which} has no scene input (no scene-conditioned model is trained yet, see "
        "docs/scenes.md); run generate without --scene"
    )
