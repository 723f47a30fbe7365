"""Action-recognition evaluator: the feature extractor of AR, FID, KID, DIV and MM.

DiffH2O (supplementary B.3) trains "a standard RNN action recognition classifier" and uses its
last layer as the motion feature (Guo et al. 2020). :class:`ActionRecognizer` is such a network:
per-frame features -> input normalisation -> linear + GELU -> GRU over the valid frames -> the
last hidden state and the mean over frames -> MLP -> the **embedding** (``embed_dim``, the feature
of :mod:`hoisynth.eval.feature_metrics`) -> linear classifier over the action classes.

Per-frame features (:func:`recognition_features`), metres; ``T`` frames:

- ``"hands"`` (D = 126): the 21 keypoints (order of ``hands.model_data``) of the right then the
  left hand, minus the object's position on the first frame, so a motion translated on the table
  gives the same features. An absent hand (``present`` false) is zeros.
- ``"hands_object"`` (D = 135): the same, then the object translation relative to its first frame
  (3) and the object rotation relative to its first frame, ``R_t R_0^T``, as 6D (6; first two
  columns), so the object's initial yaw does not matter.

Sequences are resampled to ``config.fps`` (``HOISequence.downsample``) and cut to the first
``config.max_frames`` frames before featurisation.

Saved recognizers are two files (written atomically, no pickles): ``NAME.safetensors`` with the
weights and the normalisation buffers ``feat_mean`` / ``feat_std``, and ``NAME.json`` with the
format version, :class:`RecognizerConfig`, class names, the weights' SHA-256 (so a weights file
that does not belong to its sidecar is caught) and the training accuracies. A path without the
``.safetensors`` suffix is a folder holding ``recognizer.safetensors`` + ``recognizer.json``.
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from hoisynth._io import read_json
from hoisynth.data.index import DatasetIndex, DatasetIndexError, IndexRecord
from hoisynth.data.sequence import SIDES, HOISequence
from hoisynth.errors import CheckpointError, EvaluationError, TrainingConfigError
from hoisynth.eval._weights import save_with_sidecar, weight_paths
from hoisynth.geometry import rotations
from hoisynth.hands import HandModelSet

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

__all__ = [
    "VARIANTS",
    "DEFAULT_RECOGNIZER",
    "ActionRecognizer",
    "RecognitionAccuracy",
    "RecognizerConfig",
    "RecognizerOutput",
    "TrainedRecognizer",
    "class_indices",
    "embed_sequences",
    "evaluate_recognizer",
    "feature_dim",
    "load_recognizer",
    "pad_features",
    "prepare_sequence",
    "recognition_features",
    "recognizer_paths",
    "save_recognizer",
    "train_recognizer",
]

VARIANTS: tuple[str, ...] = ("hands", "hands_object")
FORMAT = "hoisynth-action-recognizer"
FORMAT_VERSION = 1
#: The shipped recognizer (``"default"`` in the CLI and the benchmark).
DEFAULT_RECOGNIZER = Path(__file__).resolve().parents[1] / "assets" / "recognizers" / "hands_object"
_NUM_KEYPOINTS = 21
_HANDS_DIM = len(SIDES) * _NUM_KEYPOINTS * 3
_OBJECT_DIM = 3 + 6
#: Smallest feature std used for normalisation (constant columns are left unscaled).
_MIN_STD = 1e-3


def feature_dim(variant: str) -> int:
    """D of :func:`recognition_features` for ``variant`` (126 or 135)."""
    _check_variant(variant)
    return _HANDS_DIM + (_OBJECT_DIM if variant == "hands_object" else 0)


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise EvaluationError(
            f"unknown recognizer variant {variant!r}; use one of {', '.join(VARIANTS)}"
        )


@functools.lru_cache(maxsize=1)
def _default_hands() -> HandModelSet:
    return HandModelSet(flat_hand_mean=False)


def _hand_for(seq: HOISequence, hand_model: HandModel | HandModelSet | None) -> HandModel:
    """The model that poses ``seq``: the one given, else the sequence's own (by name)."""
    if hand_model is None:
        return _default_hands().for_sequence(seq)
    if isinstance(hand_model, HandModelSet):
        return hand_model.for_sequence(seq)
    return hand_model


# ---------------------------------------------------------------------------- features
def recognition_features(
    seq: HOISequence,
    hand_model: HandModel | HandModelSet | None = None,
    variant: str = "hands",
) -> np.ndarray:
    """(T, D) float32 per-frame features of ``seq`` (layout in the module docstring).

    Args:
        seq: the motion, any fps (not resampled here).
        hand_model: poses the hands: a model, a :class:`~hoisynth.hands.HandModelSet`, or None
            for the sequence's own model (MANO from ``$HOISYNTH_MANO_DIR``).
        variant: ``"hands"`` or ``"hands_object"``.
    """
    _check_variant(variant)
    hand_model = _hand_for(seq, hand_model)
    t = seq.num_frames
    origin = np.asarray(seq.object_transl[0], np.float64)
    outputs = seq.hand_outputs(hand_model, keypoints_only=True)
    blocks = []
    for side in SIDES:
        if side in outputs:
            joints = outputs[side].joints.detach().cpu().double().numpy()
            blocks.append((joints - origin).reshape(t, _NUM_KEYPOINTS * 3))
        else:
            blocks.append(np.zeros((t, _NUM_KEYPOINTS * 3)))
    if variant == "hands_object":
        transl = np.asarray(seq.object_transl, np.float64) - origin
        rot = seq.object_rotations()
        relative = np.einsum("tij,kj->tik", rot, rot[0])  # R_t R_0^T
        blocks += [transl, rotations.matrix_to_rotation_6d(torch.from_numpy(relative)).numpy()]
    return np.concatenate(blocks, axis=1).astype(np.float32)


# ---------------------------------------------------------------------------- config / network
def check_positive_ints(config: object, names: Iterable[str]) -> None:
    """Raise :class:`TrainingConfigError` at the first of ``names`` of ``config`` that is not a
    positive integer (the settings check of the recognizer's and the evaluator's configs)."""
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise TrainingConfigError(f"{name} must be a positive integer, got {value!r}")


def check_ranges(config: object, checks: dict[str, bool], what: str) -> None:
    """Raise :class:`TrainingConfigError` at the first setting whose check is False."""
    for name, ok in checks.items():
        if not ok:
            raise TrainingConfigError(
                f"{what} setting {name}={getattr(config, name)!r} is out of range; see "
                f"{type(config).__name__}'s docstring"
            )


@dataclass
class RecognizerConfig:
    """Network, preprocessing and training settings of the action recognizer.

    Attributes:
        variant: per-frame features, ``"hands"`` or ``"hands_object"``.
        hidden: GRU width; layers: GRU layers; embed_dim: E, the embedding size.
        dropout: dropout between GRU layers and before the classifier.
        fps: sequences are resampled to this rate (frames per second).
        max_frames: the first ``max_frames`` frames (after resampling) are used.
        epochs, lr, weight_decay, batch_size: AdamW training with a cosine learning rate.
        crop_min: training crops keep a random fraction in ``[crop_min, 1]`` of the frames
            (1 disables cropping).
        noise_std: Gaussian noise added to the normalised training features.
        val_fraction: share of the training records held out to report a validation accuracy.
        seed: seeds the initialisation, the shuffling, the augmentation and the hold-out.
    """

    variant: str = "hands"
    hidden: int = 128
    layers: int = 2
    embed_dim: int = 64
    dropout: float = 0.1
    fps: float = 10.0
    max_frames: int = 200
    epochs: int = 20
    lr: float = 2e-3
    weight_decay: float = 1e-2
    batch_size: int = 32
    crop_min: float = 0.8
    noise_std: float = 0.02
    val_fraction: float = 0.1
    seed: int = 0

    def validate(self) -> None:
        """Raise :class:`TrainingConfigError` naming the first bad setting."""
        if self.variant not in VARIANTS:
            raise TrainingConfigError(
                f"unknown recognizer variant {self.variant!r}; use one of {', '.join(VARIANTS)}"
            )
        check_positive_ints(
            self, ("hidden", "layers", "embed_dim", "max_frames", "epochs", "batch_size")
        )
        checks = {
            "dropout": 0 <= self.dropout < 1,
            "fps": self.fps > 0 and math.isfinite(self.fps),
            "lr": self.lr > 0,
            "weight_decay": self.weight_decay >= 0,
            "crop_min": 0 < self.crop_min <= 1,
            "noise_std": self.noise_std >= 0,
            "val_fraction": 0 <= self.val_fraction < 1,
        }
        check_ranges(self, checks, "recognizer")

    @property
    def feature_dim(self) -> int:
        return feature_dim(self.variant)


@dataclass
class RecognizerOutput:
    """Outputs for B sequences: ``embedding`` (B, E) and ``logits`` (B, C)."""

    embedding: torch.Tensor
    logits: torch.Tensor


class ActionRecognizer(nn.Module):
    """GRU action classifier whose penultimate layer is the evaluation embedding.

    Args:
        config: the network settings (``variant`` fixes the input size D).
        classes: the C action names, in logit order.
    """

    def __init__(self, config: RecognizerConfig, classes: Sequence[str]) -> None:
        super().__init__()
        config.validate()
        if len(classes) < 2 or len(set(classes)) != len(classes):
            raise TrainingConfigError(
                f"the recognizer needs at least 2 distinct action classes, got {list(classes)}"
            )
        self.config = config
        self.classes = [str(c) for c in classes]
        self.info: dict[str, Any] = {}  # training info from the sidecar (see load_recognizer)
        d, h = config.feature_dim, config.hidden
        self.register_buffer("feat_mean", torch.zeros(d))
        self.register_buffer("feat_std", torch.ones(d))
        self.input_proj = nn.Linear(d, h)
        self.gru = nn.GRU(
            h,
            h,
            num_layers=config.layers,
            batch_first=True,
            dropout=config.dropout if config.layers > 1 else 0.0,
        )
        # Last state + mean over frames: the mean keeps early frames (the approach) in view.
        self.embed_head = nn.Sequential(
            nn.Linear(2 * h, h), nn.GELU(), nn.Linear(h, config.embed_dim)
        )
        self.dropout = nn.Dropout(config.dropout)
        self.classifier = nn.Linear(config.embed_dim, len(self.classes))

    def forward(self, x: torch.Tensor, lengths: torch.Tensor) -> RecognizerOutput:
        """Embed and classify padded feature sequences.

        Args:
            x: (B, T, D) raw (unnormalised) features; frames at and after ``lengths[b]`` are
                padding and ignored.
            lengths: (B,) integer valid lengths in ``[1, T]``.
        """
        d = self.feat_mean.shape[0]
        if x.ndim != 3 or x.shape[-1] != d:
            raise EvaluationError(
                f"recognizer input must be (B, T, {d}) features of variant "
                f"{self.config.variant!r}, got {tuple(x.shape)}"
            )
        lengths = torch.as_tensor(lengths, dtype=torch.int64).cpu()
        if lengths.shape != (x.shape[0],) or lengths.min() < 1 or lengths.max() > x.shape[1]:
            raise EvaluationError(
                f"lengths must be (B,) = ({x.shape[0]},) integers in [1, {x.shape[1]}], got "
                f"{lengths.tolist()}"
            )
        z = F.gelu(self.input_proj((x - self.feat_mean) / self.feat_std))
        packed = pack_padded_sequence(z, lengths, batch_first=True, enforce_sorted=False)
        out, last = self.gru(packed)
        out, _ = pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
        mask = torch.arange(x.shape[1])[None, :] < lengths[:, None]
        mask = mask.to(out.device, out.dtype)[..., None]
        mean = (out * mask).sum(1) / lengths.to(out.device, out.dtype)[:, None]
        embedding = self.embed_head(torch.cat((last[-1], mean), dim=-1))
        return RecognizerOutput(embedding, self.classifier(self.dropout(embedding)))


def prepare_sequence(
    seq: HOISequence,
    config: RecognizerConfig,
    hand_model: HandModel | HandModelSet | None = None,
) -> np.ndarray:
    """(T', D) recognizer input of ``seq``: resampled to ``config.fps``, cut to ``max_frames``."""
    if seq.fps < config.fps * (1 - 1e-6):
        raise EvaluationError(
            f"sequence {seq.object_name!r} has {seq.fps:g} fps, below the recognizer's "
            f"{config.fps:g}; generate at >= {config.fps:g} fps or train a recognizer at that rate"
        )
    if seq.fps > config.fps * (1 + 1e-6):
        seq = seq.downsample(config.fps)
    if seq.num_frames > config.max_frames:
        seq = seq.slice(0, config.max_frames)
    return recognition_features(seq, hand_model, config.variant)


def pad_features(batch: Sequence[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, T_max, D) zero-padded float features of (T_i, D) arrays and their (B,) lengths (the
    input of the packed GRUs of the recognizer and the motion-text evaluator)."""
    lengths = torch.tensor([len(f) for f in batch], dtype=torch.int64)
    x = torch.zeros(len(batch), int(lengths.max()), batch[0].shape[1])
    for i, f in enumerate(batch):
        x[i, : len(f)] = torch.from_numpy(f)
    return x, lengths


@torch.no_grad()
def _run(
    model: ActionRecognizer, feats: Sequence[np.ndarray], batch_size: int
) -> tuple[np.ndarray, np.ndarray]:
    was_training = model.training
    model.eval()
    embs, logits = [], []
    try:
        for start in range(0, len(feats), batch_size):
            x, lengths = pad_features(feats[start : start + batch_size])
            out = model(x, lengths)
            embs.append(out.embedding.numpy())
            logits.append(out.logits.numpy())
    finally:
        model.train(was_training)
    return np.concatenate(embs), np.concatenate(logits)


# ---------------------------------------------------------------------------- save / load
def recognizer_paths(path: str | Path) -> tuple[Path, Path]:
    """(weights, sidecar) of a recognizer path: ``X.safetensors`` + ``X.json``, or a folder."""
    return weight_paths(path, "recognizer")


def save_recognizer(
    model: ActionRecognizer, path: str | Path, info: dict[str, Any] | None = None
) -> Path:
    """Write the weights and the JSON sidecar atomically; returns the weights path."""
    weights, sidecar = recognizer_paths(path)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": asdict(model.config),
        "classes": model.classes,
        "feature_dim": model.config.feature_dim,
        "normalisation": "buffers feat_mean / feat_std in the weights",
        "info": info or {},
    }
    return save_with_sidecar(model, weights, sidecar, meta)


def load_recognizer(path: str | Path) -> ActionRecognizer:
    """Load a saved recognizer (eval mode); ``.info`` holds the sidecar's training info.

    Raises:
        CheckpointError: a file is missing, corrupt, from another format, or does not fit the
            stored config.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    weights, sidecar = recognizer_paths(path)
    for file in (weights, sidecar):
        if not file.is_file():
            raise CheckpointError(
                f"recognizer file {file} is missing; train one with train_recognizer or pass "
                "the path of a saved recognizer"
            )
    meta = read_json(sidecar, CheckpointError, "re-save the recognizer")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{sidecar} is not an action-recognizer sidecar; pass the right path")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{sidecar} has format version {meta.get('format_version')!r}, this hoisynth reads "
            f"{FORMAT_VERSION}; retrain the recognizer"
        )
    try:
        known = {f.name for f in fields(RecognizerConfig)}
        raw = dict(meta["config"])
        unknown = sorted(set(raw) - known)
        if unknown:
            raise TypeError(f"unknown settings {unknown}")
        config = RecognizerConfig(**raw)
        model = ActionRecognizer(config, meta["classes"])
    except (KeyError, TypeError, ValueError, TrainingConfigError) as err:
        raise CheckpointError(
            f"{sidecar} has an unusable config or class list ({err}); retrain the recognizer"
        ) from None
    data = weights.read_bytes()
    if hashlib.sha256(data).hexdigest() != meta.get("weights_sha256"):
        raise CheckpointError(
            f"{weights} does not match {sidecar.name} (corrupt or replaced file); re-save both "
            "files together"
        )
    try:
        state = load(data)
    except (SafetensorError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{weights} is not a readable safetensors file ({err})") from None
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        first = str(err).strip().splitlines()
        detail = " ".join(line.strip() for line in first[1:3]) or first[0]
        raise CheckpointError(
            f"{weights} does not fit the recognizer config in {sidecar.name} ({detail}); save the "
            "config with its weights"
        ) from None
    model.info = dict(meta.get("info", {}))
    return model.eval()


# ---------------------------------------------------------------------------- datasets
def _records(dataset_dir: Path, split: str) -> list[IndexRecord]:
    try:
        index = DatasetIndex.read(dataset_dir)
    except DatasetIndexError as exc:
        raise EvaluationError(str(exc)) from None
    chosen = index.records(split)
    if not chosen:
        raise EvaluationError(
            f"{dataset_dir} has no sequences in split {split!r}; use one of "
            f"{', '.join(index.splits)}"
        )
    return chosen


def _dataset_features(
    dataset_dir: Path,
    records: list[IndexRecord],
    config: RecognizerConfig,
    hand_model: HandModel | HandModelSet | None,
    progress: bool,
    desc: str,
) -> list[np.ndarray]:
    from tqdm.auto import tqdm

    return [
        prepare_sequence(HOISequence.load(dataset_dir / r.file), config, hand_model)
        for r in tqdm(records, desc=desc, unit="seq", disable=not progress, leave=False)
    ]


def class_indices(recognizer: ActionRecognizer, actions: Iterable[str]) -> np.ndarray:
    """(N,) int64 class index of each action name in ``recognizer.classes``."""
    lookup = {c: i for i, c in enumerate(recognizer.classes)}
    out = []
    for action in actions:
        if action not in lookup:
            raise EvaluationError(
                f"action {action!r} is not a recognizer class ({', '.join(recognizer.classes)}); "
                "train the recognizer on data with that action"
            )
        out.append(lookup[action])
    return np.asarray(out, dtype=np.int64)


# ---------------------------------------------------------------------------- training
@dataclass
class TrainedRecognizer:
    """Result of :func:`train_recognizer`.

    Attributes:
        model: the trained network (eval mode).
        path: the saved weights file (its sidecar is ``recognizer_paths(path)[1]``).
        train_accuracy, val_accuracy: top-1 on the training records and the held-out ones
            (NaN when ``val_fraction`` is 0), on whole sequences without augmentation.
        seconds: wall time of feature extraction plus training.
        epoch_losses: mean training cross-entropy per epoch.
    """

    model: ActionRecognizer
    path: Path
    train_accuracy: float
    val_accuracy: float
    seconds: float
    epoch_losses: list[float] = field(default_factory=list)


def _augmented_batch(
    feats: Sequence[np.ndarray], config: RecognizerConfig, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    crops = []
    for f in feats:
        length = len(f)
        keep = config.crop_min + (1 - config.crop_min) * float(torch.rand((), generator=gen))
        n = max(1, min(length, round(length * keep)))
        start = int(torch.randint(0, length - n + 1, (), generator=gen))
        crops.append(f[start : start + n])
    return pad_features(crops)


def train_recognizer(
    dataset_dir: str | Path,
    out_path: str | Path,
    config: RecognizerConfig | None = None,
    split: str = "train",
    progress: bool = True,
    hand_model: HandModel | HandModelSet | None = None,
) -> TrainedRecognizer:
    """Train the recognizer on the ``split`` records of a dataset folder and save it.

    Args:
        dataset_dir: folder with ``index.json`` (records with ``file``, ``split``, ``action``).
        out_path: ``X.safetensors`` (sidecar ``X.json``) or a folder (see :func:`recognizer_paths`).
        config: settings (default :class:`RecognizerConfig`).
        split: which records to train on; ``config.val_fraction`` of them are held out.
        progress: show tqdm bars (features, then steps with loss and rate).
        hand_model: poses the hands (default: each sequence's own model).
    """
    from tqdm.auto import tqdm

    config = config or RecognizerConfig()
    config.validate()
    dataset_dir = Path(dataset_dir)
    t0 = time.time()
    records = _records(dataset_dir, split)
    classes = sorted({r.action for r in records})
    if len(classes) < 2:
        raise TrainingConfigError(
            f"split {split!r} of {dataset_dir} has only the action {classes}; the recognizer "
            "needs at least 2"
        )
    feats = _dataset_features(dataset_dir, records, config, hand_model, progress, "features")
    labels = np.array([classes.index(r.action) for r in records], dtype=np.int64)

    rng = np.random.default_rng(config.seed)
    order = rng.permutation(len(records))
    num_val = int(round(config.val_fraction * len(records)))
    val_ids, train_ids = order[:num_val], order[num_val:]
    if len(train_ids) == 0:
        raise TrainingConfigError("val_fraction leaves no training sequences; lower it")
    train_feats = [feats[i] for i in train_ids]
    train_labels = torch.from_numpy(labels[train_ids])

    torch.manual_seed(config.seed)
    model = ActionRecognizer(config, classes)
    frames = np.concatenate(train_feats).astype(np.float64)
    model.feat_mean.copy_(torch.from_numpy(frames.mean(0)))
    model.feat_std.copy_(torch.from_numpy(np.maximum(frames.std(0), _MIN_STD)))
    gen = torch.Generator().manual_seed(config.seed)
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    steps_per_epoch = math.ceil(len(train_ids) / config.batch_size)
    total = steps_per_epoch * config.epochs
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total) / total))
    )
    bar = tqdm(
        total=total, desc=f"recognizer ({config.variant})", unit="step", disable=not progress
    )
    epoch_losses = []
    model.train()
    try:
        for _ in range(config.epochs):
            perm = torch.randperm(len(train_ids), generator=gen)
            losses = []
            for start in range(0, len(perm), config.batch_size):
                ids = perm[start : start + config.batch_size]
                x, lengths = _augmented_batch([train_feats[i] for i in ids], config, gen)
                if config.noise_std > 0:
                    noise = torch.randn(x.shape, generator=gen) * config.noise_std
                    x = x + noise * model.feat_std  # noise in normalised units
                loss = F.cross_entropy(model(x, lengths).logits, train_labels[ids])
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                optimizer.step()
                schedule.step()
                losses.append(loss.item())
                bar.update(1)
                bar.set_postfix(loss=f"{losses[-1]:.3f}")
            epoch_losses.append(float(np.mean(losses)))
    finally:
        bar.close()
    model.eval()

    def accuracy(ids: np.ndarray) -> float:
        if len(ids) == 0:
            return float("nan")
        _, logits = _run(model, [feats[i] for i in ids], 64)
        return float(np.mean(logits.argmax(1) == labels[ids]))

    train_acc, val_acc = accuracy(train_ids), accuracy(val_ids)
    seconds = time.time() - t0
    info = {
        "dataset": str(dataset_dir),
        "split": split,
        "num_train": int(len(train_ids)),
        "num_val": int(len(val_ids)),
        "train_accuracy": train_acc,
        "val_accuracy": None if math.isnan(val_acc) else val_acc,
        "epoch_losses": epoch_losses,
        "seconds": seconds,
    }
    path = save_recognizer(model, out_path, info)
    model.info = info
    return TrainedRecognizer(model, path, train_acc, val_acc, seconds, epoch_losses)


# ---------------------------------------------------------------------------- evaluation
def embed_sequences(
    recognizer: ActionRecognizer,
    seqs: Iterable[HOISequence | str | Path],
    hand_model: HandModel | HandModelSet | None = None,
    batch_size: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Embeddings (N, E) and logits (N, C), float32, of sequences (objects or file paths)."""
    feats = [
        prepare_sequence(
            s if isinstance(s, HOISequence) else HOISequence.load(s), recognizer.config, hand_model
        )
        for s in seqs
    ]
    if not feats:
        raise EvaluationError("no sequences to embed; pass at least one")
    return _run(recognizer, feats, batch_size)


@dataclass
class RecognitionAccuracy:
    """Top-1 accuracy of a recognizer on a dataset split.

    Attributes:
        accuracy: fraction correct over all sequences.
        per_class: action -> fraction correct (NaN for a class absent from the split).
        counts: action -> number of sequences.
        confusion: (C, C) counts, row = true class, column = predicted, in ``classes`` order.
        classes: the recognizer's class names.
        skipped: action -> number of sequences left out because the recognizer has no such
            class (e.g. the 8-class recognizer on data with *move* and *turn over*).
    """

    accuracy: float
    per_class: dict[str, float]
    counts: dict[str, int]
    confusion: np.ndarray
    classes: list[str]
    skipped: dict[str, int] = field(default_factory=dict)


def evaluate_recognizer(
    recognizer: ActionRecognizer,
    dataset_dir: str | Path,
    split: str = "test",
    hand_model: HandModel | HandModelSet | None = None,
    batch_size: int = 64,
    progress: bool = False,
) -> RecognitionAccuracy:
    """Top-1 accuracy (overall, per class, confusion) on the ``split`` records of a dataset."""
    dataset_dir = Path(dataset_dir)
    records = _records(dataset_dir, split)
    known = set(recognizer.classes)
    skipped = Counter(r.action for r in records if r.action not in known)
    records = [r for r in records if r.action in known]
    if not records:
        raise EvaluationError(
            f"no {split} sequence of {dataset_dir} has an action the recognizer knows "
            f"({', '.join(recognizer.classes)}); train a recognizer on this data"
        )
    labels = class_indices(recognizer, [r.action for r in records])
    feats = _dataset_features(
        dataset_dir, records, recognizer.config, hand_model, progress, f"features ({split})"
    )
    _, logits = _run(recognizer, feats, batch_size)
    pred = logits.argmax(1)
    c = len(recognizer.classes)
    confusion = np.zeros((c, c), dtype=np.int64)
    np.add.at(confusion, (labels, pred), 1)
    counts = confusion.sum(1)
    per_class = {
        name: float(confusion[i, i] / counts[i]) if counts[i] else float("nan")
        for i, name in enumerate(recognizer.classes)
    }
    return RecognitionAccuracy(
        accuracy=float(np.mean(pred == labels)),
        per_class=per_class,
        counts={name: int(counts[i]) for i, name in enumerate(recognizer.classes)},
        confusion=confusion,
        classes=list(recognizer.classes),
        skipped=dict(sorted(skipped.items())),
    )
