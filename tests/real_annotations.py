"""The named test set ``real_annotations``: checks against DiffH2O's real GRAB text annotations.

Those files are third-party (CC BY-NC) and not in a user's clone. Tests marked ``@REAL`` run only
when ``$HOISYNTH_GRAB_ANNOTATIONS`` is set (conftest.py deselects them otherwise, so a plain
``python -m pytest`` never needs them); with the variable set they fail when the folder is not
there. Run just this set with
``HOISYNTH_GRAB_ANNOTATIONS=/path/to/diffh2o/dataset python -m pytest -m real_annotations``.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hoisynth.data.grab_annotations import ENV_VAR

MARKER = "real_annotations"
REAL = getattr(pytest.mark, MARKER)


def real_annotation_dir() -> Path:
    """The folder ``$HOISYNTH_GRAB_ANNOTATIONS`` names; the test fails when it is not there."""
    value = os.environ.get(ENV_VAR)
    if not value:
        pytest.fail(f"the real_annotations set needs {ENV_VAR}=<DiffH2O's dataset/ folder>")
    folder = Path(value).expanduser()
    if not (folder / "grab_annotations.csv").is_file():
        pytest.fail(
            f"{ENV_VAR}={value}: no grab_annotations.csv there; point it at DiffH2O's dataset/"
        )
    return folder.resolve()
