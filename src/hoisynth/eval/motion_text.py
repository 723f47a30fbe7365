"""Motion-text evaluator: a motion encoder trained against the text, with auxiliary heads.

The action recognizer (:mod:`hoisynth.eval.recognition`) is trained only to name the action, so
its embedding holds little more than the class (about 5 effective dimensions) and it cannot tell
a motion from the same motion played backwards. This evaluator is trained to see more:

- **contrastive text alignment** (TMR-style, Petrovich et al. 2023): a symmetric InfoNCE between
  the motion encoder's latent and a projection of the frozen MiniLM sentence embedding of the
  motion's texts (:mod:`hoisynth.text`), so the motion feature has to carry what the text says
  (action, hands, object, where, how often). Pairs whose texts are identical are not used as
  negatives. The **time-reversed** copy of every motion in a batch is an extra negative for the
  texts (a text must match its motion, not the motion played backwards);
- auxiliary heads on the embedding: the **action** (cross-entropy, forward copies), the **time
  direction** (binary: the copy is forward or reversed), the **active hands** (right / left /
  both, from ``labels["active_hands"]``), the **motion summary** (17 standardised regressions: the
  object's net displacement xyz, largest rise, path length, net and largest rotation angle; per
  hand the wrist's path length, largest rise and net displacement; the duration; the object's
  sorted bounding-box extents) and the **contact pattern** (per hand, the share of frames in each of 5 time bins with a hand keypoint within
  2 cm of the object surface; binary cross-entropy on the shares).

Per-frame input (D = 303), at ``fps`` (10) and at most ``max_frames`` frames: both hands' 21
keypoints minus the object's first-frame position (126), the object translation relative to its
first frame (3) and rotation ``R_t R_0^T`` as 6D (6), the keypoints in the object's own frame
(``R_t^T (p - t_t)``, 126) and each keypoint's unsigned distance to the object surface, clipped
at 0.2 m (42). An absent hand is zeros (distances 0.2). Time reversal is exact: the raw arrays are
reversed and the features rebuilt relative to the new first frame.

Network: input normalisation -> linear + GELU -> a temporal convolution stack (``layers`` blocks
of kernel 5 and stride 2, each halving the frame rate) -> over the valid frames, the mean, the
maximum and the means of 4 equal time segments (so the order of the phases is kept) -> MLP ->
the **embedding** (``embed_dim`` = 64: the FID / KID / DIV / MM feature) -> the heads
and the contrastive **latent** (``latent_dim`` = 64, unit norm). The text side is an MLP on the
normalised 384-D MiniLM embedding -> the latent space (unit norm).

Outputs used by the metrics (:mod:`hoisynth.eval.retrieval`): AR counts a motion as its class only
when the action head names it **and** the direction head reads it forward (p_forward > 0.5);
R-precision and the matching score use the latents.

Saved evaluators are ``NAME.safetensors`` (weights and the normalisation buffers) and ``NAME.json``
(format, config, class names, weights' SHA-256, training info), written atomically; the shipped one
is ``hoisynth/assets/evaluators/motion_text.safetensors`` (reproduce it with
``hoisynth evaluator train``).
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hoisynth._io import read_json
from hoisynth.data.sequence import SIDES, HOISequence
from hoisynth.errors import CheckpointError, EvaluationError, TrainingConfigError
from hoisynth.eval._weights import save_with_sidecar, weight_paths
from hoisynth.eval.recognition import check_positive_ints, check_ranges, pad_features
from hoisynth.eval.records import split_records, subset_records
from hoisynth.geometry import rotations

if TYPE_CHECKING:
    from hoisynth.data.index import IndexRecord
    from hoisynth.hands import HandModelSet
    from hoisynth.hands.base import HandModel

__all__ = [
    "DEFAULT_EVALUATOR",
    "HANDS_CLASSES",
    "MotionRaw",
    "MotionTextConfig",
    "MotionTextEvaluator",
    "MotionTextFeatures",
    "TrainedEvaluator",
    "build_features",
    "load_evaluator",
    "motion_raw",
    "reverse_sequence",
    "save_evaluator",
    "train_evaluator",
]

FORMAT = "hoisynth-motion-text-evaluator"
FORMAT_VERSION = 1
DEFAULT_EVALUATOR = (
    Path(__file__).resolve().parents[1] / "assets" / "evaluators" / "motion_text.safetensors"
)
HANDS_CLASSES: tuple[str, ...] = ("right", "left", "both")
_NUM_KP = 21
_FEATURE_DIM = 2 * _NUM_KP * 3 + 9 + 2 * _NUM_KP * 3 + 2 * _NUM_KP
_DIST_CLIP = 0.2
_CONTACT_M = 0.02
_CONTACT_BINS = 5
_SUMMARY_TARGETS = 17
_MIN_STD = 1e-3
_MIN_TARGET_STD = 1e-2  # metres, radians, shares
_TEXT_LEVELS = ("detailed", "simple")
_SEGMENTS = 4


# ---------------------------------------------------------------------------- raw motion
@dataclass
class MotionRaw:
    """World-frame arrays of one motion that the features and targets are built from.

    Attributes:
        joints: (T, 2, 21, 3) keypoints of the right then the left hand (zeros if absent).
        present: (2,) bool, the hand is present.
        obj_t: (T, 3) object translation; obj_r: (T, 3, 3) object rotation.
        dist: (T, 2, 21) keypoint distance to the object surface (clipped at 0.2 m).
        extents: (3,) the object's bounding-box extents, sorted (metres).
    """

    joints: np.ndarray
    present: np.ndarray
    obj_t: np.ndarray
    obj_r: np.ndarray
    dist: np.ndarray
    extents: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.obj_t.shape[0])

    def window(self, start: int, stop: int, reverse: bool = False) -> MotionRaw:
        """Frames ``start:stop``, optionally in reverse order."""
        idx = np.arange(start, stop)
        if reverse:
            idx = idx[::-1]
        return MotionRaw(
            self.joints[idx],
            self.present,
            self.obj_t[idx],
            self.obj_r[idx],
            self.dist[idx],
            self.extents,
        )


@functools.lru_cache(maxsize=1)
def _default_hands() -> HandModelSet:
    from hoisynth.hands import HandModelSet

    return HandModelSet(flat_hand_mean=False)


def motion_raw(
    seq: HOISequence,
    hand_model: HandModel | HandModelSet | None = None,
    fps: float = 10.0,
    max_frames: int = 200,
) -> MotionRaw:
    """:class:`MotionRaw` of ``seq`` resampled to ``fps`` and cut to ``max_frames`` frames."""
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.hands import HandModelSet

    if seq.fps < fps * (1 - 1e-6):
        raise EvaluationError(
            f"sequence {seq.object_name!r} has {seq.fps:g} fps, below the evaluator's {fps:g}; "
            f"generate at >= {fps:g} fps or train an evaluator at that rate"
        )
    if seq.fps > fps * (1 + 1e-6):
        seq = seq.downsample(fps)
    if seq.num_frames > max_frames:
        seq = seq.slice(0, max_frames)
    if hand_model is None:
        hand_model = _default_hands()
    if isinstance(hand_model, HandModelSet):
        hand_model = hand_model.for_sequence(seq)
    t = seq.num_frames
    outputs = seq.hand_outputs(hand_model, keypoints_only=True)
    joints = np.zeros((t, 2, _NUM_KP, 3))
    present = np.zeros(2, bool)
    for k, side in enumerate(SIDES):
        if side in outputs:
            joints[:, k] = outputs[side].joints.detach().cpu().double().numpy()
            present[k] = True
    obj_t = np.asarray(seq.object_transl, np.float64)
    obj_r = seq.object_rotations()
    local = np.einsum("tji,tkpj->tkpi", obj_r, joints - obj_t[:, None, None])
    dist = np.full((t, 2, _NUM_KP), _DIST_CLIP)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    if present.any():
        d = mesh.unsigned_distance(local[:, present].reshape(-1, 3))
        dist[:, present] = np.minimum(d.reshape(t, int(present.sum()), _NUM_KP), _DIST_CLIP)
    extents = np.sort(np.asarray(mesh.extents, np.float64))
    return MotionRaw(joints, present, obj_t, obj_r, dist, extents)


def build_features(raw: MotionRaw) -> np.ndarray:
    """(T, 303) float32 per-frame features of a :class:`MotionRaw` (module docstring)."""
    origin = raw.obj_t[0]
    mask = raw.present[None, :, None, None]
    hands = np.where(mask, raw.joints - origin, 0.0)
    transl = raw.obj_t - origin
    rel = np.einsum("tij,kj->tik", raw.obj_r, raw.obj_r[0])
    rot6 = rotations.matrix_to_rotation_6d(torch.from_numpy(rel)).numpy()
    local = np.einsum("tji,tkpj->tkpi", raw.obj_r, raw.joints - raw.obj_t[:, None, None])
    local = np.where(mask, local, 0.0)
    t = raw.num_frames
    return np.concatenate(
        [hands.reshape(t, -1), transl, rot6, local.reshape(t, -1), raw.dist.reshape(t, -1)],
        axis=1,
    ).astype(np.float32)


def _rotation_angle(r: np.ndarray) -> np.ndarray:
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def object_targets(raw: MotionRaw) -> np.ndarray:
    """(7,) object-motion summary: net displacement xyz, largest rise, path length, net and
    largest rotation angle (metres, radians)."""
    d = raw.obj_t - raw.obj_t[0]
    rel = np.einsum("tij,kj->tik", raw.obj_r, raw.obj_r[0])
    angles = _rotation_angle(rel)
    path = np.linalg.norm(np.diff(raw.obj_t, axis=0), axis=1).sum()
    return np.array([*d[-1], d[:, 2].max(), path, angles[-1], angles.max()], np.float32)


def summary_targets(raw: MotionRaw, max_frames: int = 200) -> np.ndarray:
    """(17,) regression targets: :func:`object_targets` (7), per hand (right, left) the wrist's
    path length, largest rise and net displacement (6; zeros when absent), the duration as a
    share of ``max_frames`` (1) and the object's sorted extents (3)."""
    hands = []
    for k in range(2):
        w = raw.joints[:, k, 0]
        if raw.present[k]:
            hands += [
                np.linalg.norm(np.diff(w, axis=0), axis=1).sum(),
                (w[:, 2] - w[0, 2]).max(),
                np.linalg.norm(w[-1] - w[0]),
            ]
        else:
            hands += [0.0, 0.0, 0.0]
    return np.concatenate(
        [object_targets(raw), hands, [raw.num_frames / max_frames], raw.extents]
    ).astype(np.float32)


def contact_targets(raw: MotionRaw) -> np.ndarray:
    """(10,) per hand (right, left) and time bin (5), the share of frames with a keypoint within
    2 cm of the object surface."""
    touch = raw.dist.min(axis=2) < _CONTACT_M  # (T, 2)
    bins = np.array_split(np.arange(raw.num_frames), _CONTACT_BINS)
    out = np.zeros((2, _CONTACT_BINS), np.float32)
    for b, idx in enumerate(bins):
        if len(idx):
            out[:, b] = touch[idx].mean(0)
    return out.reshape(-1)


def reverse_sequence(seq: HOISequence) -> HOISequence:
    """The motion played backwards (``grasp_frame`` mirrored)."""
    out = seq.take(np.arange(seq.num_frames)[::-1])
    if "grasp_frame" in out.labels:
        out.labels["grasp_frame"] = seq.num_frames - 1 - int(out.labels["grasp_frame"])
    return out


# ---------------------------------------------------------------------------- config / network
@dataclass
class MotionTextConfig:
    """Network, preprocessing and training settings of the motion-text evaluator.

    Attributes:
        hidden: convolution width; layers: convolution blocks; embed_dim: the embedding (FID
            feature) size; latent_dim: the contrastive latent size; text_hidden: the text MLP's
            width.
        dropout: dropout after each convolution block.
        fps, max_frames: sequences are resampled to ``fps`` and cut to ``max_frames`` frames.
        epochs, lr, weight_decay, batch_size: AdamW with a cosine learning rate.
        temperature: InfoNCE temperature (fixed).
        crop_min: training crops keep a random share in ``[crop_min, 1]`` of the frames.
        noise_std: Gaussian noise on the normalised training features.
        weights: loss weights ``(contrastive, action, direction, hands, summary, contact)``.
        texts_per_level: the first this many "detailed" and "simple" texts of each motion are
            its training texts (one drawn per step).
        val_fraction: share of the training records held out for the reported validation figures.
        seed: initialisation, batches, augmentation and hold-out.
    """

    hidden: int = 128
    layers: int = 3
    embed_dim: int = 64
    latent_dim: int = 64
    text_hidden: int = 256
    dropout: float = 0.1
    fps: float = 10.0
    max_frames: int = 200
    epochs: int = 12
    lr: float = 2e-3
    weight_decay: float = 1e-2
    batch_size: int = 32
    temperature: float = 0.1
    crop_min: float = 0.85
    noise_std: float = 0.02
    weights: tuple[float, ...] = (1.0, 1.0, 1.0, 0.5, 0.5, 0.5)
    texts_per_level: int = 1
    val_fraction: float = 0.1
    seed: int = 0

    def validate(self) -> None:
        """Raise :class:`TrainingConfigError` naming the first bad setting."""
        check_positive_ints(
            self,
            (
                "hidden",
                "layers",
                "embed_dim",
                "latent_dim",
                "text_hidden",
                "max_frames",
                "epochs",
                "texts_per_level",
            ),
        )
        if (
            isinstance(self.batch_size, bool)
            or not isinstance(self.batch_size, int)
            or (self.batch_size < 2)
        ):
            raise TrainingConfigError(
                f"batch_size must be an integer >= 2, got {self.batch_size!r}"
            )
        checks = {
            "dropout": 0 <= self.dropout < 1,
            "fps": self.fps > 0 and math.isfinite(self.fps),
            "lr": self.lr > 0,
            "weight_decay": self.weight_decay >= 0,
            "temperature": self.temperature > 0,
            "crop_min": 0 < self.crop_min <= 1,
            "noise_std": self.noise_std >= 0,
            "val_fraction": 0 <= self.val_fraction < 1,
            "weights": len(self.weights) == 6 and all(w >= 0 for w in self.weights),
        }
        check_ranges(self, checks, "evaluator")


@dataclass
class MotionTextFeatures:
    """Evaluator outputs for N motions (numpy, float32).

    Attributes:
        embedding: (N, E) the feature of FID / KID / DIV / MM.
        latent: (N, L) unit-norm contrastive latent (retrieval, matching score).
        action_logits: (N, C); forward_prob: (N,) probability that the motion runs forward.
    """

    embedding: np.ndarray
    latent: np.ndarray
    action_logits: np.ndarray
    forward_prob: np.ndarray


class MotionTextEvaluator(nn.Module):
    """Motion encoder with a text projection and auxiliary heads (module docstring).

    Args:
        config: network settings.
        classes: the C action names, in logit order.
        text_dim: size of the frozen text encoder's pooled embedding (MiniLM: 384).
    """

    def __init__(self, config: MotionTextConfig, classes: Sequence[str], text_dim: int = 384):
        super().__init__()
        config.validate()
        if len(classes) < 2 or len(set(classes)) != len(classes):
            raise TrainingConfigError(
                f"the evaluator needs at least 2 distinct action classes, got {list(classes)}"
            )
        self.config = config
        self.classes = [str(c) for c in classes]
        self.text_dim = int(text_dim)
        self.info: dict[str, Any] = {}
        h, e = config.hidden, config.embed_dim
        self.register_buffer("feat_mean", torch.zeros(_FEATURE_DIM))
        self.register_buffer("feat_std", torch.ones(_FEATURE_DIM))
        self.register_buffer("reg_mean", torch.zeros(_SUMMARY_TARGETS))
        self.register_buffer("reg_std", torch.ones(_SUMMARY_TARGETS))
        self.input_proj = nn.Linear(_FEATURE_DIM, h)
        self.convs = nn.ModuleList(
            nn.Conv1d(h, h, 5, stride=2, padding=2) for _ in range(config.layers)
        )
        self.drop = nn.Dropout(config.dropout)
        self.embed_head = nn.Sequential(
            nn.Linear((2 + _SEGMENTS) * h, h), nn.GELU(), nn.Linear(h, e)
        )
        self.motion_proj = nn.Linear(e, config.latent_dim)
        self.text_proj = nn.Sequential(
            nn.Linear(self.text_dim, config.text_hidden),
            nn.GELU(),
            nn.Linear(config.text_hidden, config.latent_dim),
        )
        self.action_head = nn.Linear(e, len(self.classes))
        self.direction_head = nn.Linear(e, 1)
        self.hands_head = nn.Linear(e, len(HANDS_CLASSES))
        self.summary_head = nn.Linear(e, _SUMMARY_TARGETS)
        self.contact_head = nn.Linear(e, 2 * _CONTACT_BINS)

    def encode_motion(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """(B, E) embedding of (B, T, D) raw padded features with (B,) valid lengths."""
        if x.ndim != 3 or x.shape[-1] != _FEATURE_DIM:
            raise EvaluationError(
                f"evaluator input must be (B, T, {_FEATURE_DIM}) features, got {tuple(x.shape)}"
            )
        lengths = torch.as_tensor(lengths, dtype=torch.int64).cpu()
        if lengths.shape != (x.shape[0],) or lengths.min() < 1 or lengths.max() > x.shape[1]:
            raise EvaluationError(
                f"lengths must be (B,) = ({x.shape[0]},) integers in [1, {x.shape[1]}], got "
                f"{lengths.tolist()}"
            )
        valid = (torch.arange(x.shape[1])[None, :] < lengths[:, None]).to(x.dtype)
        z = F.gelu(self.input_proj((x - self.feat_mean) / self.feat_std)) * valid[..., None]
        z = z.transpose(1, 2)  # (B, H, T)
        for conv in self.convs:
            z = self.drop(F.gelu(conv(z)))
            if conv.stride[0] > 1:
                lengths = (lengths - 1) // conv.stride[0] + 1
            valid = (torch.arange(z.shape[2])[None, :] < lengths[:, None]).to(z.dtype)
            z = z * valid[:, None]  # padding stays zero for the next block
        n = lengths.to(z.dtype)
        mean = z.sum(2) / n[:, None]
        peak = z.masked_fill(valid[:, None] == 0, float("-inf")).amax(2)
        # means over _SEGMENTS equal parts of each motion's valid frames
        t = torch.arange(z.shape[2], dtype=z.dtype)[None, :]
        seg = torch.clamp((t * _SEGMENTS / n[:, None]).floor(), max=_SEGMENTS - 1)
        onehot = F.one_hot(seg.long(), _SEGMENTS).to(z.dtype) * valid[..., None]  # (B, T, S)
        segs = torch.einsum("bht,bts->bsh", z, onehot) / onehot.sum(1).clamp(min=1)[..., None]
        return self.embed_head(torch.cat((mean, peak, segs.flatten(1)), dim=-1))

    def motion_latent(self, embedding: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.motion_proj(embedding), dim=-1)

    def text_latent(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B, L) unit latent of (B, text_dim) pooled text embeddings."""
        return F.normalize(self.text_proj(F.normalize(pooled, dim=-1)), dim=-1)

    # -- inference on sequences -------------------------------------------------------------
    def embed_raw(self, raws: Sequence[MotionRaw], batch_size: int = 64) -> MotionTextFeatures:
        """Outputs for :class:`MotionRaw` motions (eval mode, no gradients)."""
        if not raws:
            raise EvaluationError("no motions to embed; pass at least one")
        was = self.training
        self.eval()
        parts: list[list[np.ndarray]] = [[], [], [], []]
        try:
            with torch.no_grad():
                for s in range(0, len(raws), batch_size):
                    x, lengths = pad_features([build_features(r) for r in raws[s : s + batch_size]])
                    emb = self.encode_motion(x, lengths)
                    parts[0].append(emb.numpy())
                    parts[1].append(self.motion_latent(emb).numpy())
                    parts[2].append(self.action_head(emb).numpy())
                    parts[3].append(torch.sigmoid(self.direction_head(emb))[:, 0].numpy())
        finally:
            self.train(was)
        return MotionTextFeatures(*(np.concatenate(p) for p in parts))

    def embed(
        self,
        seqs: Iterable[HOISequence | str | Path],
        hand_model: HandModel | HandModelSet | None = None,
        batch_size: int = 64,
    ) -> MotionTextFeatures:
        """Outputs for sequences (objects or file paths)."""
        raws = [
            motion_raw(
                s if isinstance(s, HOISequence) else HOISequence.load(s),
                hand_model,
                self.config.fps,
                self.config.max_frames,
            )
            for s in seqs
        ]
        return self.embed_raw(raws, batch_size)

    def encode_texts(self, texts: Sequence[str], text_encoder: Any = None) -> np.ndarray:
        """(N, L) unit latents of texts (frozen MiniLM by default)."""
        pooled = _encode_pooled(list(texts), text_encoder)
        if pooled.shape[1] != self.text_dim:
            raise EvaluationError(
                f"the text encoder gives {pooled.shape[1]}-D embeddings, the evaluator was trained "
                f"on {self.text_dim}-D; use the text encoder it was trained with (MiniLM)"
            )
        with torch.no_grad():
            return self.text_latent(torch.from_numpy(pooled)).numpy()

    def class_indices(self, actions: Iterable[str]) -> np.ndarray:
        lookup = {c: i for i, c in enumerate(self.classes)}
        out = []
        for a in actions:
            if a not in lookup:
                raise EvaluationError(
                    f"action {a!r} is not an evaluator class ({', '.join(self.classes)}); "
                    "train the evaluator on data with that action"
                )
            out.append(lookup[a])
        return np.asarray(out, np.int64)


def _encode_pooled(texts: list[str], text_encoder: Any = None, batch: int = 64) -> np.ndarray:
    if not texts:
        raise EvaluationError("no texts to encode; pass at least one")
    if text_encoder is None:
        text_encoder = _minilm()
    out = []
    with torch.no_grad():
        for s in range(0, len(texts), batch):
            out.append(text_encoder.encode(texts[s : s + batch]).pooled.float().cpu().numpy())
    return np.concatenate(out)


def _dataset_pooled(
    dataset_dir: Path, texts: list[str], text_encoder: Any = None, table: Path | None = None
) -> np.ndarray:
    """Pooled MiniLM embeddings of ``texts``: from a text table (``table``, else the dataset's
    ``features/text_minilm.npz`` of :func:`hoisynth.data.dataset.prepare_text_cache`: arrays
    ``texts`` and ``pooled``) where it has them, the rest encoded."""
    table = Path(table) if table is not None else dataset_dir / "features" / "text_minilm.npz"
    if text_encoder is not None or not table.is_file():
        return _encode_pooled(texts, text_encoder)
    with np.load(table, allow_pickle=False) as z:
        row = {str(t): i for i, t in enumerate(z["texts"])}
        stored = z["pooled"]
    missing = [t for t in texts if t not in row]
    extra = dict(zip(missing, _encode_pooled(missing), strict=True)) if missing else {}
    return np.stack([stored[row[t]] if t in row else extra[t] for t in texts]).astype(np.float32)


@functools.lru_cache(maxsize=1)
def _minilm() -> Any:
    from hoisynth.text import get_text_encoder

    return get_text_encoder("minilm")


# ---------------------------------------------------------------------------- save / load
def _paths(path: str | Path) -> tuple[Path, Path]:
    return weight_paths(path, "evaluator")


def save_evaluator(
    model: MotionTextEvaluator, path: str | Path, info: dict[str, Any] | None = None
) -> Path:
    """Write the weights and the JSON sidecar atomically; returns the weights path."""
    weights, sidecar = _paths(path)
    config = asdict(model.config)
    config["weights"] = list(config["weights"])
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config,
        "classes": model.classes,
        "text_dim": model.text_dim,
        "text_encoder": "minilm",
        "info": info or {},
    }
    return save_with_sidecar(model, weights, sidecar, meta)


def load_evaluator(path: str | Path = "default") -> MotionTextEvaluator:
    """Load a saved evaluator (``"default"``: the shipped one) in eval mode.

    Raises:
        CheckpointError: a file is missing, corrupt, of another format or does not fit.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    weights, sidecar = _paths(DEFAULT_EVALUATOR if str(path) == "default" else path)
    for file in (weights, sidecar):
        if not file.is_file():
            raise CheckpointError(
                f"evaluator file {file} is missing; train one with `hoisynth evaluator train` "
                "or pass the path of a saved evaluator"
            )
    meta = read_json(sidecar, CheckpointError, "re-save the evaluator")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{sidecar} is not a motion-text evaluator sidecar; pass the right path"
        )
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{sidecar} has format version {meta.get('format_version')!r}, this hoisynth reads "
            f"{FORMAT_VERSION}; retrain the evaluator"
        )
    try:
        raw = dict(meta["config"])
        unknown = sorted(set(raw) - {f.name for f in fields(MotionTextConfig)})
        if unknown:
            raise TypeError(f"unknown settings {unknown}")
        raw["weights"] = tuple(raw.get("weights", MotionTextConfig.weights))
        model = MotionTextEvaluator(MotionTextConfig(**raw), meta["classes"], meta["text_dim"])
    except (KeyError, TypeError, ValueError, TrainingConfigError) as err:
        raise CheckpointError(f"{sidecar} has an unusable config ({err}); retrain") from None
    data = weights.read_bytes()
    if hashlib.sha256(data).hexdigest() != meta.get("weights_sha256"):
        raise CheckpointError(
            f"{weights} does not match {sidecar.name} (corrupt or replaced file); re-save both"
        )
    try:
        model.load_state_dict(load(data), strict=True)
    except (SafetensorError, RuntimeError, ValueError) as err:
        first = str(err).strip().splitlines()[0]
        raise CheckpointError(f"{weights} does not fit its sidecar ({first}); retrain") from None
    model.info = dict(meta.get("info", {}))
    return model.eval()


# ---------------------------------------------------------------------------- training
@dataclass
class _Item:
    raw: MotionRaw
    action: int
    hands: int  # index in HANDS_CLASSES, -1 unknown
    texts: list[int]  # rows of the text table


@dataclass
class TrainedEvaluator:
    """Result of :func:`train_evaluator`: the model, its file and the held-out figures."""

    model: MotionTextEvaluator
    path: Path
    seconds: float
    validation: dict[str, float]
    epoch_losses: list[float] = field(default_factory=list)


def _sequence_texts(seq: HOISequence, per_level: int | None = None) -> list[str]:
    """The motion's "detailed" then "simple" texts (the first ``per_level`` of each)."""
    return [t for level in _TEXT_LEVELS for t in seq.texts.get(level, [])[:per_level] if t.strip()]


def load_items(
    dataset_dir: Path,
    records: Sequence[IndexRecord],
    classes: Sequence[str],
    config: MotionTextConfig,
    hand_model: HandModel | HandModelSet | None,
    progress: bool,
    desc: str = "features",
) -> tuple[list[_Item], list[str]]:
    """Raw motions, labels and text ids of dataset records; returns (items, text table)."""
    from tqdm.auto import tqdm

    text_ids: dict[str, int] = {}
    items = []
    for r in tqdm(records, desc=desc, unit="seq", disable=not progress, leave=False):
        seq = HOISequence.load(dataset_dir / r.file)
        texts = _sequence_texts(seq, config.texts_per_level) or [r.action.replace("_", " ")]
        ids = [text_ids.setdefault(t, len(text_ids)) for t in texts]
        hands = seq.labels.get("active_hands")
        items.append(
            _Item(
                motion_raw(seq, hand_model, config.fps, config.max_frames),
                list(classes).index(r.action),
                HANDS_CLASSES.index(hands) if hands in HANDS_CLASSES else -1,
                ids,
            )
        )
    return items, list(text_ids)


def _crop(raw: MotionRaw, config: MotionTextConfig, gen: torch.Generator) -> MotionRaw:
    t = raw.num_frames
    keep = config.crop_min + (1 - config.crop_min) * float(torch.rand((), generator=gen))
    n = max(2, min(t, round(t * keep)))
    start = int(torch.randint(0, t - n + 1, (), generator=gen))
    return raw.window(start, start + n)


def _info_nce(
    motion: torch.Tensor,
    reversed_: torch.Tensor,
    text: torch.Tensor,
    text_ids: torch.Tensor,
    temperature: float,
) -> torch.Tensor:
    """Symmetric InfoNCE; identical texts are not negatives; reversed motions are extra
    negatives of the texts."""
    b = motion.shape[0]
    same = (text_ids[:, None] == text_ids[None, :]) & ~torch.eye(b, dtype=torch.bool)
    m2t = motion @ text.T / temperature
    m2t = m2t.masked_fill(same, float("-inf"))
    t2m = torch.cat([m2t.T, text @ reversed_.T / temperature], dim=1)
    target = torch.arange(b)
    return 0.5 * (F.cross_entropy(m2t, target) + F.cross_entropy(t2m, target))


def train_evaluator(
    dataset_dir: str | Path,
    out_path: str | Path,
    config: MotionTextConfig | None = None,
    split: str = "train",
    progress: bool = True,
    hand_model: HandModel | HandModelSet | None = None,
    num_threads: int | None = 1,
    classes: Sequence[str] | None = None,
    text_encoder: Any = None,
    text_table: str | Path | None = None,
) -> TrainedEvaluator:
    """Train the evaluator on the ``split`` records of a dataset folder and save it.

    Args:
        dataset_dir: folder with ``index.json``.
        out_path: ``X.safetensors`` (sidecar ``X.json``) or a folder.
        config: settings (default :class:`MotionTextConfig`).
        split: the records to train on; ``config.val_fraction`` of them are held out.
        progress: tqdm bars (features, steps).
        hand_model: poses the hands (default: each sequence's own model).
        num_threads: torch threads while training (None: leave as is).
        classes: the action classes (default: those in the split, sorted).
        text_encoder: the frozen text encoder (default MiniLM, which the shipped evaluator and
            :meth:`MotionTextEvaluator.encode_texts` use; another one must be passed there too).
        text_table: an ``.npz`` with ``texts`` and their MiniLM ``pooled`` embeddings to look
            texts up in (default: the dataset's ``features/text_minilm.npz`` if there is one).
    """
    from tqdm.auto import tqdm

    from hoisynth.eval.retrieval import r_precision

    config = config or MotionTextConfig()
    config.validate()
    dataset_dir = Path(dataset_dir)
    t0 = time.time()
    old_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(int(num_threads))
    try:
        records = split_records(dataset_dir, split)
        classes = sorted({r.action for r in records}) if classes is None else list(classes)
        missing = sorted({r.action for r in records} - set(classes))
        if missing or len(classes) < 2:
            raise TrainingConfigError(
                f"the evaluator needs >= 2 action classes covering the data; got {classes}, "
                f"missing {missing}"
            )
        items, table = load_items(dataset_dir, records, classes, config, hand_model, progress)
        pooled = torch.from_numpy(_dataset_pooled(dataset_dir, table, text_encoder, text_table))

        rng = np.random.default_rng(config.seed)
        order = rng.permutation(len(items))
        num_val = int(round(config.val_fraction * len(items)))
        val_ids, train_ids = order[:num_val], order[num_val:]
        if len(train_ids) < 2:
            raise TrainingConfigError("too few training sequences; lower val_fraction or add data")

        torch.manual_seed(config.seed)
        model = MotionTextEvaluator(config, classes, pooled.shape[1])
        train_items = [items[i] for i in train_ids]
        frames = np.concatenate(
            [build_features(it.raw) for it in train_items]
            + [build_features(it.raw.window(0, it.raw.num_frames, True)) for it in train_items]
        ).astype(np.float64)
        model.feat_mean.copy_(torch.from_numpy(frames.mean(0)))
        model.feat_std.copy_(torch.from_numpy(np.maximum(frames.std(0), _MIN_STD)))
        # Summary statistics over the copies training sees: whole, reversed and shortest crops
        # (a target constant on whole motions, e.g. the object's net rise, varies on crops).
        mf = config.max_frames
        copies = []
        for it in train_items:
            t = it.raw.num_frames
            n = max(2, round(t * config.crop_min))
            copies += [
                it.raw,
                it.raw.window(0, t, True),
                it.raw.window(0, n),
                it.raw.window(t - n, t),
            ]
        regs = np.stack([summary_targets(c, mf) for c in copies]).astype(np.float64)
        model.reg_mean.copy_(torch.from_numpy(regs.mean(0)))
        model.reg_std.copy_(torch.from_numpy(np.maximum(regs.std(0), _MIN_TARGET_STD)))

        gen = torch.Generator().manual_seed(config.seed)
        optimizer = torch.optim.AdamW(
            model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        bs = min(config.batch_size, len(train_items))
        steps_per_epoch = max(1, len(train_items) // bs)
        total = steps_per_epoch * config.epochs
        schedule = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, total) / total))
        )
        w = config.weights
        epoch_losses = []
        bar = tqdm(total=total, desc="motion-text evaluator", unit="step", disable=not progress)
        model.train()
        try:
            for _ in range(config.epochs):
                perm = torch.randperm(len(train_items), generator=gen)
                losses = []
                for k in range(steps_per_epoch):
                    batch = [train_items[i] for i in perm[k * bs : (k + 1) * bs]]
                    crops = [_crop(it.raw, config, gen) for it in batch]
                    revs = [c.window(0, c.num_frames, True) for c in crops]
                    x, lengths = pad_features([build_features(c) for c in crops + revs])
                    if config.noise_std > 0:
                        x = (
                            x
                            + torch.randn(x.shape, generator=gen)
                            * config.noise_std
                            * model.feat_std
                        )
                    emb = model.encode_motion(x, lengths)
                    n = len(batch)
                    lat = model.motion_latent(emb)
                    pick = [
                        it.texts[int(torch.randint(len(it.texts), (), generator=gen))]
                        for it in batch
                    ]
                    tid = torch.tensor(pick)
                    text = model.text_latent(pooled[tid])
                    loss_nce = _info_nce(lat[:n], lat[n:], text, tid, config.temperature)
                    actions = torch.tensor([it.action for it in batch])
                    loss_act = F.cross_entropy(model.action_head(emb[:n]), actions)
                    direction = torch.cat([torch.ones(n), torch.zeros(n)])
                    loss_dir = F.binary_cross_entropy_with_logits(
                        model.direction_head(emb)[:, 0], direction
                    )
                    hands = torch.tensor([it.hands for it in batch] * 2)
                    loss_hands = (
                        F.cross_entropy(model.hands_head(emb), hands, ignore_index=-1)
                        if (hands >= 0).any()
                        else emb.sum() * 0.0
                    )
                    both = crops + revs
                    reg = torch.from_numpy(np.stack([summary_targets(c, mf) for c in both]))
                    reg = (reg - model.reg_mean.float()) / model.reg_std.float()
                    loss_obj = F.mse_loss(model.summary_head(emb), reg)
                    contact = torch.from_numpy(np.stack([contact_targets(c) for c in both]))
                    loss_contact = F.binary_cross_entropy_with_logits(
                        model.contact_head(emb), contact
                    )
                    loss = (
                        w[0] * loss_nce
                        + w[1] * loss_act
                        + w[2] * loss_dir
                        + w[3] * loss_hands
                        + w[4] * loss_obj
                        + w[5] * loss_contact
                    )
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    nn.utils.clip_grad_norm_(model.parameters(), 1.0)
                    optimizer.step()
                    schedule.step()
                    losses.append(loss.item())
                    bar.update(1)
                    bar.set_postfix(loss=f"{losses[-1]:.3f}", nce=f"{loss_nce.item():.2f}")
                epoch_losses.append(float(np.mean(losses)))
        finally:
            bar.close()
        model.eval()

        validation: dict[str, float] = {}
        if len(val_ids) >= 2:
            val = [items[i] for i in val_ids]
            fwd = model.embed_raw([it.raw for it in val])
            rev = model.embed_raw([it.raw.window(0, it.raw.num_frames, True) for it in val])
            labels = np.array([it.action for it in val])
            texts = [table[it.texts[0]] for it in val]
            text_lat = model.encode_texts(texts, text_encoder)
            rp = r_precision(fwd.latent, text_lat, texts, batch_size=min(32, len(val)), seed=0)
            validation = {
                "action_accuracy": float(np.mean(fwd.action_logits.argmax(1) == labels)),
                "direction_accuracy": float(
                    0.5 * (np.mean(fwd.forward_prob > 0.5) + np.mean(rev.forward_prob <= 0.5))
                ),
                "r_precision_top1": rp[0],
                "r_precision_top3": rp[2],
                "num_val": len(val),
            }
        seconds = time.time() - t0
        info = {
            "dataset": str(dataset_dir),
            "split": split,
            "num_train": len(train_items),
            "num_val": int(len(val_ids)),
            "validation": validation,
            "epoch_losses": epoch_losses,
            "seconds": seconds,
            "num_threads": num_threads,
        }
        path = save_evaluator(model, out_path, info)
        model.info = info
        return TrainedEvaluator(model, path, seconds, validation, epoch_losses)
    finally:
        torch.set_num_threads(old_threads)


# ---------------------------------------------------------------------------- metrics of a set
def reference_set(
    evaluator: MotionTextEvaluator,
    seqs: Sequence[HOISequence | str | Path],
    actions: Sequence[str],
    hand_model: HandModel | HandModelSet | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(embeddings, action labels) of ground-truth reference motions for FID / KID."""
    return evaluator.embed(seqs, hand_model).embedding, np.asarray(list(actions))


def set_metrics(
    evaluator: MotionTextEvaluator,
    feats: MotionTextFeatures,
    actions: Sequence[str] | None,
    texts: Sequence[str] | None,
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    bootstrap: int = 200,
    seed: int = 0,
    text_encoder: Any = None,
) -> dict[str, tuple[float, float, float]]:
    """The evaluator's metrics of one set of motions: key -> (value, low, high).

    Keys (low/high NaN where there is no interval): ``ar_dir`` (direction-aware AR, needs
    ``actions``), ``fid_mt`` / ``kid_mt`` (against the class-matched ``reference``, percentile
    bootstrap 95 % intervals; the whole reference when ``actions`` is None),
    ``fid_mt_unmatched`` (against the whole reference), ``r_top1..3`` and ``match`` (need
    ``texts``: each motion's own text), ``eff_dim`` (99 % of the variance).
    """
    from hoisynth.eval.feature_metrics import (
        bootstrap_fid_kid,
        class_matched_indices,
        effective_dimension,
        fid,
    )
    from hoisynth.eval.retrieval import direction_aware_accuracy, matching_score, r_precision

    nan = float("nan")
    out: dict[str, tuple[float, float, float]] = {}
    n = feats.embedding.shape[0]
    if actions is not None:
        # AR over the motions whose action the evaluator has a class for (GRAB's "pick_all"
        # has none): the others still count in every other column.
        known = [i for i, a in enumerate(actions) if a in evaluator.classes]
        if known:
            labels = evaluator.class_indices([actions[i] for i in known])
            logits = np.asarray(feats.action_logits)[known]
            forward = np.asarray(feats.forward_prob)[known]
            out["ar_dir"] = (direction_aware_accuracy(logits, forward, labels), nan, nan)
        out["forward"] = (float(np.mean(feats.forward_prob > 0.5)), nan, nan)
    if texts is not None and n >= 2:
        text_lat = evaluator.encode_texts(list(texts), text_encoder)
        top = r_precision(feats.latent, text_lat, list(texts), batch_size=min(32, n), seed=seed)
        for k, v in enumerate(top, 1):
            out[f"r_top{k}"] = (v, nan, nan)
        out["match"] = (matching_score(feats.latent, text_lat), nan, nan)
    if n >= 2:
        out["eff_dim"] = (float(effective_dimension(feats.embedding)), nan, nan)
    if reference is not None and n >= 2:
        ref_emb, ref_actions = reference
        try:
            out["fid_mt_unmatched"] = (fid(feats.embedding, ref_emb), nan, nan)
        except EvaluationError:  # too few motions for a covariance (a handful of items)
            out["fid_mt_unmatched"] = (nan, nan, nan)
        ref = ref_emb
        if actions is not None:
            try:
                ref = ref_emb[class_matched_indices(ref_actions, np.asarray(list(actions)), seed)]
            except EvaluationError:
                ref = None  # an evaluated action has no reference motion: no matched FID
        if ref is not None and len(ref) >= 2:
            try:
                f, k = bootstrap_fid_kid(feats.embedding, ref, bootstrap, seed)
            except EvaluationError:  # degenerate covariances of a handful of motions
                out["fid_mt"] = out["kid_mt"] = (nan, nan, nan)
            else:
                out["fid_mt"] = (f.value, f.low, f.high)
                out["kid_mt"] = (k.value, k.low, k.high)
    return out


@dataclass
class EvaluatorReport:
    """What :func:`evaluate_evaluator` measured on a ground-truth split (see its docstring)."""

    per_action: dict[str, dict[str, float]]
    overall: dict[str, float]

    def to_markdown(self) -> str:
        cols = [
            ("n", "sequences", "{:.0f}"),
            ("ar_old", "AR recognizer", "{:.2f}"),
            ("ar_old_rev", "AR recognizer, reversed", "{:.2f}"),
            ("ar_dir", "AR evaluator", "{:.2f}"),
            ("ar_dir_rev", "AR evaluator, reversed", "{:.2f}"),
            ("dir_acc", "direction accuracy", "{:.2f}"),
        ]
        lines = [
            "| action | " + " | ".join(c[1] for c in cols) + " |",
            "|---" * (len(cols) + 1) + "|",
        ]
        for name, row in {**self.per_action, "all": self.overall}.items():
            cells = [fmt.format(row[k]) if k in row else "-" for k, _, fmt in cols]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        o = self.overall
        extra = [
            f"- effective dimension (99 % of the variance): evaluator {o['eff_dim']:.0f}, "
            f"recognizer {o['eff_dim_old']:.0f}",
            f"- R-precision top-1/2/3 (batches of 32): {o['r_top1']:.3f} / {o['r_top2']:.3f} / "
            f"{o['r_top3']:.3f}; matching score {o['match']:.3f}",
        ]
        if "fid_mt" in o:
            extra.append(
                f"- ground-truth FID floor, evaluator: {o['fid_mt_unmatched']:.2f} against the "
                f"whole reference, {o['fid_mt']:.2f} [{o['fid_mt_low']:.2f}, "
                f"{o['fid_mt_high']:.2f}] class-matched (bootstrap 95 %); KID "
                f"{o['kid_mt']:.4f} [{o['kid_mt_low']:.4f}, {o['kid_mt_high']:.4f}]"
            )
        for key in sorted(k for k in o if k.startswith("fid_noise_") and k.endswith("_min")):
            size = key.split("_")[2]
            extra.append(
                f"- FID-MT of ground truth against itself, 30 random subsets of {size} items "
                f"(class-matched references): {o[key]:.1f}-{o[f'fid_noise_{size}_max']:.1f} "
                f"(median {o[f'fid_noise_{size}_median']:.1f}); median bootstrap interval width "
                f"{o[f'fid_noise_{size}_width']:.1f}"
            )
        if "fid_old" in o:
            extra.append(
                f"- ground-truth FID floor, recognizer: {o['fid_old']:.2f} against the whole "
                f"reference, {o['fid_old_matched']:.2f} class-matched"
            )
        return "\n".join(lines) + "\n\n" + "\n".join(extra) + "\n"


def evaluate_evaluator(
    evaluator: MotionTextEvaluator,
    dataset_dir: str | Path,
    split: str = "test",
    reference_split: str | None = "train",
    reference_items: int = 500,
    recognizer: str | None = "default",
    hand_model: HandModel | HandModelSet | None = None,
    seed: int = 0,
    bootstrap: int = 200,
    progress: bool = True,
    noise_sizes: Sequence[int] = (),
) -> EvaluatorReport:
    """Ground truth through the evaluator (and the old recognizer): per action, AR forward and
    on the time-reversed motions, direction accuracy; overall, effective dimension, R-precision,
    matching score and the FID floor against the (class-matched) reference split. For each of
    ``noise_sizes``, the spread of FID-MT over 30 random ground-truth subsets of that size
    (:func:`~hoisynth.eval.feature_metrics.fid_subset_spread`): the noise a table of that many
    items has."""
    from hoisynth.eval.feature_metrics import class_matched_indices, effective_dimension, fid

    dataset_dir = Path(dataset_dir)
    records = split_records(dataset_dir, split)
    items, table = load_items(
        dataset_dir,
        records,
        evaluator.classes,
        evaluator.config,
        hand_model,
        progress,
        f"features ({split})",
    )
    fwd = evaluator.embed_raw([it.raw for it in items])
    rev = evaluator.embed_raw([it.raw.window(0, it.raw.num_frames, True) for it in items])
    actions = [r.action for r in records]
    texts = [table[it.texts[0]] for it in items]
    reference = None
    if reference_split is not None:
        refs = subset_records(
            split_records(dataset_dir, reference_split), reference_items, seed + 1
        )
        ref_items, _ = load_items(
            dataset_dir,
            refs,
            evaluator.classes,
            evaluator.config,
            hand_model,
            progress,
            f"features ({reference_split})",
        )
        reference = (
            evaluator.embed_raw([it.raw for it in ref_items]).embedding,
            np.asarray([r.action for r in refs]),
        )
    overall_m = set_metrics(evaluator, fwd, actions, texts, reference, bootstrap, seed)
    overall: dict[str, float] = {"n": float(len(items))}
    for k, (v, lo, hi) in overall_m.items():
        overall[k] = v
        if math.isfinite(lo):
            overall[f"{k}_low"], overall[f"{k}_high"] = lo, hi
    labels = evaluator.class_indices(actions)
    hit_f = (fwd.action_logits.argmax(1) == labels) & (fwd.forward_prob > 0.5)
    hit_r = (rev.action_logits.argmax(1) == labels) & (rev.forward_prob > 0.5)
    dir_ok = np.concatenate([fwd.forward_prob > 0.5, rev.forward_prob <= 0.5])
    overall["ar_dir_rev"] = float(hit_r.mean())
    overall["dir_acc"] = float(dir_ok.mean())
    old_f = old_r = None
    if recognizer is not None:
        from hoisynth.eval.recognition import DEFAULT_RECOGNIZER, embed_sequences, load_recognizer

        rec = load_recognizer(DEFAULT_RECOGNIZER if recognizer == "default" else recognizer)
        seqs = [HOISequence.load(dataset_dir / r.file) for r in records]
        emb_f, log_f = embed_sequences(rec, seqs, hand_model)
        _, log_r = embed_sequences(rec, [reverse_sequence(s) for s in seqs], hand_model)
        known = np.array([a in rec.classes for a in actions])
        rl = np.array([rec.classes.index(a) if a in rec.classes else -1 for a in actions])
        old_f, old_r = log_f.argmax(1) == rl, log_r.argmax(1) == rl
        overall["ar_old"] = float(old_f[known].mean()) if known.any() else float("nan")
        overall["ar_old_rev"] = float(old_r[known].mean()) if known.any() else float("nan")
        overall["eff_dim_old"] = float(effective_dimension(emb_f))
        if reference is not None:
            ref_old, _ = embed_sequences(rec, [dataset_dir / r.file for r in refs], hand_model)
            overall["fid_old"] = fid(emb_f, ref_old)
            idx = class_matched_indices(reference[1], np.asarray(actions), seed)
            overall["fid_old_matched"] = fid(emb_f, ref_old[idx])
    if reference is not None:
        from hoisynth.eval.feature_metrics import fid_subset_spread

        for size in noise_sizes:
            spread = fid_subset_spread(
                fwd.embedding, np.asarray(actions), reference[0], reference[1], size,
                bootstrap=bootstrap, seed=seed,
            )  # fmt: skip
            overall[f"fid_noise_{size}_min"] = spread.minimum
            overall[f"fid_noise_{size}_median"] = spread.median
            overall[f"fid_noise_{size}_max"] = spread.maximum
            overall[f"fid_noise_{size}_width"] = spread.interval_width_median
    per_action: dict[str, dict[str, float]] = {}
    for a in sorted(set(actions)):
        sel = np.array([x == a for x in actions])
        row = {
            "n": float(sel.sum()),
            "ar_dir": float(hit_f[sel].mean()),
            "ar_dir_rev": float(hit_r[sel].mean()),
            "dir_acc": float(
                0.5 * (np.mean(fwd.forward_prob[sel] > 0.5) + np.mean(rev.forward_prob[sel] <= 0.5))
            ),
        }
        if old_f is not None and a in rec.classes:
            row["ar_old"], row["ar_old_rev"] = float(old_f[sel].mean()), float(old_r[sel].mean())
        per_action[a] = row
    return EvaluatorReport(per_action, overall)
