import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

# Two cores on CI: keep torch from oversubscribing when pytest-xdist is not used.
torch.set_num_threads(2)
