"""Scene inputs for the encoders: FPS points with geometric and semantic features, and voxels.

:func:`prepare_scene_input` turns any scene source (a :class:`~hoisynth.scene.format.Scene`,
:class:`~hoisynth.scene.points.ScenePoints` or a file path) into a :class:`SceneInput`:

- ``xyz`` (N, 3): ``num_points`` farthest-point samples (FlowHOI Sec. IV-C samples up to 25k
  Gaussian centroids by FPS; 1,024 here by default, CPU-sized);
- ``geom`` (N, 8) geometric features E: unit normal (3), RGB colour (3, 0.5 when unknown),
  opacity (1, 1 when unknown), height above the table (1); the paper's Concerto features are a
  learnt stand-in for the same local structure;
- ``semantic`` (N, Du) semantic features U (stored per label, ``label_emb`` (L, Du)): the pooled text embedding of each point's label
  ("table", "shelf", "red box"; the unlabelled points of a file get "scene surface") through the
  shipped text encoder (MiniLM, Du = 384), as SceneSplat's language-aligned features are
  CLIP-space vectors; embeddings are cached per label text;
- ``voxels`` (48, 48, 24) bool: surface occupancy of the dense points (before FPS) on the fixed
  workspace grid :data:`WORKSPACE` (2.5 x 2.5 x 3.3 cm cells), the input of the global token.

Computed once per scene: :func:`save_scene_input` / :func:`load_scene_input` (.npz, atomic) is
the data-time cache, and :func:`collate_scene_inputs` stacks inputs into a :class:`SceneBatch`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from hoisynth._io import atomic_save_npz
from hoisynth.scene.format import Scene, SceneError
from hoisynth.scene.points import (
    ScenePoints,
    points_from_scene,
    read_point_file,
    sample_scene_points,
)

if TYPE_CHECKING:
    from hoisynth.text.encoders import TextEncoder

#: (lo, hi) corners of the voxel grid, metres (x: +-0.6, y: -0.4..0.8, z: -0.05..0.75).
WORKSPACE = ((-0.6, -0.4, -0.05), (0.6, 0.8, 0.75))
VOXEL_SHAPE = (48, 48, 24)
GEOM_DIM = 8
_LABEL_CACHE: dict[tuple[str, str], np.ndarray] = {}


@dataclass
class SceneInput:
    """One scene, ready for an encoder (see the module docstring)."""

    xyz: np.ndarray
    geom: np.ndarray
    label_emb: np.ndarray
    voxels: np.ndarray
    label: np.ndarray
    label_names: list[str]

    @property
    def num_points(self) -> int:
        return len(self.xyz)

    @property
    def semantic(self) -> np.ndarray:
        """(N, Du) per-point semantic features (the label's text embedding)."""
        return self.label_emb[self.label]


@dataclass
class SceneBatch:
    """B scenes as tensors: xyz (B, N, 3), geom (B, N, 8), label (B, N) long, label_emb
    (B, L, Du) (each scene's label texts embedded; ``semantic`` gathers them per point), mask
    (B, N) bool (True on real points), voxels (B, 48, 48, 24) float. Keeping the semantic
    features per label lets an encoder project L vectors instead of N."""

    xyz: torch.Tensor
    geom: torch.Tensor
    label: torch.Tensor
    label_emb: torch.Tensor
    mask: torch.Tensor
    voxels: torch.Tensor

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def _fields(self) -> tuple[torch.Tensor, ...]:
        return (self.xyz, self.geom, self.label, self.label_emb, self.mask, self.voxels)

    @property
    def semantic(self) -> torch.Tensor:
        """(B, N, Du) per-point semantic features."""
        return gather_labels(self.label_emb, self.label)

    def repeat(self, k: int) -> SceneBatch:
        """The batch stacked k times (samples x scenes, CFG's doubled batch)."""
        return SceneBatch(*(v.repeat(k, *([1] * (v.dim() - 1))) for v in self._fields()))

    def to(self, device: torch.device | str) -> SceneBatch:
        return SceneBatch(*(v.to(device) for v in self._fields()))

    def index(self, rows: torch.Tensor | np.ndarray | list[int]) -> SceneBatch:
        rows = torch.as_tensor(rows, dtype=torch.long)
        return SceneBatch(*(v[rows] for v in self._fields()))


def gather_labels(table: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """table (B, L, C), label (B, N) -> (B, N, C)."""
    return torch.gather(table, 1, label[..., None].expand(-1, -1, table.shape[-1]))


def label_embeddings(names: list[str], text_encoder: TextEncoder | None = None) -> np.ndarray:
    """(L, Du) pooled text embeddings of label texts (cached per encoder and text)."""
    if text_encoder is None:
        text_encoder = _default_encoder()
    key_name = getattr(text_encoder, "name", type(text_encoder).__name__)
    missing = [n for n in dict.fromkeys(names) if (key_name, n) not in _LABEL_CACHE]
    if missing:
        with torch.no_grad():
            emb = text_encoder.encode(list(missing)).pooled.float().numpy()
        for n, e in zip(missing, emb, strict=True):
            _LABEL_CACHE[(key_name, n)] = e.astype(np.float32)
    return np.stack([_LABEL_CACHE[(key_name, n)] for n in names])


_ENCODER: list[TextEncoder] = []


def _default_encoder() -> TextEncoder:
    """The shipped MiniLM, built once."""
    if not _ENCODER:
        from hoisynth.text import get_text_encoder

        _ENCODER.append(get_text_encoder("minilm"))
    return _ENCODER[0]


def voxelize(
    xyz: np.ndarray,
    shape: tuple[int, int, int] = VOXEL_SHAPE,
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] = WORKSPACE,
) -> np.ndarray:
    """(X, Y, Z) bool occupancy: cells of the workspace grid that hold at least one point."""
    lo, hi = np.asarray(workspace[0], float), np.asarray(workspace[1], float)
    cell = (hi - lo) / np.asarray(shape)
    ijk = np.floor((np.asarray(xyz, float) - lo) / cell).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.asarray(shape)), axis=1)
    grid = np.zeros(shape, dtype=bool)
    i = ijk[inside]
    grid[i[:, 0], i[:, 1], i[:, 2]] = True
    return grid


def to_scene_points(
    source: Scene | ScenePoints | str | Path, n_surface: int = 20000, seed: int = 0
) -> ScenePoints:
    """ScenePoints from a Scene, ScenePoints or a file path."""
    if isinstance(source, ScenePoints):
        return source
    if isinstance(source, Scene):
        return points_from_scene(source, n_surface, seed)
    if isinstance(source, (str, Path)):
        return read_point_file(source, n_surface, seed)
    raise SceneError(
        f"cannot read a scene from {type(source).__name__}; give a Scene, points or a file"
    )


def prepare_scene_input(
    source: Scene | ScenePoints | str | Path,
    num_points: int = 1024,
    text_encoder: TextEncoder | None = None,
    n_surface: int = 20000,
    seed: int = 0,
) -> SceneInput:
    """Points (FPS), geometric and semantic features and voxels of one scene."""
    dense = to_scene_points(source, n_surface, seed)
    voxels = voxelize(dense.xyz)
    pts = sample_scene_points(dense, num_points)
    n = len(pts)
    normals = pts.normals if pts.normals is not None else np.zeros((n, 3), np.float32)
    colors = pts.colors if pts.colors is not None else np.full((n, 3), 0.5, np.float32)
    opacity = pts.opacity if pts.opacity is not None else np.ones(n, np.float32)
    geom = np.concatenate([normals, colors, opacity[:, None], pts.xyz[:, 2:3]], 1).astype(
        np.float32
    )
    sem_table = label_embeddings(pts.label_names, text_encoder)
    return SceneInput(pts.xyz, geom, sem_table, voxels, pts.label, list(pts.label_names))


def save_scene_input(path: str | Path, scene_input: SceneInput) -> Path:
    """Cache a SceneInput as .npz (atomic)."""
    atomic_save_npz(
        path,
        xyz=scene_input.xyz,
        geom=scene_input.geom,
        label_emb=scene_input.label_emb,
        voxels=np.packbits(scene_input.voxels.reshape(-1)),
        voxel_shape=np.array(scene_input.voxels.shape),
        label=scene_input.label,
        label_names=np.array(scene_input.label_names, dtype=np.str_),
    )
    return Path(path)


def load_scene_input(path: str | Path) -> SceneInput:
    try:
        with np.load(path, allow_pickle=False) as d:
            shape = tuple(int(v) for v in d["voxel_shape"])
            vox = np.unpackbits(d["voxels"])[: int(np.prod(shape))].reshape(shape).astype(bool)
            return SceneInput(
                d["xyz"],
                d["geom"],
                d["label_emb"],
                vox,
                d["label"],
                [str(s) for s in d["label_names"]],
            )
    except (OSError, KeyError, ValueError) as exc:
        raise SceneError(
            f"{path} is not a scene-input cache ({exc}); delete it to rebuild"
        ) from exc


def collate_scene_inputs(inputs: list[SceneInput]) -> SceneBatch:
    """Stack scene inputs (padding to the largest point count, masked)."""
    if not inputs:
        raise SceneError("no scenes to batch")
    n = max(s.num_points for s in inputs)
    n_lab = max(len(s.label_names) for s in inputs)
    b = len(inputs)
    du = inputs[0].label_emb.shape[1]
    xyz = torch.zeros(b, n, 3)
    geom = torch.zeros(b, n, GEOM_DIM)
    label = torch.zeros(b, n, dtype=torch.long)
    emb = torch.zeros(b, n_lab, du)
    mask = torch.zeros(b, n, dtype=torch.bool)
    for i, s in enumerate(inputs):
        k = s.num_points
        if s.label_emb.shape[1] != du:
            raise SceneError("scenes in one batch must use the same text encoder for their labels")
        xyz[i, :k] = torch.from_numpy(np.asarray(s.xyz, np.float32))
        geom[i, :k] = torch.from_numpy(np.asarray(s.geom, np.float32))
        label[i, :k] = torch.from_numpy(np.asarray(s.label, np.int64))
        emb[i, : len(s.label_names)] = torch.from_numpy(np.asarray(s.label_emb, np.float32))
        mask[i, :k] = True
    vox = torch.from_numpy(np.stack([s.voxels for s in inputs]).astype(np.float32))
    return SceneBatch(xyz, geom, label, emb, mask, vox)


def cached_scene_input(
    scene: Scene,
    cache_dir: str | Path,
    num_points: int = 1024,
    text_encoder: TextEncoder | None = None,
) -> SceneInput:
    """The scene's input from ``cache_dir`` (built and saved on first use): the data-time cache
    of a dataset (e.g. ``DIR/scene_inputs``). Files are keyed by the scene's content, the point
    count and the text encoder, so equal scenes share one file and nothing goes stale."""
    import hashlib
    import json

    enc_name = getattr(text_encoder, "name", "minilm") if text_encoder is not None else "minilm"
    key = json.dumps([scene.to_dict()["parts"], int(num_points), enc_name], sort_keys=True)
    path = Path(cache_dir) / f"{hashlib.sha1(key.encode()).hexdigest()[:16]}_{num_points}.npz"
    if path.is_file():
        return load_scene_input(path)
    scene_input = prepare_scene_input(scene, num_points, text_encoder)
    save_scene_input(path, scene_input)
    return scene_input
