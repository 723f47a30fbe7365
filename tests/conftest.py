import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import torch

# One torch thread for the whole suite: the tests' networks are tiny, and on 2 cores that other
# jobs share, more threads stall on each other (a generation took 78 s with 2 threads, 9 s with 1).
torch.set_num_threads(1)


import pytest  # noqa: E402

from hoisynth.data.grab_annotations import ENV_VAR as ANNOTATIONS_ENV  # noqa: E402
from real_annotations import MARKER as REAL_ANNOTATIONS  # noqa: E402


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        f"{REAL_ANNOTATIONS}: checks against DiffH2O's real GRAB annotations (needs "
        f"${ANNOTATIONS_ENV}; deselected without it)",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Without $HOISYNTH_GRAB_ANNOTATIONS the real-annotation set is deselected (a user's clone
    has no third-party files); with it, those tests run and fail if the folder is not there."""
    if os.environ.get(ANNOTATIONS_ENV):
        return
    real = [item for item in items if item.get_closest_marker(REAL_ANNOTATIONS)]
    if real:
        config.hook.pytest_deselected(items=real)
        items[:] = [item for item in items if not item.get_closest_marker(REAL_ANNOTATIONS)]


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A tiny synthetic dataset (6 train + 2 test sequences), generated once per session."""
    from conftest_data import make_tiny_dataset

    return make_tiny_dataset(tmp_path_factory.mktemp("synth"))


@pytest.fixture(scope="session")
def tiny_model(tiny_dataset, tmp_path_factory):
    """Both stages of the default preset, trained for a few steps on the tiny dataset."""
    from hoisynth.training.two_stage import train_two_stage

    out = tmp_path_factory.mktemp("model") / "tiny"
    overrides = [
        "max_steps=40",
        "batch_size=4",
        "progress=false",
        "ckpt_every=40",
        "warmup_steps=5",
        "backbone_overrides.dim=32",
        "backbone_overrides.ff_dim=64",
        "backbone_overrides.num_layers=1",
        "ema_decay=0.9",
    ]
    return train_two_stage("default", tiny_dataset, out, overrides)
