"""Training a scene-conditioned stage: the data source, the network, fine-tuning and resuming.

``train_scene_stage(data, out, encoder="pointnet", init_from=STAGE)`` fine-tunes a stage model on
a scene data set (``hoisynth data synth --scenes``) with a scene encoder added:

- **data** (:class:`SceneStageDataset`, data source ``"scene_folder"``): the stage windows of
  :class:`~hoisynth.data.dataset.HOIStageDataset` and, per item, the input of the scene the
  sequence was made in (``metadata["scene"]``, moved as :func:`object_centred_scene` says),
  built once and cached on disk with
  :func:`~hoisynth.scene.features.cached_scene_input` (``DIR/scene_inputs`` by default); the
  collate function batches them into a :class:`~hoisynth.scene.features.SceneBatch` under
  ``batch["scene"]``, which the trainer hands to ``net.bind``. When ``data.normalization`` is
  set (a fine-tune: the starting model's statistics) the windows are normalised with it, so the
  starting model sees the data as it was trained to.
- **network**: :class:`~hoisynth.scene.model.SceneDiT` with the starting model's DiT sizes, the
  scene as the AdaLN vector only (``tokens=False``) and the scene projection at zero, so step 0
  is exactly the starting model (:meth:`~hoisynth.scene.model.SceneDiT.load_init_weights`).
  ``encoder="none"`` gives the control: the same DiT, data, steps and seed without the scene.
- **resume**: ``train_scene_stage(..., resume=True)`` rebuilds the network from the run's
  checkpoint (its ``backbone_spec``) and continues exactly, as ``hoisynth train --resume`` does.

:func:`export_scene_model` writes a model folder for ``hoisynth generate --checkpoint``: the
starting model's grasp stage, BPS basis and ``model.json`` with the trained full stage.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from hoisynth.errors import HoisynthError
from hoisynth.scene.features import SceneInput, cached_scene_input, collate_scene_inputs
from hoisynth.scene.format import Scene

SOURCE = "scene_folder"


def object_centred_scene(scene: Scene, seq: Any) -> Scene:
    """The scene as generation sees it: moved so that the object stands where the pipeline puts
    it (``HOIPipeline.object_position``) at the sequence's grasp frame. The features give
    positions relative to that place (:mod:`hoisynth.data.features`), so the scene must be too;
    a generated sequence then lies in the frame of the scene it was given."""
    from hoisynth.pipeline.core import HOIPipeline

    g = int(seq.labels.get("grasp_frame", 0)) if seq.labels else 0
    start = np.asarray(seq.object_transl[min(g, seq.num_frames - 1)], np.float64)
    offset = np.asarray(HOIPipeline.object_position, np.float64) - start
    offset[2] = 0.0  # the table stays at z = 0
    return scene.translated(offset)


class SceneStageDataset(Dataset):
    """A stage dataset of a scene data set, each item with its scene's input (``"scene"``)."""

    epoch_indexed = True

    def __init__(
        self,
        inner: Dataset,
        directory: str | Path,
        cache_dir: str | Path | None = None,
        num_points: int = 1024,
        normalization: dict[str, Any] | None = None,
        progress: bool = True,
    ) -> None:
        from tqdm import tqdm

        from hoisynth.data.index import DatasetIndex
        from hoisynth.data.sequence import HOISequence

        self.inner = inner
        directory = Path(directory)
        if normalization is not None and "mean" in normalization:
            mean = np.asarray(normalization["mean"], np.float32)
            std = np.asarray(normalization["std"], np.float32)
            if mean.shape != np.shape(inner.mean):
                raise HoisynthError(
                    f"data.normalization has {mean.size} features but the data {np.size(inner.mean)}; "
                    "use the starting model's feature variant"
                )
            inner.mean, inner.std = mean, std
        self.normalization = normalization
        records = DatasetIndex.read(directory).sequences
        cache = Path(cache_dir) if cache_dir else directory / "scene_inputs"
        rows = [int(i) for i in inner.indices]
        self.scenes: dict[int, SceneInput] = {}
        missing = []
        for i in tqdm(rows, desc="scene inputs", unit="seq", disable=not progress):
            seq = HOISequence.load(directory / records[i].file)
            if "scene" not in seq.metadata:
                missing.append(records[i].file)
                continue
            scene = object_centred_scene(Scene.from_dict(seq.metadata["scene"]), seq)
            self.scenes[i] = cached_scene_input(scene, cache, num_points)
        if missing:
            raise HoisynthError(
                f"{len(missing)} sequences of {directory} have no scene (e.g. {missing[0]}); "
                "make the data with `hoisynth data synth --scenes`"
            )

    def __len__(self) -> int:
        return len(self.inner)

    def data_info(self) -> dict[str, Any]:
        info = dict(self.inner.data_info())
        if self.normalization is not None:
            info["normalization"] = self.normalization
        return info

    def __getitem__(self, item: int) -> dict[str, Any]:
        out = dict(self.inner[item])
        out["scene"] = self.scenes[int(out["index"])]
        return out

    @staticmethod
    def collate(items: list[dict[str, Any]]) -> dict[str, Any]:
        from hoisynth.training.data import collate_dicts

        scenes = [it["scene"] for it in items]
        batch = collate_dicts([{k: v for k, v in it.items() if k != "scene"} for it in items])
        batch["scene"] = collate_scene_inputs(scenes)
        return batch


def scene_folder_source(data_config: Any) -> SceneStageDataset:
    """Data source ``"scene_folder"``: the ``"folder"`` source's stage windows with scenes;
    ``options``: ``scene_cache`` (default ``DIR/scene_inputs``), ``scene_points`` (1024)."""
    from dataclasses import replace

    from hoisynth.training.data import build_dataset

    inner = build_dataset(replace(data_config, source="folder"))
    opts = data_config.options or {}
    return SceneStageDataset(
        inner,
        data_config.path,
        opts.get("scene_cache"),
        int(opts.get("scene_points", 1024)),
        data_config.normalization,
    )


def register() -> None:
    from hoisynth.training.data import register_data_source

    register_data_source(SOURCE, scene_folder_source)


register()


def build_scene_network(
    config: Any, encoder: str = "pointnet", tokens: bool = False
) -> torch.nn.Module:
    """The :class:`~hoisynth.scene.model.SceneDiT` of a train config (a DiT backbone)."""
    from hoisynth.models.registry import PRESETS
    from hoisynth.scene.encoders import build_scene_encoder
    from hoisynth.scene.model import SceneDiT
    from hoisynth.training.config import data_dims

    kind, preset = PRESETS.get(config.backbone, (None, {}))
    if kind != "dit":
        raise HoisynthError(
            f"a scene model needs a DiT backbone, not {config.backbone!r}; use e.g. dit-tiny"
        )
    from hoisynth.models.dit import DiTConfig

    dit = DiTConfig(**{**preset, **data_dims(config), **config.backbone_overrides})
    return SceneDiT(dit, build_scene_encoder(encoder), tokens=tokens)


def scene_train_config(
    data: str | Path,
    out: str | Path,
    init_from: str | Path,
    overrides: list[str] | tuple[str, ...] = (),
) -> Any:
    """The fine-tune's config: the starting stage's saved config (sizes, process, data variant,
    its normalisation) on the ``scene_folder`` source of ``data``, then ``overrides``."""
    from hoisynth.training.checkpoint import read_checkpoint_config, resolve_checkpoint
    from hoisynth.training.config import TrainConfig

    meta = read_checkpoint_config(resolve_checkpoint(init_from))
    cfg = TrainConfig.from_dict(meta["train_config"])
    options = {**cfg.data.options, "feature_workers": 1}
    cfg = cfg.with_overrides(
        {
            "data.source": SOURCE,
            "data.path": str(data),
            "data.split": "train",
            "data.options": options,
            "init_from": str(init_from),
            "out_dir": str(out),
            "name": f"scene-{cfg.name}",
        }
    )
    return cfg.with_overrides(list(overrides)) if overrides else cfg


def train_scene_stage(
    data: str | Path | None,
    out: str | Path,
    encoder: str = "pointnet",
    init_from: str | Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    resume: bool = False,
    stop_at: int | None = None,
) -> Any:
    """Fine-tune (or, with ``resume``, continue) a scene-conditioned stage; see the module
    docstring. Returns the trainer's :class:`~hoisynth.training.trainer.TrainResult`."""
    from hoisynth.scene.model import SceneDiT
    from hoisynth.training.checkpoint import read_checkpoint_config, resolve_checkpoint
    from hoisynth.training.config import TrainConfig
    from hoisynth.training.trainer import train

    out = Path(out)
    if resume:
        meta = read_checkpoint_config(resolve_checkpoint(out))
        cfg = TrainConfig.from_dict(meta["train_config"])
        cfg = cfg.with_overrides(list(overrides)) if overrides else cfg
        net = SceneDiT.from_spec(meta["backbone_spec"])
    else:
        if init_from is None or data is None:
            raise HoisynthError("a new scene run needs --data DIR and --init-from STAGE")
        cfg = scene_train_config(data, out, init_from, overrides)
        net = build_scene_network(cfg, encoder)
    if cfg.num_threads > 0:
        torch.set_num_threads(int(cfg.num_threads))
    return train(cfg, resume=resume, network=net, stop_at=stop_at)


def export_scene_model(run: str | Path, base: str | Path, dest: str | Path) -> Path:
    """A model folder: ``base``'s grasp stage, ``bps.npz`` and ``model.json`` with the full
    stage of the scene run ``run`` (its latest checkpoint: EMA weights + config)."""
    from hoisynth.pipeline.core import DEFAULT_MODEL_DIR
    from hoisynth.training.checkpoint import resolve_checkpoint
    from hoisynth.training.two_stage import write_model_folder

    base = Path(DEFAULT_MODEL_DIR) if str(base) == "default" else Path(base)
    ckpt = resolve_checkpoint(run)
    meta = json.loads((base / "model.json").read_text()) if (base / "model.json").is_file() else {}
    meta.update(scene_run=str(run), scene_checkpoint=ckpt.name)
    stages = {"grasp": resolve_checkpoint(base / "grasp"), "full": ckpt}
    return write_model_folder(dest, stages, base / "bps.npz", meta)
