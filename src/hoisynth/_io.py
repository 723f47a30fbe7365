"""File input and output: atomic writes (outputs and checkpoints appear whole or not at all),
output-path checks before any work, and JSON files read with one-line errors."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` and rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left untouched, so a crash
    never leaves a half-written file behind.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    # mkstemp creates 0600 files; give outputs the usual permissions (0666 minus the umask).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_name, 0o666 & ~umask)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as handle:
        handle.write(data)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as handle:
        handle.write(text)


def atomic_save_npz(path: str | os.PathLike[str], **arrays: np.ndarray) -> None:
    """Save arrays as a compressed ``.npz`` atomically (``path`` should end in ``.npz``)."""
    with atomic_open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def check_output_folder(out: Path, flag: str = "--out") -> None:
    """An output folder must be a folder (or not exist yet) under a writable folder: checked
    before any work, so a wrong path fails at once instead of after the whole job."""
    from hoisynth.errors import HoisynthError

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise HoisynthError(f"{flag} {out} is a file; give a folder (it is created if missing)")
    parent = next((p for p in (out, *out.parents) if p.exists()), Path("."))
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise HoisynthError(f"{flag} {out}: cannot write in {parent}; choose another folder")


def check_output_file(out: Path, flag: str = "--out") -> None:
    """An output file's path must not be a folder, and its folder must be writable (the atomic
    writers above create missing folders)."""
    from hoisynth.errors import HoisynthError

    out = Path(out)
    if out.is_dir():
        raise HoisynthError(f"{flag} {out} is a folder; give a file name, e.g. {out / 'out'}")
    check_output_folder(out.parent, flag)


def read_json(path: str | os.PathLike[str], error: type[Exception], fix: str) -> Any:
    """The JSON value in the file ``path``; a file that is not UTF-8 JSON raises ``error`` (one
    of :mod:`hoisynth.errors`) in one line: ``"<path> is not valid JSON (<why>); <fix>"``."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        why = exc.msg if isinstance(exc, json.JSONDecodeError) else "not UTF-8 text"
        raise error(f"{path} is not valid JSON ({why}); {fix}") from None
