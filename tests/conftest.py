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
