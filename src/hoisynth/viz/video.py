"""Offscreen videos and stills of hand-object sequences (``hoisynth render``).

:func:`render_sequence` draws a :class:`~hoisynth.data.sequence.HOISequence` with the numpy
software rasteriser (:mod:`hoisynth.viz.render`; no display, no GPU) and writes, by the output
file's extension:

- ``.mp4``: H.264 video through imageio's ffmpeg plugin. It needs an ffmpeg executable: the
  optional ``imageio-ffmpeg`` package ships one, or set ``IMAGEIO_FFMPEG_EXE``.
- ``.gif``: animated GIF through Pillow. GIF delays are whole centiseconds, so each frame's
  delay is rounded with the error carried forward (the total length stays right); the encoder
  merges identical consecutive frames into one longer frame.
- ``.png``: a strip of key frames (evenly spaced, the grasp frame included), one row per view;
  with ``time_coding=True`` instead one still per view in which several frames are overlaid,
  lighter for earlier and saturated for later frames, as in the DiffH2O/FlowHOI figures.

The camera frames the union box of hands and object over the whole sequence and stays fixed.
Several views are tiled side by side. Every output is written to a temporary file in the
target folder and renamed onto the target when complete.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth._io import atomic_write_bytes
from hoisynth.geometry.contact import CONTACT_DISTANCE_M
from hoisynth.hands.base import HandModel
from hoisynth.viz.render import RenderError, image_grid, render_meshes, save_png
from hoisynth.viz.scene import SceneFrames, build_scene, frame_meshes

if TYPE_CHECKING:
    from PIL import ImageFont

    from hoisynth.data.sequence import HOISequence

__all__ = [
    "SUFFIXES",
    "VIEW_ANGLES",
    "ffmpeg_executable",
    "gif_durations_ms",
    "key_frame_indices",
    "label_image",
    "parse_views",
    "render_file",
    "render_frame",
    "render_key_frames",
    "render_sequence",
    "render_time_coded",
    "time_tints",
]

#: View name -> (azimuth, elevation) in degrees for :func:`render_meshes`, in renderer
#: coordinates (front = from the person's side of the table, raised so the table top shows).
VIEW_ANGLES: dict[str, tuple[float, float]] = {
    "front": (0.0, 25.0),
    "side": (90.0, 20.0),
    "top": (0.0, 89.999),
    "back": (180.0, 25.0),
    "left": (-90.0, 20.0),
}
SUFFIXES: tuple[str, ...] = (".mp4", ".gif", ".png")
GIF_MAX_FPS = 50.0  # browsers play GIF delays under 2 cs as 10 cs
TILE_PAD = 4
#: Share of the image the framed box spans. The renderer fits the box's corners, which lie
#: well outside the meshes, so a tight value still leaves a margin around the motion.
FILL = 0.98
View = str | tuple[float, float]


# ----------------------------------------------------------------------------- options
def parse_views(views: str | Sequence[View]) -> list[View]:
    """Views from ``"front,top"`` or a list of names / ``(azimuth, elevation)`` pairs."""
    items: list[View] = (
        [v.strip() for v in views.split(",") if v.strip()]
        if isinstance(views, str)
        else list(views)
    )
    if not items:
        raise RenderError(f"no views given; use a comma list of {', '.join(VIEW_ANGLES)}")
    out: list[View] = []
    for v in items:
        if isinstance(v, str):
            if v not in VIEW_ANGLES:
                raise RenderError(f"unknown view {v!r}; use one of {', '.join(VIEW_ANGLES)}")
            out.append(v)
        elif len(v) == 2 and all(np.isfinite(float(a)) for a in v):
            out.append((float(v[0]), float(v[1])))
        else:
            raise RenderError(f"view {v!r} is not a name or (azimuth, elevation) in degrees")
    return out


def _angles(view: View) -> tuple[float, float]:
    return VIEW_ANGLES[view] if isinstance(view, str) else view


def _check_size(width: int, height: int) -> None:
    if not (isinstance(width, int | np.integer) and isinstance(height, int | np.integer)):
        raise RenderError(f"width and height must be integers; got {width!r}, {height!r}")
    if width < 16 or height < 16 or width * height > 4096 * 4096:
        raise RenderError(f"image size {width}x{height} is out of range; use 16..4096 pixels")


def key_frame_indices(
    num_frames: int, count: int = 6, grasp_frame: int | None = None
) -> np.ndarray:
    """(k,) sorted distinct frame indices, evenly spaced from first to last frame.

    ``k = min(count, num_frames)``. When ``grasp_frame`` is given and not already chosen it
    replaces the nearest interior index (first and last frames are kept when ``k >= 3``).
    """
    if num_frames < 1 or count < 1:
        raise RenderError(f"need at least one frame and one key frame; got {num_frames}, {count}")
    k = min(int(count), int(num_frames))
    idx = np.unique(np.round(np.linspace(0, num_frames - 1, k)).astype(np.int64))
    if grasp_frame is not None and 0 <= grasp_frame < num_frames and grasp_frame not in idx:
        lo, hi = (1, len(idx) - 1) if len(idx) >= 3 else (0, len(idx))
        inner = np.arange(lo, hi)
        if inner.size == 0:
            inner = np.arange(len(idx))
        j = inner[np.argmin(np.abs(idx[inner] - grasp_frame))]
        idx[j] = grasp_frame
        idx = np.unique(idx)
    return idx


# ----------------------------------------------------------------------------- drawing
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: fixed bitmap font
        return ImageFont.load_default()


def label_image(image: np.ndarray, text: str) -> np.ndarray:
    """A copy of an (H, W, 3) uint8 image with ``text`` in dark grey at its top-left corner."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(np.ascontiguousarray(image))
    size = max(9, image.shape[0] // 18)
    ImageDraw.Draw(im).text((4, 2), text, fill=(30, 30, 30), font=_font(size))
    return np.asarray(im).copy()


def _time_label(scene: SceneFrames, t: int) -> str:
    frame = int(scene.frame_ids[t])
    text = f"t={frame / scene.fps:.2f}s"
    return text + " grasp" if scene.grasp_frame == frame else text


def render_frame(
    scene: SceneFrames,
    t: int,
    views: Sequence[View] = ("front",),
    *,
    width: int = 320,
    height: int = 240,
    highlight_contacts: bool = True,
    shadows: bool = True,
    labels: bool = False,
) -> np.ndarray:
    """Frame ``t`` of ``scene`` from each view, tiled side by side: (H', W', 3) uint8.

    With one view the image is exactly (height, width, 3); with n views it is
    ``(height + 2 * pad, n * width + (n + 1) * pad, 3)`` (``pad`` = 4 white pixels).
    """
    meshes = frame_meshes(scene, t, highlight_contacts=highlight_contacts, shadows=shadows)
    bounds = scene.render_bounds()
    tiles = [
        render_meshes(meshes, width=width, height=height, view=_angles(v), bounds=bounds, fill=FILL)
        for v in views
    ]
    if labels:
        tiles[0] = label_image(tiles[0], _time_label(scene, t))
    return tiles[0] if len(tiles) == 1 else image_grid(tiles, cols=len(tiles), pad=TILE_PAD)


def render_key_frames(
    scene: SceneFrames,
    frames: Sequence[int],
    views: Sequence[View] = ("front",),
    *,
    width: int = 320,
    height: int = 240,
    highlight_contacts: bool = True,
    shadows: bool = True,
    labels: bool = True,
    progress: bool = False,
) -> np.ndarray:
    """A grid of key frames: one column per frame (indices into ``scene``), one row per view.

    Returns (rows * height + (rows + 1) * 4, cols * width + (cols + 1) * 4, 3) uint8.
    """
    bounds = scene.render_bounds()
    grid: list[list[np.ndarray]] = [[] for _ in views]
    for t in _progress(frames, progress, "key frames"):
        meshes = frame_meshes(scene, t, highlight_contacts=highlight_contacts, shadows=shadows)
        for r, v in enumerate(views):
            tile = render_meshes(
                meshes, width=width, height=height, view=_angles(v), bounds=bounds, fill=FILL
            )
            grid[r].append(label_image(tile, _time_label(scene, t)) if labels else tile)
    return image_grid([tile for row in grid for tile in row], cols=len(frames), pad=TILE_PAD)


def time_tints(count: int, lightest: float = 0.25) -> np.ndarray:
    """(count,) colour saturation per overlaid frame, rising linearly from ``lightest`` to 1."""
    if count == 1:
        return np.ones(1)
    return np.linspace(lightest, 1.0, count)


def render_time_coded(
    scene: SceneFrames,
    frames: Sequence[int],
    views: Sequence[View] = ("front",),
    *,
    width: int = 320,
    height: int = 240,
    highlight_contacts: bool = True,
    lightest: float = 0.25,
) -> np.ndarray:
    """One still per view with the meshes of ``frames`` overlaid, tiled side by side.

    Earlier frames are drawn in colours mixed toward white (saturation ``lightest`` for the
    first, 1 for the last, linear in between). Where two frames' surfaces coincide exactly
    (an object at rest) the later frame wins, so a resting object shows its final colour.
    Shadows are left out: overlapping ghosts' shadows would only darken the table.
    """
    order = list(frames)
    tints = time_tints(len(order), lightest)
    meshes = list(scene.table())
    # later frames first: the renderer keeps the first surface on exact depth ties
    for t, tint in reversed(list(zip(order, tints, strict=True))):
        meshes += frame_meshes(
            scene, t, highlight_contacts=highlight_contacts, shadows=False, table=False, tint=tint
        )
    bounds = scene.render_bounds()
    tiles = [
        render_meshes(meshes, width=width, height=height, view=_angles(v), bounds=bounds, fill=FILL)
        for v in views
    ]
    return tiles[0] if len(tiles) == 1 else image_grid(tiles, cols=len(tiles), pad=TILE_PAD)


def _progress(items: Iterable[int], enabled: bool, desc: str) -> Iterable[int]:
    from tqdm.auto import tqdm

    items = list(items)
    return tqdm(items, desc=desc, unit="frame", disable=not enabled, leave=False)


# ----------------------------------------------------------------------------- writers
def gif_durations_ms(num_frames: int, fps: float) -> list[int]:
    """Per-frame GIF delays (ms, multiples of 10) whose running sum tracks ``k / fps``."""
    ticks = np.round(np.arange(num_frames + 1) * 100.0 / fps).astype(np.int64)  # centiseconds
    return [int(d) * 10 for d in np.diff(ticks)]


def _write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    import imageio.v3 as iio

    buf = io.BytesIO()
    durations = gif_durations_ms(len(frames), fps)
    iio.imwrite(buf, np.stack(frames), extension=".gif", duration=durations, loop=0)
    atomic_write_bytes(path, buf.getvalue())


def ffmpeg_executable() -> str:
    """Path of the ffmpeg that imageio uses; raises RenderError with the fix if there is none."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise RenderError(
            "writing .mp4 needs ffmpeg: pip install imageio-ffmpeg (or set IMAGEIO_FFMPEG_EXE), "
            "or write a .gif instead"
        ) from None
    try:
        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except RuntimeError:
        raise RenderError(
            "no ffmpeg executable found: install ffmpeg or imageio-ffmpeg's binary (or set "
            "IMAGEIO_FFMPEG_EXE), or write a .gif instead"
        ) from None


def _video_codec(exe: str) -> str:
    """H.264 when this ffmpeg has an encoder for it, else MPEG-4 part 2 (plays everywhere)."""
    try:
        listing = subprocess.run(
            [exe, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        listing = ""
    for codec in ("libx264", "libopenh264"):
        if f" {codec} " in listing:
            return codec
    return "mpeg4"


@contextlib.contextmanager
def _temp_path(target: Path) -> Iterator[Path]:
    """A temporary file next to ``target`` with its suffix, renamed onto it on success."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    try:
        yield Path(name)
        os.replace(name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(name)
        raise


def _even(image: np.ndarray) -> np.ndarray:
    """Pad with white to even width and height (yuv420p video needs them)."""
    h, w = image.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return image
    out = np.full((h + h % 2, w + w % 2, 3), 255, np.uint8)
    out[:h, :w] = image
    return out


class _Mp4Writer:
    """Streams frames into an mp4 through imageio's ffmpeg plugin."""

    def __init__(self, path: Path, fps: float) -> None:
        import imageio.v2 as iio2

        exe = ffmpeg_executable()  # the same one imageio's plugin will find
        self._writer = iio2.get_writer(
            path,
            format="FFMPEG",
            mode="I",
            fps=float(fps),
            codec=_video_codec(exe),
            pixelformat="yuv420p",
            macro_block_size=2,
            quality=8,
            ffmpeg_log_level="error",
        )

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(_even(frame))

    def close(self) -> None:
        self._writer.close()


# ----------------------------------------------------------------------------- entry points
def _check_output(out_path: str | os.PathLike[str]) -> Path:
    path = Path(out_path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise RenderError(
            f"cannot write {str(path)!r}: unknown extension {suffix or '(none)'!r}; "
            f"use one of {', '.join(SUFFIXES)}"
        )
    if path.is_dir():
        raise RenderError(f"output {str(path)!r} is a folder; give a file name like out{suffix}")
    if path.parent.exists() and not path.parent.is_dir():
        raise RenderError(f"cannot write {str(path)!r}: {str(path.parent)!r} is not a folder")
    return path


def render_sequence(
    seq: HOISequence,
    out_path: str | os.PathLike[str],
    *,
    hand_model: HandModel | None = None,
    views: str | Sequence[View] = ("front",),
    fps: float | None = None,
    width: int = 320,
    height: int = 240,
    stride: int = 1,
    time_coding: bool = False,
    highlight_contacts: bool = True,
    shadows: bool = True,
    num_key_frames: int = 6,
    labels: bool = True,
    contact_threshold: float = CONTACT_DISTANCE_M,
    progress: bool = True,
) -> Path:
    """Render ``seq`` to ``out_path`` (.mp4, .gif or .png; see the module docstring).

    Args:
        seq: a :class:`~hoisynth.data.sequence.HOISequence` (validated here).
        out_path: output file; its extension picks the format.
        hand_model: model to pose the hands (default OpenHand for ``"openhand"`` sequences).
        views: view names (``front``, ``top``, ``side``, ``back``, ``left``), a comma string,
            or ``(azimuth, elevation)`` degree pairs; tiled side by side.
        fps: playback rate of a video (default ``seq.fps / stride``, i.e. real time).
        width, height: size of each view's tile in pixels.
        stride: draw every ``stride``-th frame (videos).
        time_coding: for .png: overlay ``num_key_frames`` frames, lighter = earlier.
        highlight_contacts: colour hand faces within ``contact_threshold`` (metres) of the
            object red.
        shadows: drop shadows on the table (not drawn in time-coded stills).
        num_key_frames: frames in a .png strip or time-coded still.
        labels: write the time (and "grasp") in the corner of video frames and strip tiles.
        progress: show a progress bar on stderr.

    Returns:
        The path written.
    """
    path = _check_output(out_path)
    suffix = path.suffix.lower()
    view_list = parse_views(views)
    _check_size(width, height)
    if isinstance(stride, bool) or not isinstance(stride, int | np.integer) or stride < 1:
        raise RenderError(f"stride must be a positive integer; got {stride!r}")
    if isinstance(num_key_frames, bool) or not 1 <= int(num_key_frames) <= 64:
        raise RenderError(f"num_key_frames must be 1..64; got {num_key_frames!r}")
    if time_coding and suffix != ".png":
        raise RenderError(
            f"time colour-coding makes a still image; write a .png, not {suffix} "
            "(or drop --time-coding)"
        )
    seq.validate()
    play_fps = float(seq.fps) / stride if fps is None else float(fps)
    if not (np.isfinite(play_fps) and play_fps > 0):
        raise RenderError(f"fps must be a positive number; got {fps!r}")
    if suffix == ".gif" and play_fps > GIF_MAX_FPS + 1e-9:
        raise RenderError(
            f"GIFs play at most {GIF_MAX_FPS:g} fps but this one would be {play_fps:g}; "
            f"pass --stride {int(np.ceil(play_fps / GIF_MAX_FPS)) * stride} or --fps 30"
        )
    if suffix == ".mp4":
        ffmpeg_executable()  # fail before rendering anything

    scene = build_scene(seq, hand_model, contact_threshold=contact_threshold)
    if suffix == ".png":
        frames = key_frame_indices(scene.num_frames, num_key_frames, scene.grasp_frame)
        if time_coding:
            image = render_time_coded(
                scene,
                frames,
                view_list,
                width=width,
                height=height,
                highlight_contacts=highlight_contacts,
            )
        else:
            image = render_key_frames(
                scene,
                frames,
                view_list,
                width=width,
                height=height,
                highlight_contacts=highlight_contacts,
                shadows=shadows,
                labels=labels,
                progress=progress,
            )
        save_png(image, path)
        return path

    def frame(t: int) -> np.ndarray:
        return render_frame(
            scene,
            t,
            view_list,
            width=width,
            height=height,
            highlight_contacts=highlight_contacts,
            shadows=shadows,
            labels=labels,
        )

    indices = range(0, scene.num_frames, int(stride))
    if suffix == ".gif":
        images = [frame(t) for t in _progress(indices, progress, "render")]
        _write_gif(path, images, play_fps)
        return path
    with _temp_path(path) as tmp:
        writer = _Mp4Writer(tmp, play_fps)
        try:
            for t in _progress(indices, progress, "render"):
                writer.append(frame(t))
        finally:
            writer.close()
    return path


def render_file(
    seq_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    *,
    views: str | Sequence[View] = "front",
    fps: float | None = None,
    time_coding: bool = False,
    stride: int = 1,
    width: int = 320,
    height: int = 240,
    hand_model: HandModel | None = None,
    progress: bool = True,
) -> Path:
    """``hoisynth render SEQ.npz -o OUT``: load a sequence file and :func:`render_sequence` it."""
    from hoisynth.data.sequence import HOISequence

    _check_output(out_path)  # a bad output name fails before the file is read
    seq = HOISequence.load(seq_path)
    return render_sequence(
        seq,
        out_path,
        hand_model=hand_model,
        views=views,
        fps=fps,
        width=width,
        height=height,
        stride=stride,
        time_coding=time_coding,
        progress=progress,
    )
