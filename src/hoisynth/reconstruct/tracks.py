"""The hand-track file format (``.npz``) that reconstruction reads, and its loader.

One file is one recording: tracked 3D hand keypoints per side with confidences, the object's
poses (or only its initial pose) and optionally its mesh and a text. Units are metres and the
world is z-up with the table top at z = 0 (as everywhere in hoisynth). Keys (``np.load`` with
``allow_pickle=False``):

- ``fps`` 0-d float: frame rate (> 0).
- ``layout`` 0-d str, optional: keypoint order of the arrays (:mod:`.layouts`; default
  ``"openhand"``, hoisynth's order).
- ``keypoints_right`` / ``keypoints_left``: (T, K, 3) float world positions; at least one side.
  NaN marks a missing keypoint and is allowed only where its confidence is 0.
- ``confidence_right`` / ``confidence_left``, optional: (T, K) in [0, 1] (default 1 where the
  keypoint is finite, 0 where it is NaN).
- Object pose, one of: ``object_transl`` and ``object_orient`` (T, 3) (axis-angle, object to
  world: every frame known), or ``object_initial_transl`` and ``object_initial_orient`` (3,)
  (the object rests there until it is grasped; reconstruction moves it with the holding hand).
- ``object_vertices`` (V, 3) and ``object_faces`` (F, 3) int, optional: the mesh in the object
  frame (else ``--object MESH``); ``object_name`` 0-d str, optional.
- ``text`` 0-d str and ``action`` 0-d str, optional: the description and action label written
  into the output sequence.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoisynth._io import atomic_save_npz
from hoisynth.errors import HoisynthError
from hoisynth.reconstruct.layouts import get_layout, to_hoisynth

__all__ = ["HandKeypoints", "TrackFormatError", "TrackSequence", "load_tracks", "save_tracks"]

SIDES = ("right", "left")


class TrackFormatError(HoisynthError):
    """A hand-track file has missing keys, wrong shapes or bad values."""


@dataclass
class HandKeypoints:
    """One tracked hand over T frames, in hoisynth's 21-keypoint order.

    Attributes:
        keypoints: (T, 21, 3) float64 world positions in metres; NaN where missing.
        confidence: (T, 21) float64 in [0, 1]; 0 wherever ``keypoints`` is NaN.
    """

    keypoints: np.ndarray
    confidence: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.keypoints.shape[0])


@dataclass
class TrackSequence:
    """A recording to reconstruct (see the module docstring for the file keys).

    Attributes:
        fps: frame rate.
        hands: side -> :class:`HandKeypoints` (one or both sides).
        object_initial_transl, object_initial_orient: (3,) pose at frame 0.
        object_transl, object_orient: (T, 3) every frame's pose, or None (only the initial one).
        object_vertices, object_faces: the mesh (object frame), or None (given separately).
        object_name, text, action, name: labels; ``name`` is the file's stem.
    """

    fps: float
    hands: dict[str, HandKeypoints]
    object_initial_transl: np.ndarray
    object_initial_orient: np.ndarray
    object_transl: np.ndarray | None = None
    object_orient: np.ndarray | None = None
    object_vertices: np.ndarray | None = None
    object_faces: np.ndarray | None = None
    object_name: str = "object"
    text: str = ""
    action: str = ""
    name: str = "sequence"
    metadata: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return next(iter(self.hands.values())).num_frames

    @property
    def has_object_poses(self) -> bool:
        return self.object_transl is not None


def _error(where: str, key: str, problem: str, fix: str) -> TrackFormatError:
    return TrackFormatError(" ".join(f"tracks {where}: {key} {problem}; {fix}".split()))


def _float_array(where: str, data: dict, key: str, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.asarray(data[key])
    if arr.dtype.kind not in "fiu":
        raise _error(where, key, f"has dtype {arr.dtype}", "store it as floats")
    want = "(" + ", ".join("T" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(
        s is not None and s != g for s, g in zip(shape, arr.shape, strict=False)
    ):
        raise _error(where, key, f"has shape {arr.shape}, expected {want}", "fix its shape")
    return arr.astype(np.float64)


def _finite(where: str, key: str, arr: np.ndarray) -> np.ndarray:
    if not np.isfinite(arr).all():
        raise _error(where, key, "contains NaN or inf", "store finite values")
    return arr


def _text(where: str, data: dict, key: str, default: str) -> str:
    if key not in data:
        return default
    arr = np.asarray(data[key])
    if arr.ndim != 0 or arr.dtype.kind != "U":
        raise _error(where, key, "must be a 0-d string", "store it as np.array('...')")
    return str(arr)


def parse_tracks(data: dict, where: str = "<arrays>", name: str = "sequence") -> TrackSequence:
    """Check and convert the arrays of a track file (a dict of key -> array)."""
    if "fps" not in data:
        raise _error(where, "fps", "is missing", "store the frame rate as a 0-d float")
    fps = np.asarray(data["fps"])
    if fps.ndim != 0 or fps.dtype.kind not in "fiu" or not (np.isfinite(fps) and fps > 0):
        raise _error(where, "fps", f"is {fps!r}", "store a positive frame rate as a 0-d float")
    layout = get_layout(_text(where, data, "layout", "openhand"))
    hands: dict[str, HandKeypoints] = {}
    frames: int | None = None
    for side in SIDES:
        key = f"keypoints_{side}"
        if key not in data:
            continue
        kp = _float_array(where, data, key, (None, layout.num_keypoints, 3))
        if frames is not None and kp.shape[0] != frames:
            raise _error(where, key, f"has {kp.shape[0]} frames, the other hand {frames}",
                         "give both hands the same frames")  # fmt: skip
        frames = kp.shape[0]
        if frames < 2:
            raise _error(where, key, f"has {frames} frame(s)", "give at least 2 frames")
        ckey = f"confidence_{side}"
        if ckey in data:
            conf = _finite(
                where, ckey, _float_array(where, data, ckey, (frames, layout.num_keypoints))
            )
            if conf.min() < 0 or conf.max() > 1:
                raise _error(where, ckey, f"lies in [{conf.min():.3g}, {conf.max():.3g}]",
                             "store confidences in [0, 1]")  # fmt: skip
        else:
            conf = np.isfinite(kp).all(-1).astype(np.float64)
        bad = ~np.isfinite(kp).all(-1) & (conf > 0)
        if bad.any():
            t, k = map(int, np.argwhere(bad)[0])
            raise _error(where, key, f"is NaN/inf at frame {t}, keypoint {k} with confidence > 0",
                         f"set {ckey} to 0 where a keypoint is missing")  # fmt: skip
        kp = np.where(conf[..., None] > 0, kp, np.nan)
        hands[side] = HandKeypoints(to_hoisynth(kp, layout), to_hoisynth(conf, layout))
    if not hands:
        raise _error(where, "keypoints_right/keypoints_left", "are both missing",
                     "store at least one hand's (T, K, 3) keypoints")  # fmt: skip
    assert frames is not None
    obj_t = obj_r = None
    if "object_transl" in data or "object_orient" in data:
        for key in ("object_transl", "object_orient"):
            if key not in data:
                raise _error(where, key, "is missing", "store both object_transl and object_orient")
        obj_t = _finite(
            where, "object_transl", _float_array(where, data, "object_transl", (frames, 3))
        )
        obj_r = _finite(
            where, "object_orient", _float_array(where, data, "object_orient", (frames, 3))
        )
        init_t, init_r = obj_t[0].copy(), obj_r[0].copy()
    else:
        for key in ("object_initial_transl", "object_initial_orient"):
            if key not in data:
                raise _error(where, key, "is missing", "store the object's (3,) initial pose, "
                             "or object_transl/object_orient for every frame")  # fmt: skip
        init_t = _finite(where, "object_initial_transl",
                         _float_array(where, data, "object_initial_transl", (3,)))  # fmt: skip
        init_r = _finite(where, "object_initial_orient",
                         _float_array(where, data, "object_initial_orient", (3,)))  # fmt: skip
    verts = faces = None
    if ("object_vertices" in data) != ("object_faces" in data):
        raise _error(where, "object_vertices/object_faces", "are not both there",
                     "store both or neither (then pass --object MESH)")  # fmt: skip
    if "object_vertices" in data:
        verts = _finite(
            where, "object_vertices", _float_array(where, data, "object_vertices", (None, 3))
        )
        faces = np.asarray(data["object_faces"])
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
            raise _error(where, "object_faces", f"has shape {faces.shape} and dtype {faces.dtype}",
                         "store (F, 3) integer vertex indices")  # fmt: skip
        if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
            raise _error(where, "object_faces", "indexes vertices that do not exist",
                         "fix the face indices")  # fmt: skip
        faces = faces.astype(np.int64)
    return TrackSequence(
        fps=float(fps), hands=hands, object_initial_transl=init_t, object_initial_orient=init_r,
        object_transl=obj_t, object_orient=obj_r, object_vertices=verts, object_faces=faces,
        object_name=_text(where, data, "object_name", "object"), text=_text(where, data, "text", ""),
        action=_text(where, data, "action", ""), name=name,
    )  # fmt: skip


def load_tracks(path: str | os.PathLike[str]) -> TrackSequence:
    """Read and check a track file; bad files raise :class:`TrackFormatError` (one line)."""
    p = Path(path)
    if not p.is_file():
        raise TrackFormatError(f"tracks {p}: no such file; give a .npz track file")
    try:
        with np.load(p, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        msg = " ".join(str(exc).split())
        raise TrackFormatError(f"tracks {p}: not a readable .npz ({msg}); rewrite it") from None
    return parse_tracks(data, where=str(p), name=p.stem)


def save_tracks(path: str | os.PathLike[str], tracks: TrackSequence) -> None:
    """Write ``tracks`` in hoisynth's order (``layout="openhand"``), atomically."""
    arrays: dict[str, np.ndarray] = {
        "fps": np.float64(tracks.fps), "layout": np.array("openhand"),
        "object_name": np.array(tracks.object_name), "text": np.array(tracks.text),
        "action": np.array(tracks.action),
    }  # fmt: skip
    for side, hand in tracks.hands.items():
        arrays[f"keypoints_{side}"] = hand.keypoints.astype(np.float32)
        arrays[f"confidence_{side}"] = hand.confidence.astype(np.float32)
    if tracks.has_object_poses:
        arrays["object_transl"] = np.asarray(tracks.object_transl, np.float32)
        arrays["object_orient"] = np.asarray(tracks.object_orient, np.float32)
    else:
        arrays["object_initial_transl"] = np.asarray(tracks.object_initial_transl, np.float32)
        arrays["object_initial_orient"] = np.asarray(tracks.object_initial_orient, np.float32)
    if tracks.object_vertices is not None:
        arrays["object_vertices"] = np.asarray(tracks.object_vertices, np.float32)
        arrays["object_faces"] = np.asarray(tracks.object_faces, np.int64)
    atomic_save_npz(path, **arrays)
