"""Training data: stage windows of canonical features, with text and object conditions.

:func:`prepare_features` turns a folder of :class:`HOISequence` files (the synthetic dataset or
prepared GRAB) into one cache file per feature variant, computed once:

- ``features/<variant>.npz``: per sequence its (T, D) features (all blocks, see
  :mod:`hoisynth.data.features`), grasp frame, split, texts, object name; the variant names the
  hand model whose PCA basis and skeleton the features use (``openhand_scalar_pca24``);
- ``features/<variant>_<stage><frames>_stats.npz``: per-stage, per-window-length normalisation
  statistics (mean, std over real frames of the training split);
- ``features/bps.npz``: the BPS basis and per-object BPS codes;
- ``features/text_<encoder>.npz``: text embeddings (pooled + packed float16 tokens).

:class:`HOIStageDataset` serves fixed-length windows of one *stage*:

- ``"grasp"``: frames 0 .. grasp frame (the approach), hands-only blocks, ``grasp_frames`` long;
- ``"full"``: the whole sequence (grasp then interaction), all blocks, ``full_frames`` long.

Shorter windows are padded at the end (``frame_mask`` False there); longer ones are cropped
(the grasp window keeps its last frames, which end at the grasp).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch
from torch.utils.data import Dataset

from hoisynth._io import atomic_save_npz
from hoisynth.data.features import FeatureCodec, FeatureConfig
from hoisynth.data.index import DatasetIndex
from hoisynth.data.sequence import HOISequence
from hoisynth.errors import HoisynthError

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel


class TextEncoderLike(Protocol):
    """What the feature preparation needs of a text encoder (a :class:`hoisynth.text.TextEncoder`;
    the text layer sits above this one, so the data layer names only the interface)."""

    name: str

    def encode(self, texts: list[str]) -> Any: ...


TEXT_LEVEL_WEIGHTS = {"detailed": 0.6, "simple": 0.2, "grasp": 0.2}


@dataclass(frozen=True)
class StageConfig:
    """Which window of which feature variant a model is trained on."""

    stage: str = "full"  # "grasp" or "full"
    grasp_frames: int = 50
    full_frames: int = 200
    distance_mode: str = "scalar"
    num_pca_comps: int = 24
    hand_model: str = "openhand"

    @property
    def length(self) -> int:
        return self.grasp_frames if self.stage == "grasp" else self.full_frames

    def feature_config(self) -> FeatureConfig:
        return FeatureConfig(
            distance_mode=self.distance_mode,  # type: ignore[arg-type]
            num_pca_comps=self.num_pca_comps,
            include_object=self.stage != "grasp",
        )

    @property
    def variant(self) -> str:
        """Name of the feature cache: hand model, distance mode and PCA size."""
        return f"{self.hand_model}_{self.distance_mode}_pca{self.num_pca_comps}"


def hands_only_columns(config: FeatureConfig) -> np.ndarray:
    """Column ids of the full-variant features that form the hands-only (grasp) variant."""
    full = FeatureConfig(config.distance_mode, config.num_pca_comps, include_object=True)
    return np.arange(full.object_dim, full.dim)


_FEATURE_WORKER: dict[str, object] = {}


def _feature_worker_init(
    config: FeatureConfig, hand_name: str, mano_dir: str | None, hand_model: HandModel | None
) -> None:
    from hoisynth import hands

    torch.set_num_threads(1)
    hand = hand_model if hand_model is not None else hands.create(hand_name, mano_dir)
    _FEATURE_WORKER.update(codec=FeatureCodec(hand, config), meshes={})


def _feature_worker(path: str) -> tuple[np.ndarray, int, str, str]:
    from hoisynth.geometry.mesh import ObjectMesh

    seq = HOISequence.load(path)
    meshes: dict = _FEATURE_WORKER["meshes"]  # type: ignore[assignment]
    if seq.object_name not in meshes:
        meshes[seq.object_name] = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    mesh = meshes[seq.object_name]
    features = _FEATURE_WORKER["codec"].encode(seq, mesh)  # type: ignore[attr-defined]
    grasp = int(seq.labels.get("grasp_frame", 0))
    return features, grasp, json.dumps(seq.texts), seq.object_name


def check_hand_model(index: DatasetIndex, name: str, directory: Path) -> None:
    """One-line error when a dataset's sequences are for another hand model than ``name``."""
    if index.hand_model != name:
        raise HoisynthError(
            f"the sequences in {directory} are for the {index.hand_model!r} hand model, not "
            f"{name!r}; pass --hand-model {index.hand_model} (or data.hand_model="
            f"{index.hand_model})"
        )


def prepare_features(
    directory: str | Path,
    stage: StageConfig | None = None,
    hand_model: HandModel | None = None,
    text_encoder: TextEncoderLike | None = None,
    progress: bool = True,
    workers: int = 1,
    mano_dir: str | Path | None = None,
) -> Path:
    """Compute (or reuse) the feature, BPS and text caches of a dataset folder.

    The features use ``stage.hand_model`` (it must be the dataset's, see its index): the given
    ``hand_model``, else one built by name (MANO from ``mano_dir`` or ``$HOISYNTH_MANO_DIR``).
    """
    from tqdm import tqdm

    from hoisynth.geometry.bps import BPSBasis
    from hoisynth.geometry.mesh import ObjectMesh

    directory = Path(directory)
    stage = stage or StageConfig()
    index = DatasetIndex.read(directory)
    check_hand_model(index, stage.hand_model, directory)
    if hand_model is not None and hand_model.name != stage.hand_model:
        raise HoisynthError(
            f"prepare_features got a {hand_model.name!r} hand model for {stage.hand_model!r} "
            "features; pass the dataset's hand model"
        )
    records = index.sequences
    cache = directory / "features"
    feat_path = cache / f"{stage.variant}.npz"
    if feat_path.is_file() and (cache / "bps.npz").is_file():
        return feat_path
    name, where = stage.hand_model, None if mano_dir is None else str(mano_dir)
    if hand_model is None:  # built here so a missing MANO folder fails before any work
        from hoisynth import hands

        hand_model = hands.create(name, where)
    full_cfg = FeatureConfig(stage.distance_mode, stage.num_pca_comps, include_object=True)  # type: ignore[arg-type]
    basis = BPSBasis.create(num_points=1024, seed=0)
    files = [str(directory / rec.file) for rec in records]
    if workers > 1 and len(files) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(
            workers, _feature_worker_init, (full_cfg, name, where, None)
        ) as pool:
            rows = list(
                tqdm(
                    pool.imap(_feature_worker, files, chunksize=8),
                    total=len(files),
                    desc="features",
                    unit="seq",
                    disable=not progress,
                )
            )
    else:
        _feature_worker_init(full_cfg, name, where, hand_model)
        rows = [
            _feature_worker(f)
            for f in tqdm(files, desc="features", unit="seq", disable=not progress)
        ]
    features = [r[0] for r in rows]
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in features])])
    grasp_frames = [r[1] for r in rows]
    texts = [r[2] for r in rows]
    objects = [r[3] for r in rows]
    splits = [rec.split for rec in records]
    bps_codes: dict[str, np.ndarray] = {}
    for path, name in zip(files, objects, strict=True):
        if name not in bps_codes:
            seq = HOISequence.load(path)
            mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
            bps_codes[name] = basis.encode(mesh).astype(np.float32)
    atomic_save_npz(
        feat_path,
        features=np.concatenate(features).astype(np.float32),
        offsets=np.array(offsets, np.int64),
        grasp_frame=np.array(grasp_frames, np.int64),
        texts=np.array(texts),
        object_name=np.array(objects),
        split=np.array(splits),
        files=np.array([r.file for r in records]),
        feature_config=np.array(json.dumps(asdict(full_cfg))),
    )
    names = sorted(bps_codes)
    atomic_save_npz(
        cache / "bps.npz",
        basis=np.asarray(basis.points, np.float64),
        radius=np.array(basis.radius),
        names=np.array(names),
        codes=np.stack([bps_codes[n] for n in names]),
    )
    if text_encoder is not None:
        prepare_text_cache(directory, text_encoder)
    return feat_path


def prepare_text_cache(
    directory: str | Path, encoder: TextEncoderLike, batch_size: int = 64
) -> Path:
    """Embed every distinct text of a prepared dataset once (pooled + packed fp16 tokens)."""
    from tqdm import tqdm

    directory = Path(directory)
    feats = sorted((directory / "features").glob("*_pca*.npz"))
    if not feats:
        raise HoisynthError(f"{directory} has no feature cache; run prepare_features first")
    with np.load(feats[0], allow_pickle=False) as z:
        all_texts = sorted(
            {t for s in z["texts"] for lvl in json.loads(str(s)).values() for t in lvl}
        )
    pooled, packed, lengths = [], [], []
    for i in tqdm(range(0, len(all_texts), batch_size), desc="texts", disable=False):
        emb = encoder.encode(all_texts[i : i + batch_size])
        pooled.append(emb.pooled.numpy())
        for row in range(emb.tokens.shape[0]):
            real = emb.tokens[row][emb.mask[row]]
            packed.append(real.numpy().astype(np.float16))
            lengths.append(len(real))
    path = directory / "features" / f"text_{encoder.name}.npz"
    atomic_save_npz(
        path,
        texts=np.array(all_texts),
        pooled=np.concatenate(pooled).astype(np.float32),
        tokens=np.concatenate(packed),
        lengths=np.array(lengths, np.int64),
        encoder=np.array(encoder.name),
    )
    return path


class TextTable:
    """Text embeddings of a dataset, looked up by sentence."""

    def __init__(self, path: Path, max_tokens: int = 64) -> None:
        with np.load(path, allow_pickle=False) as z:
            self.texts = [str(t) for t in z["texts"]]
            self.pooled = torch.as_tensor(z["pooled"])
            self.tokens = torch.as_tensor(z["tokens"])
            lengths = z["lengths"]
        self.offsets = np.concatenate([[0], np.cumsum(lengths)])
        self.row = {t: i for i, t in enumerate(self.texts)}
        self.max_tokens = max_tokens
        self.dim = int(self.pooled.shape[1])

    def get(self, text: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(tokens (L, D), mask (L,), pooled (D,)) with L = ``max_tokens``."""
        i = self.row[text]
        real = self.tokens[self.offsets[i] : self.offsets[i + 1]][: self.max_tokens].float()
        tokens = torch.zeros(self.max_tokens, self.dim)
        tokens[: len(real)] = real
        mask = torch.zeros(self.max_tokens, dtype=torch.bool)
        mask[: len(real)] = True
        return tokens, mask, self.pooled[i]


class HOIStageDataset(Dataset):
    """Normalised stage windows with their conditions (see the module docstring).

    Items are dicts: ``x`` (L, D) normalised features, ``frame_mask`` (L,) bool, ``object_code``
    (1024,), ``text_pooled`` (Dt,), ``text_tokens`` (Lt, Dt), ``text_mask`` (Lt,), ``index``.
    """

    def __init__(
        self,
        directory: str | Path,
        stage: StageConfig,
        split: str = "train",
        text_encoder_name: str = "minilm",
        seed: int = 0,
        text_code: Callable[[str], np.ndarray] | None = None,
    ) -> None:
        directory = Path(directory)
        #: ``text -> vector`` given as ``extra`` with each item's text (the prompt code of
        #: :mod:`hoisynth.text.prompt_code` when trained with ``data.options.text_codes``)
        self.text_code = text_code
        self.stage = stage
        self.feature_config = stage.feature_config()
        feat_path = directory / "features" / f"{stage.variant}.npz"
        if not feat_path.is_file():
            raise HoisynthError(
                f"{feat_path} is missing; run `hoisynth data features {directory}` first"
            )
        with np.load(feat_path, allow_pickle=False) as z:
            self._all = z["features"]
            self._offsets = z["offsets"]
            self._grasp = z["grasp_frame"]
            self._texts = [json.loads(str(t)) for t in z["texts"]]
            self._objects = [str(o) for o in z["object_name"]]
            splits = z["split"]
        self.indices = np.flatnonzero(splits == split)
        if len(self.indices) == 0:
            raise HoisynthError(f"{directory} has no {split!r} sequences")
        with np.load(directory / "features" / "bps.npz", allow_pickle=False) as z:
            self.bps = {
                str(n): torch.as_tensor(c) for n, c in zip(z["names"], z["codes"], strict=True)
            }
        text_path = directory / "features" / f"text_{text_encoder_name}.npz"
        self.text_table = TextTable(text_path) if text_path.is_file() else None
        if self.text_table is not None:  # text-conditioned: sequences without a text sit out
            with_text = [
                i for i in self.indices if any(self._texts[i].get(lv) for lv in TEXT_LEVEL_WEIGHTS)
            ]
            if not with_text:
                raise HoisynthError(
                    f"no {split!r} sequence of {directory} has a text; prepare GRAB with "
                    "--annotations (DiffH2O's texts)"
                )
            self.indices = np.asarray(with_text, dtype=self.indices.dtype)
        self.columns = (
            hands_only_columns(self.feature_config)
            if stage.stage == "grasp"
            else np.arange(self.feature_config.dim)
        )
        # Keyed by the window length too: statistics over 16-frame windows differ from 50-frame ones.
        stats_path = (
            directory / "features" / f"{stage.variant}_{stage.stage}{stage.length}_stats.npz"
        )
        if stats_path.is_file():
            with np.load(stats_path) as z:
                self.mean, self.std = z["mean"], z["std"]
        else:
            self.mean, self.std = self._compute_stats(splits == "train")
            atomic_save_npz(stats_path, mean=self.mean, std=self.std)
        self.seed = seed
        fps = DatasetIndex.read(directory).fps
        self.fps = 20.0 if fps is None else float(fps)

    def data_info(self) -> dict[str, object]:
        """What a checkpoint must remember to sample: normalisation and typical lengths."""
        lengths = np.diff(self._offsets)[self.indices]
        grasp = self._grasp[self.indices] + 1
        return {
            "fps": self.fps,
            "hand_model": self.stage.hand_model,
            "normalization": {
                "mean": self.mean.tolist(),
                "std": self.std.tolist(),
                "median_frames": int(np.median(np.minimum(lengths, self.stage.full_frames))),
                "median_grasp_frames": int(np.median(np.minimum(grasp, self.stage.grasp_frames))),
                "stage": self.stage.stage,
                "variant": self.stage.variant,
            },
        }

    def _window(self, i: int) -> np.ndarray:
        f = self._all[self._offsets[i] : self._offsets[i + 1]][:, self.columns]
        if self.stage.stage == "grasp":
            g = int(self._grasp[i])
            f = f[: g + 1][-self.stage.grasp_frames :]
        return f[: self.stage.length]

    def _compute_stats(self, train_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = np.flatnonzero(train_rows)
        data = np.concatenate([self._window(i) for i in rows])
        mean = data.mean(0)
        # Floor the std so near-constant columns (e.g. a static object in the grasp stage)
        # don't blow up; 1 mm / 1e-3 rad scale.
        std = np.maximum(data.std(0), 1e-3)
        return mean.astype(np.float32), std.astype(np.float32)

    def normalize(self, x: np.ndarray | torch.Tensor) -> torch.Tensor:
        return (torch.as_tensor(x) - torch.as_tensor(self.mean)) / torch.as_tensor(self.std)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.as_tensor(self.std, dtype=x.dtype) + torch.as_tensor(
            self.mean, dtype=x.dtype
        )

    def __len__(self) -> int:
        return len(self.indices)

    def texts_of(self, item: int) -> dict[str, list[str]]:
        return self._texts[int(self.indices[item])]

    #: The trainer's sampler passes ``item + epoch * len(self)`` so captions vary per epoch.
    epoch_indexed = True

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        epoch, item = divmod(int(item), len(self.indices))
        i = int(self.indices[item])
        window = self._window(i)
        length = self.stage.length
        x = torch.zeros(length, len(self.columns))
        x[: len(window)] = self.normalize(window)
        mask = torch.zeros(length, dtype=torch.bool)
        mask[: len(window)] = True
        out = {
            "x": x,
            "frame_mask": mask,
            "object_code": self.bps[self._objects[i]],
            "index": torch.tensor(i),
        }
        if self.text_table is not None:
            # Pick a sentence deterministically per (item, epoch) so training is reproducible.
            rng = np.random.default_rng([self.seed, epoch, i])
            texts = self._texts[i]
            levels = [lvl for lvl in TEXT_LEVEL_WEIGHTS if texts.get(lvl)]
            weights = np.array([TEXT_LEVEL_WEIGHTS[lvl] for lvl in levels])
            level = levels[int(rng.choice(len(levels), p=weights / weights.sum()))]
            text = texts[level][int(rng.integers(len(texts[level])))]
            tokens, tmask, pooled = self.text_table.get(text)
            out.update(text_tokens=tokens, text_mask=tmask, text_pooled=pooled)
            if self.text_code is not None:
                out["extra"] = torch.as_tensor(self.text_code(text))
        return out
