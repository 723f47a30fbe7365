import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

# Two cores on CI: keep torch from oversubscribing when pytest-xdist is not used.
torch.set_num_threads(2)


import pytest  # noqa: E402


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
        "max_steps=40", "batch_size=4", "progress=false", "ckpt_every=40", "warmup_steps=5",
        "backbone_overrides.dim=32", "backbone_overrides.ff_dim=64",
        "backbone_overrides.num_layers=1", "ema_decay=0.9",
    ]  # fmt: skip
    return train_two_stage("default", tiny_dataset, out, overrides)
