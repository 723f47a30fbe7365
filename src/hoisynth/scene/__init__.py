"""Scenes: what stands around the object (table, wall, shelves, boxes) and conditioning on it.

- :mod:`.format`: the :class:`Scene` format (labelled boxes with an exact SDF, goal regions),
  .json/.npz files;
- :mod:`.sampler`: procedural scenes from a seed;
- :mod:`.points`: scene point sets from scenes, mesh / point-cloud files and 3DGS .ply files, FPS;
- :mod:`.features`: per-point geometric and semantic (text-encoder) features, voxels, batches;
- :mod:`.encoders`: swappable scene encoders (none, PointNet, FlowHOI's fused design);
- :mod:`.model`: a DiT with scene tokens in cross-attention and the global token in AdaLN;
- :mod:`.paths`: collision checks and collision-free carry paths against the scene SDF;
- :mod:`.metrics`: penetration, collision rate and goal reaching.

See docs/scenes.md.
"""

from hoisynth.scene.format import GoalRegion, Scene, SceneBox, SceneError, load_scene
from hoisynth.scene.sampler import SceneSamplerConfig, sample_scene, table_only

__all__ = [
    "GoalRegion",
    "Scene",
    "SceneBox",
    "SceneError",
    "SceneSamplerConfig",
    "load_scene",
    "sample_scene",
    "table_only",
]
