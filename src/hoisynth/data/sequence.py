"""``HOISequence``: the one motion file format of hoisynth.

Training data, generated motions and converted GRAB recordings are all stored as a
:class:`HOISequence`: an object with a per-frame pose and up to two hands with per-frame MANO-layout
parameters, plus text descriptions and labels.

Conventions:

- Units are metres and seconds; the world frame is z-up. By convention the table top (the support
  surface the object rests on) is the plane z = 0.
- Rotations are axis-angle vectors (radians). The object pose maps object coordinates to the world:
  ``x_world = R(object_orient[t]) @ x_obj + object_transl[t]``.
- Hand poses are always the full 45-D axis-angle of the 15 finger joints, relative to the *flat*
  hand (never PCA coefficients, never relative to a mean pose), so a file does not depend on how a
  hand model was configured.
- Arrays are stored as float32 (faces as int64). An absent hand keeps arrays of the right shape
  (usually zeros) and ``present=False``.

On disk: one ``.npz`` (schema version 1) holding only plain arrays, so it loads with
``np.load(path, allow_pickle=False)``. Keys:

- ``schema_version`` 0-d int64 (currently 1); ``fps`` 0-d float64.
- ``object_name``, ``hand_model`` and, only when set, ``object_path``: 0-d unicode.
- ``texts``, ``labels``, ``metadata``: 0-d unicode JSON strings.
- ``object_transl``, ``object_orient``: (T, 3) float32.
- ``object_vertices`` (V, 3) float32 and ``object_faces`` (F, 3) int64, only when embedded.
- For each side in the file (``right``, ``left``): ``hand_<side>_global_orient`` (T, 3),
  ``hand_<side>_hand_pose`` (T, 45), ``hand_<side>_transl`` (T, 3), ``hand_<side>_betas`` (S,)
  float32 (S may be 0), ``hand_<side>_scale`` 0-d float64, ``hand_<side>_present`` 0-d bool.
"""

from __future__ import annotations

import builtins
import copy
import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoisynth._io import atomic_save_npz
from hoisynth.errors import HoisynthError, MeshError, SequenceFormatError
from hoisynth.geometry import rotations
from hoisynth.hands.base import HandModel, HandOutput
from hoisynth.hands.model_data import NUM_POSE_PARAMS

__all__ = [
    "ACTIVE_HANDS",
    "HAND_MODELS",
    "SCHEMA_VERSION",
    "SIDES",
    "TEXT_LEVELS",
    "HOISequence",
    "HandTrack",
]

SCHEMA_VERSION = 1
SIDES: tuple[str, ...] = ("right", "left")
TEXT_LEVELS: tuple[str, ...] = ("simple", "detailed", "grasp")
HAND_MODELS: tuple[str, ...] = ("openhand", "mano")
ACTIVE_HANDS: tuple[str, ...] = ("right", "left", "both")
_HAND_FIELDS = ("global_orient", "hand_pose", "transl", "betas", "scale", "present")

# Relative tolerance for deciding that the source fps is an integer multiple of the target.
_STRIDE_RTOL = 1e-9


def _err(key: str, problem: str, fix: str) -> SequenceFormatError:
    """One-line error naming the key, the problem and the fix."""
    text = f"HOISequence {key}: {problem}; {fix}"
    return SequenceFormatError(" ".join(text.split()))


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _to_numpy(x: Any) -> Any:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return x


def _as_array(x: Any, kinds: str, dtype: type[np.generic]) -> Any:
    """Input whose numpy dtype kind is one of ``kinds`` as a ``dtype`` array; anything else is
    returned untouched (as an array where it converts) for validate() to refuse."""
    x = _to_numpy(x)
    if x is None:
        return None
    try:
        arr = np.asarray(x)
    except Exception:
        return x
    if arr.dtype.kind in kinds:
        return arr.astype(dtype, copy=False)
    return arr


def _as_float32(x: Any) -> Any:
    """Numeric input as a float32 array (see :func:`_as_array`)."""
    return _as_array(x, "fiu", np.float32)


def _as_int64(x: Any) -> Any:
    """Integer input as an int64 array (see :func:`_as_array`)."""
    return _as_array(x, "iu", np.int64)


def _check_array(key: str, value: Any, shape: tuple[int | None, ...]) -> None:
    """Require a finite float ndarray whose shape matches ``shape`` (None = any size)."""
    if not isinstance(value, np.ndarray):
        raise _err(key, f"expected a numpy array, got {type(value).__name__}", "pass an array")
    if value.dtype.kind != "f":
        raise _err(key, f"has dtype {value.dtype}, expected floats", "convert it to float32")
    want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
    if value.ndim != len(shape) or any(
        s is not None and s != g for s, g in zip(shape, value.shape, strict=False)
    ):
        raise _err(key, f"has shape {value.shape}, expected {want}", "fix the array's shape")
    if not np.isfinite(value).all():
        raise _err(key, "contains NaN or inf", "remove or repair the non-finite values")


def _check_json(key: str, value: Any) -> None:
    if not isinstance(value, dict):
        raise _err(key, f"must be a dict, got {type(value).__name__}", "pass a dict")
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise _err(
            key, f"is not JSON-serialisable ({exc})", "use only str/int/float/bool/list/dict"
        ) from None


@dataclass(eq=False)
class HandTrack:
    """One hand over T frames (MANO parameter layout, units: metres, radians).

    Attributes:
        global_orient: (T, 3) axis-angle of the wrist in the world frame.
        hand_pose: (T, 45) axis-angle of the 15 finger joints, full (never PCA), flat-hand relative.
        transl: (T, 3) translation, as passed to ``HandModel.forward``.
        betas: (S,) shape coefficients, constant over the sequence (S may be 0: mean shape).
        scale: uniform scale about the wrist (1.0; used by OpenHand).
        present: False when the hand is absent from the recording (arrays are then ignored).
    """

    global_orient: np.ndarray
    hand_pose: np.ndarray
    transl: np.ndarray
    betas: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    scale: float = 1.0
    present: bool = True

    def __post_init__(self) -> None:
        self.global_orient = _as_float32(self.global_orient)
        self.hand_pose = _as_float32(self.hand_pose)
        self.transl = _as_float32(self.transl)
        self.betas = _as_float32(self.betas)
        if isinstance(self.scale, np.floating | np.integer | int) and not isinstance(
            self.scale, bool
        ):
            self.scale = float(self.scale)
        if isinstance(self.present, np.bool_):
            self.present = bool(self.present)

    @classmethod
    def absent(cls, num_frames: int, num_betas: int = 0) -> HandTrack:
        """A placeholder for a hand missing from a recording: zeros and ``present=False``."""
        return cls(
            global_orient=np.zeros((num_frames, 3), np.float32),
            hand_pose=np.zeros((num_frames, NUM_POSE_PARAMS), np.float32),
            transl=np.zeros((num_frames, 3), np.float32),
            betas=np.zeros(num_betas, np.float32),
            present=False,
        )

    @property
    def num_frames(self) -> int:
        return int(np.shape(self.global_orient)[0])

    def validate(self, side: str, num_frames: int) -> None:
        """Raise :class:`SequenceFormatError` if arrays are malformed or not ``num_frames`` long."""
        prefix = f"hands[{side!r}]"
        for name, width in (("global_orient", 3), ("hand_pose", NUM_POSE_PARAMS), ("transl", 3)):
            value = getattr(self, name)
            _check_array(f"{prefix}.{name}", value, (None, width))
            if value.shape[0] != num_frames:
                raise _err(
                    f"{prefix}.{name}",
                    f"has {value.shape[0]} frames but object_transl has {num_frames}",
                    "give every track the same number of frames",
                )
        _check_array(f"{prefix}.betas", self.betas, (None,))
        if isinstance(self.scale, bool) or not isinstance(self.scale, int | float):
            raise _err(f"{prefix}.scale", f"must be a number, got {_short(self.scale)}", "use 1.0")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise _err(f"{prefix}.scale", f"is {self.scale}", "use a positive finite scale")
        if not isinstance(self.present, bool):
            raise _err(
                f"{prefix}.present", f"must be a bool, got {_short(self.present)}", "use True/False"
            )

    def take(self, index: np.ndarray) -> HandTrack:
        """A copy holding only frames ``index`` (any numpy index into the frame axis)."""
        return HandTrack(
            global_orient=self.global_orient[index].copy(),
            hand_pose=self.hand_pose[index].copy(),
            transl=self.transl[index].copy(),
            betas=self.betas.copy(),
            scale=self.scale,
            present=self.present,
        )


def _default_texts() -> dict[str, list[str]]:
    return {level: [] for level in TEXT_LEVELS}


@dataclass(eq=False, repr=False)
class HOISequence:
    """A hand-object interaction motion of T frames.

    Attributes:
        fps: frames per second (> 0).
        object_name: name of the object (e.g. ``"mug"``).
        object_transl: (T, 3) object position in the world (metres).
        object_orient: (T, 3) object axis-angle in the world;
            ``x_world = R(object_orient) @ x_obj + object_transl``.
        hands: ``"right"`` / ``"left"`` -> :class:`HandTrack` (T frames each).
        hand_model: which hand model the betas/scale are meant for: ``"openhand"`` or ``"mano"``.
        object_path: optional path of the object mesh (relative paths are resolved against the
            sequence file's folder when it was loaded).
        object_vertices: optional embedded (V, 3) float32 mesh vertices in the object frame.
        object_faces: optional embedded (F, 3) int64 faces. Embedding makes files
            self-contained and is preferred; one of embedded mesh or ``object_path`` is required.
        texts: ``"simple"`` / ``"detailed"`` / ``"grasp"`` -> list of phrasings (may be empty).
        labels: ``action`` (str), ``active_hands`` (``"right"``/``"left"``/``"both"``),
            ``object_family`` (str), ``grasp_frame`` (int frame index), and free extra keys.
        metadata: free JSON-serialisable dict (provenance, subject id, ...).
    """

    fps: float
    object_name: str
    object_transl: np.ndarray
    object_orient: np.ndarray
    hands: dict[str, HandTrack]
    hand_model: str = "openhand"
    object_path: str | None = None
    object_vertices: np.ndarray | None = None
    object_faces: np.ndarray | None = None
    texts: dict[str, list[str]] = field(default_factory=_default_texts)
    labels: dict[str, Any] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.object_transl = _as_float32(self.object_transl)
        self.object_orient = _as_float32(self.object_orient)
        self.object_vertices = _as_float32(self.object_vertices)
        self.object_faces = _as_int64(self.object_faces)
        if isinstance(self.fps, np.generic | int) and not isinstance(self.fps, bool):
            self.fps = float(self.fps)
        if isinstance(self.object_path, os.PathLike):
            self.object_path = os.fspath(self.object_path)
        if isinstance(self.texts, dict):
            filled = {level: [] for level in TEXT_LEVELS}
            filled.update(
                {k: list(v) if isinstance(v, tuple) else v for k, v in self.texts.items()}
            )
            self.texts = filled
        if isinstance(self.labels, dict) and isinstance(self.labels.get("grasp_frame"), np.integer):
            self.labels = {**self.labels, "grasp_frame": int(self.labels["grasp_frame"])}
        # Folder of the file this sequence was loaded from, for resolving a relative object_path.
        self._source_dir: Path | None = None

    def __repr__(self) -> str:
        mesh = (
            f"{len(self.object_vertices)} embedded vertices"
            if isinstance(self.object_vertices, np.ndarray)
            else f"path={self.object_path!r}"
        )
        return (
            f"HOISequence(object={self.object_name!r}, frames={self.num_frames}, fps={self.fps}, "
            f"hands={self.present_sides}, hand_model={self.hand_model!r}, mesh: {mesh})"
        )

    # ------------------------------------------------------------------ basic properties

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(np.shape(self.object_transl)[0])

    @property
    def duration(self) -> float:
        """Length in seconds, ``num_frames / fps`` (each frame covers ``1/fps`` seconds)."""
        return self.num_frames / self.fps

    @property
    def present_sides(self) -> list[str]:
        """Sides whose hand is present, in the order ``right``, ``left``."""
        return [s for s in SIDES if s in self.hands and self.hands[s].present]

    # ------------------------------------------------------------------ validation

    def validate(self) -> None:
        """Check every field; raise :class:`SequenceFormatError` naming the first problem."""
        fps = self.fps
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps):
            raise _err("fps", f"must be a finite number, got {_short(fps)}", "set e.g. fps=30.0")
        if fps <= 0:
            raise _err("fps", f"is {fps}", "use a positive frame rate")
        if not isinstance(self.object_name, str):
            raise _err("object_name", f"must be a str, got {_short(self.object_name)}", "name it")
        if self.object_path is not None and not isinstance(self.object_path, str):
            raise _err(
                "object_path",
                f"must be a str or None, got {_short(self.object_path)}",
                "pass a path string",
            )
        _check_array("object_transl", self.object_transl, (None, 3))
        t = self.num_frames
        if t < 1:
            raise _err("object_transl", "has 0 frames", "a sequence needs at least one frame")
        _check_array("object_orient", self.object_orient, (None, 3))
        if self.object_orient.shape[0] != t:
            raise _err(
                "object_orient",
                f"has {self.object_orient.shape[0]} frames but object_transl has {t}",
                "give every track the same number of frames",
            )
        self._validate_mesh()
        self._validate_hands(t)
        if self.hand_model not in HAND_MODELS:
            raise _err("hand_model", f"is {_short(self.hand_model)}", f"use one of {HAND_MODELS}")
        self._validate_texts()
        self._validate_labels(t)
        _check_json("metadata", self.metadata)

    def _validate_mesh(self) -> None:
        verts, faces = self.object_vertices, self.object_faces
        if (verts is None) != (faces is None):
            missing = "object_faces" if faces is None else "object_vertices"
            raise _err(
                missing, "is missing while the other mesh array is set", "embed both or none"
            )
        if verts is None:
            if self.object_path is None:
                raise _err(
                    "object_vertices",
                    "no embedded mesh and no object_path",
                    "embed object_vertices/object_faces or set object_path",
                )
            return
        _check_array("object_vertices", verts, (None, 3))
        if verts.shape[0] == 0:
            raise _err("object_vertices", "is empty", "embed a mesh with vertices")
        if not isinstance(faces, np.ndarray) or faces.dtype.kind not in "iu":
            raise _err("object_faces", "must be an integer array", "store faces as int64")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise _err("object_faces", f"has shape {faces.shape}, expected (F, 3)", "use triangles")
        if faces.size and (faces.min() < 0 or faces.max() >= verts.shape[0]):
            raise _err(
                "object_faces",
                f"indexes vertices outside [0, {verts.shape[0]})",
                "fix the face indices",
            )

    def _validate_hands(self, t: int) -> None:
        if not isinstance(self.hands, dict) or not self.hands:
            raise _err("hands", "must be a non-empty dict side -> HandTrack", "add a hand track")
        for side, track in self.hands.items():
            if side not in SIDES:
                raise _err("hands", f"has unknown side {_short(side)}", f"use keys from {SIDES}")
            if not isinstance(track, HandTrack):
                raise _err(f"hands[{side!r}]", f"is a {type(track).__name__}", "use a HandTrack")
            track.validate(side, t)

    def _validate_texts(self) -> None:
        if not isinstance(self.texts, dict):
            raise _err(
                "texts",
                f"must be a dict, got {type(self.texts).__name__}",
                "map level -> list of str",
            )
        for level, phrases in self.texts.items():
            if level not in TEXT_LEVELS:
                raise _err("texts", f"has unknown level {_short(level)}", f"use {TEXT_LEVELS}")
            if not isinstance(phrases, list) or not all(isinstance(p, str) for p in phrases):
                raise _err(f"texts[{level!r}]", "must be a list of str", "store phrasings as str")

    def _validate_labels(self, t: int) -> None:
        labels = self.labels
        _check_json("labels", labels)
        for key in ("action", "object_family"):
            if key in labels and not isinstance(labels[key], str):
                raise _err(
                    f"labels[{key!r}]", f"must be a str, got {_short(labels[key])}", "use a string"
                )
        if "active_hands" in labels:
            active = labels["active_hands"]
            if active not in ACTIVE_HANDS:
                raise _err("labels['active_hands']", f"is {_short(active)}", f"use {ACTIVE_HANDS}")
            needed = ["right", "left"] if active == "both" else [active]
            for side in needed:
                if side not in self.present_sides:
                    raise _err(
                        "labels['active_hands']",
                        f"is {active!r} but the {side} hand is not present",
                        "fix active_hands or add the hand track",
                    )
        if "grasp_frame" in labels:
            g = labels["grasp_frame"]
            if isinstance(g, bool) or not isinstance(g, int):
                raise _err(
                    "labels['grasp_frame']", f"must be an int, got {_short(g)}", "use a frame index"
                )
            if not 0 <= g < t:
                raise _err("labels['grasp_frame']", f"is {g}, outside [0, {t})", "fix the index")

    # ------------------------------------------------------------------ file I/O

    def save(self, path: str | os.PathLike[str]) -> None:
        """Validate and write atomically to ``path`` (must end in ``.npz``)."""
        target = Path(path)
        if target.suffix != ".npz":
            raise _err("save", f"path {str(target)!r} does not end in .npz", "name it *.npz")
        self.validate()
        arrays: dict[str, np.ndarray] = {
            "schema_version": np.array(SCHEMA_VERSION, np.int64),
            "fps": np.array(self.fps, np.float64),
            "object_name": np.array(self.object_name, dtype=np.str_),
            "hand_model": np.array(self.hand_model, dtype=np.str_),
            "texts": np.array(json.dumps(self.texts), dtype=np.str_),
            "labels": np.array(json.dumps(self.labels), dtype=np.str_),
            "metadata": np.array(json.dumps(self.metadata), dtype=np.str_),
            "object_transl": self.object_transl,
            "object_orient": self.object_orient,
        }
        if self.object_path is not None:
            arrays["object_path"] = np.array(self.object_path, dtype=np.str_)
        if self.object_vertices is not None:
            arrays["object_vertices"] = self.object_vertices
            arrays["object_faces"] = self.object_faces
        for side, track in self.hands.items():
            arrays[f"hand_{side}_global_orient"] = track.global_orient
            arrays[f"hand_{side}_hand_pose"] = track.hand_pose
            arrays[f"hand_{side}_transl"] = track.transl
            arrays[f"hand_{side}_betas"] = track.betas
            arrays[f"hand_{side}_scale"] = np.array(track.scale, np.float64)
            arrays[f"hand_{side}_present"] = np.array(track.present, np.bool_)
        atomic_save_npz(target, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> HOISequence:
        """Read and validate a sequence written by :meth:`save` (no pickles are ever loaded)."""
        source = Path(path)
        if not source.is_file():
            raise SequenceFormatError(f"HOISequence file {str(source)!r} does not exist; check it")
        arrays = _read_npz(source)
        if "schema_version" not in arrays:
            raise _err("schema_version", f"missing in {source.name}", "is it a HOISequence file?")
        version = arrays["schema_version"]
        if version.ndim != 0 or version.dtype.kind not in "iu":
            raise _err("schema_version", f"is {_short(version)}", "expected a 0-d integer")
        if int(version) != SCHEMA_VERSION:
            raise _err(
                "schema_version",
                f"{int(version)} in {source.name} is not supported (this hoisynth reads "
                f"{SCHEMA_VERSION})",
                "re-export it with this version of hoisynth",
            )

        def need(key: str) -> np.ndarray:
            if key not in arrays:
                raise _err(key, f"missing key in {source.name}", "re-export the file")
            return arrays[key]

        def scalar_str(key: str) -> str:
            value = need(key)
            if value.ndim != 0 or value.dtype.kind != "U":
                raise _err(key, "must be a 0-d unicode array", "re-export the file")
            return str(value)

        def scalar_num(key: str, kinds: str) -> Any:
            value = need(key)
            if value.ndim != 0 or value.dtype.kind not in kinds:
                raise _err(key, f"must be a 0-d number, got {_short(value)}", "re-export the file")
            return value.item()

        def json_dict(key: str) -> Any:
            try:
                return json.loads(scalar_str(key))
            except json.JSONDecodeError as exc:
                raise _err(key, f"is not valid JSON ({exc.msg})", "re-export the file") from None

        hands = {}
        for side in SIDES:
            if f"hand_{side}_global_orient" not in arrays:
                continue
            hands[side] = HandTrack(
                global_orient=need(f"hand_{side}_global_orient"),
                hand_pose=need(f"hand_{side}_hand_pose"),
                transl=need(f"hand_{side}_transl"),
                betas=need(f"hand_{side}_betas"),
                scale=float(scalar_num(f"hand_{side}_scale", "fiu")),
                present=bool(scalar_num(f"hand_{side}_present", "b")),
            )
        seq = cls(
            fps=float(scalar_num("fps", "fiu")),
            object_name=scalar_str("object_name"),
            object_transl=need("object_transl"),
            object_orient=need("object_orient"),
            hands=hands,
            hand_model=scalar_str("hand_model"),
            object_path=scalar_str("object_path") if "object_path" in arrays else None,
            object_vertices=arrays.get("object_vertices"),
            object_faces=arrays.get("object_faces"),
            texts=json_dict("texts"),
            labels=json_dict("labels"),
            metadata=json_dict("metadata"),
        )
        seq._source_dir = source.resolve().parent
        seq.validate()
        return seq

    # ------------------------------------------------------------------ frame selection

    def take(self, index: np.ndarray, fps: float | None = None) -> HOISequence:
        """A deep copy holding only frames ``index`` (1-D int array), optionally at a new fps.

        ``labels["grasp_frame"]`` is left unchanged; callers that reorder frames remap it.
        """
        index = np.asarray(index, dtype=np.int64)
        out = HOISequence(
            fps=self.fps if fps is None else float(fps),
            object_name=self.object_name,
            object_transl=self.object_transl[index].copy(),
            object_orient=self.object_orient[index].copy(),
            hands={side: track.take(index) for side, track in self.hands.items()},
            hand_model=self.hand_model,
            object_path=self.object_path,
            object_vertices=None if self.object_vertices is None else self.object_vertices.copy(),
            object_faces=None if self.object_faces is None else self.object_faces.copy(),
            texts=copy.deepcopy(self.texts),
            labels=copy.deepcopy(self.labels),
            metadata=copy.deepcopy(self.metadata),
        )
        out._source_dir = self._source_dir
        return out

    def slice(self, start: int | None, stop: int | None = None) -> HOISequence:
        """Frames ``[start, stop)`` with Python slice semantics (negative indices allowed).

        ``labels["grasp_frame"]`` is shifted by ``-start``; if the grasp frame falls outside the
        slice the key is dropped.
        """
        a, b, _ = builtins.slice(start, stop).indices(self.num_frames)
        if b <= a:
            raise _err(
                "slice",
                f"[{start}, {stop}) selects no frames of a {self.num_frames}-frame sequence",
                "pick start < stop within the sequence",
            )
        out = self.take(np.arange(a, b))
        if "grasp_frame" in out.labels:
            g = out.labels["grasp_frame"] - a
            if 0 <= g < b - a:
                out.labels["grasp_frame"] = g
            else:
                del out.labels["grasp_frame"]
        return out

    def downsample(self, target_fps: float) -> HOISequence:
        """Resample to ``target_fps`` (at most ``fps``), keeping the first frame.

        If ``fps`` is an integer multiple of ``target_fps`` every k-th frame is taken. Otherwise
        frame times ``k / target_fps`` within the sequence are interpolated: translations
        linearly, rotations (object and wrist orientation, each finger joint) by quaternion slerp.
        Betas, scale and texts are copied; ``labels["grasp_frame"]`` maps to the nearest new frame.
        """
        if (
            isinstance(target_fps, bool)
            or not isinstance(target_fps, int | float | np.floating | np.integer)
            or not math.isfinite(target_fps)
            or not 0 < target_fps <= self.fps
        ):
            raise _err(
                "downsample",
                f"target_fps={_short(target_fps)} is not in (0, {self.fps}]",
                "pick a positive target at most the current fps",
            )
        target_fps = float(target_fps)
        t = self.num_frames
        ratio = self.fps / target_fps
        stride = round(ratio)
        if abs(ratio - stride) <= _STRIDE_RTOL * ratio:
            out = self.take(np.arange(0, t, stride), fps=target_fps)
            new_t = out.num_frames
            scale = 1.0 / stride
        else:
            out = self._interpolate(target_fps)
            new_t = out.num_frames
            scale = target_fps / self.fps
        if "grasp_frame" in out.labels:
            out.labels["grasp_frame"] = min(
                int(round(out.labels["grasp_frame"] * scale)), new_t - 1
            )
        return out

    def _interpolate(self, target_fps: float) -> HOISequence:
        t = self.num_frames
        new_t = int(math.floor((t - 1) * target_fps / self.fps + 1e-9)) + 1
        pos = np.arange(new_t, dtype=np.float64) * (self.fps / target_fps)
        i0 = np.minimum(np.floor(pos).astype(np.int64), t - 1)
        i1 = np.minimum(i0 + 1, t - 1)
        alpha = pos - i0

        def lerp(x: np.ndarray) -> np.ndarray:
            x = x.astype(np.float64)
            w = alpha.reshape((-1,) + (1,) * (x.ndim - 1))
            return ((1.0 - w) * x[i0] + w * x[i1]).astype(np.float32)

        def slerp(aa: np.ndarray) -> np.ndarray:
            # (T, 3K) axis-angle -> quaternions per joint -> slerp -> axis-angle.
            q = rotations.axis_angle_to_quaternion(
                torch.from_numpy(aa.astype(np.float64).reshape(t, -1, 3))
            )
            w = torch.from_numpy(alpha)[:, None]
            q_new = rotations.quaternion_slerp(q[i0], q[i1], w)
            out = rotations.quaternion_to_axis_angle(q_new).numpy()
            return out.reshape(new_t, -1).astype(np.float32)

        out = self.take(np.arange(new_t), fps=target_fps)  # copies metadata; arrays replaced below
        out.object_transl = lerp(self.object_transl)
        out.object_orient = slerp(self.object_orient)
        for side, track in self.hands.items():
            new = out.hands[side]
            new.global_orient = slerp(track.global_orient)
            new.hand_pose = slerp(track.hand_pose)
            new.transl = lerp(track.transl)
        return out

    # ------------------------------------------------------------------ geometry

    def object_mesh_trimesh(self, base_dir: str | os.PathLike[str] | None = None) -> Any:
        """The object mesh (object frame) as a ``trimesh.Trimesh``.

        Uses the embedded arrays when present, else loads ``object_path`` (relative paths are
        resolved against ``base_dir``, else the loaded file's folder, else the working directory).
        """
        import trimesh

        if self.object_vertices is not None and self.object_faces is not None:
            return trimesh.Trimesh(
                vertices=self.object_vertices.copy(), faces=self.object_faces.copy(), process=False
            )
        if self.object_path is None:
            raise _err("object_path", "no embedded mesh and no object_path", "set one of them")
        path = Path(self.object_path)
        if not path.is_absolute():
            folder = Path(base_dir) if base_dir is not None else self._source_dir
            if folder is not None:
                path = folder / path
        if not path.is_file():
            raise MeshError(
                f"object mesh {str(path)!r} does not exist; fix object_path or embed the mesh"
            )
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:
            raise MeshError(f"cannot read object mesh {str(path)!r} ({exc}); convert it") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise MeshError(f"object mesh {str(path)!r} has no triangles; export a triangle mesh")
        return mesh

    def embed_object_mesh(self, base_dir: str | os.PathLike[str] | None = None) -> None:
        """Load the mesh at ``object_path`` and store it in ``object_vertices``/``object_faces``."""
        mesh = self.object_mesh_trimesh(base_dir)
        self.object_vertices = np.asarray(mesh.vertices, np.float32)
        self.object_faces = np.asarray(mesh.faces, np.int64)

    def object_rotations(self) -> np.ndarray:
        """(T, 3, 3) float64 object rotation matrices (object frame to world)."""
        aa = torch.from_numpy(np.asarray(self.object_orient, np.float64))
        return rotations.axis_angle_to_matrix(aa).numpy()

    def object_vertices_world(self) -> np.ndarray:
        """(T, V, 3) float32 object vertices in the world, ``R(orient) @ v + transl`` per frame."""
        if self.object_vertices is not None:
            verts = self.object_vertices.astype(np.float64)
        else:
            verts = np.asarray(self.object_mesh_trimesh().vertices, np.float64)
        world = np.einsum("tij,vj->tvi", self.object_rotations(), verts)
        world += self.object_transl.astype(np.float64)[:, None, :]
        return world.astype(np.float32)

    def hand_outputs(
        self,
        hand_model: HandModel,
        frames: builtins.slice | np.ndarray | list[int] | None = None,
        check_model: bool = True,
        keypoints_only: bool = False,
    ) -> dict[str, HandOutput]:
        """Pose every present hand with ``hand_model``, one batched ``forward`` call per hand.

        Sequences store full 45-D poses relative to the flat hand, so the model must be built
        with ``use_pca=False`` (checked). A model with ``flat_hand_mean=False`` adds its mean
        pose inside ``forward``; ``encode_hand_pose`` turns the stored pose into its input.

        Args:
            hand_model: a :class:`~hoisynth.hands.base.HandModel`; inputs use its dtype and
                device.
            frames: optional index into the frame axis (slice, int list or array); default all.
            check_model: require ``hand_model.name`` to equal :attr:`hand_model` when it is one of
                the known model names (betas and scale are model-specific).
            keypoints_only: only the 21 keypoints are needed (models that support it skip
                skinning the mesh; ``vertices`` then holds just the fingertips).

        Returns:
            side -> :class:`HandOutput` for B selected frames; absent hands are left out.
        """
        if hand_model.use_pca:
            raise HoisynthError(
                "hand_outputs needs a hand model built with use_pca=False: sequences store full "
                "45-D poses"
            )
        name = hand_model.name
        if check_model and name in HAND_MODELS and name != self.hand_model:
            raise HoisynthError(
                f"sequence poses are for the {self.hand_model!r} hand model but got {name!r}; pass "
                f"a {self.hand_model} model or check_model=False"
            )
        index = np.arange(self.num_frames)[builtins.slice(None) if frames is None else frames]
        index = np.atleast_1d(index)
        dtype, device = hand_model.dtype, hand_model.device

        def tensor(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x, dtype=dtype, device=device)

        outputs: dict[str, HandOutput] = {}
        for side in self.present_sides:
            track = self.hands[side]
            pose = tensor(track.hand_pose[index])
            if not hand_model.flat_hand_mean:
                pose = hand_model.encode_hand_pose(pose, side)  # minus the model's mean pose
            outputs[side] = hand_model.forward(
                tensor(track.global_orient[index]),
                pose,
                tensor(track.transl[index]),
                betas=tensor(track.betas) if track.betas.size else None,
                scale=float(track.scale),
                side=side,
                keypoints_only=keypoints_only,
            )
        return outputs


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, refusing pickled object arrays."""
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        raise SequenceFormatError(
            f"{str(path)!r} is not an .npz file; pass a file written by HOISequence.save"
        ) from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise SequenceFormatError(
            f"{str(path)!r} is a .npy array, not an .npz file; pass a file written by "
            "HOISequence.save"
        )
    arrays: dict[str, np.ndarray] = {}
    with data:
        for key in data.files:
            try:
                arrays[key] = data[key]
            except ValueError:
                raise _err(
                    key,
                    f"holds pickled Python objects in {path.name}",
                    "re-export it with HOISequence.save (pickles are never loaded)",
                ) from None
            except (OSError, EOFError, zipfile.BadZipFile) as exc:
                raise _err(
                    key, f"cannot be read from {path.name} ({exc})", "re-export it"
                ) from None
    return arrays
