"""A small synthetic motion set for tests and smoke runs (``data.source = "toy"``).

Each item is a sum of per-class sinusoids, so the class condition (a fixed random "text"
embedding and object code per class) determines the motion up to phase and a little noise:
item ``i`` has class ``c = i mod K`` and
``x[f, d] = A[c, d] * sin(2 pi (k[c, d] f / T + phi[i, d])) + 0.05 n[i, f, d]``.
With ``variable_length`` the last frames of some items are padding (``frame_mask`` False, x = 0).
Everything is a deterministic function of ``(seed, index)``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch.utils.data import Dataset


class ToyMotionDataset(Dataset):
    """Class-conditioned toy motions.

    Args:
        num_items: dataset length.
        num_frames: T.
        feature_dim: D.
        num_classes: K.
        text_dim: width of the per-class text tokens (2 tokens) and pooled vector; 0 = no text.
        object_dim: width of the per-class object code; 0 = none.
        variable_length: pad up to half of the frames of odd items.
        seed: generator seed.
    """

    def __init__(
        self,
        num_items: int = 64,
        num_frames: int = 16,
        feature_dim: int = 6,
        num_classes: int = 4,
        text_dim: int = 8,
        object_dim: int = 4,
        variable_length: bool = True,
        seed: int = 0,
    ) -> None:
        g = torch.Generator().manual_seed(int(seed))
        self.num_items, self.num_frames, self.feature_dim = num_items, num_frames, feature_dim
        self.num_classes = num_classes
        self.text_dim, self.object_dim = text_dim, object_dim
        self.amplitude = 0.5 + torch.rand(num_classes, feature_dim, generator=g)
        self.freq = torch.randint(1, 3, (num_classes, feature_dim), generator=g).float()
        self.phase = torch.rand(num_items, feature_dim, generator=g) * 0.25
        self.noise = 0.05 * torch.randn(num_items, num_frames, feature_dim, generator=g)
        self.text = torch.nn.functional.normalize(
            torch.randn(num_classes, 2, max(text_dim, 1), generator=g), dim=-1
        )[..., :text_dim]
        self.objects = torch.randn(num_classes, max(object_dim, 1), generator=g)[:, :object_dim]
        lengths = torch.full((num_items,), num_frames)
        if variable_length:
            cut = torch.randint(0, num_frames // 2 + 1, (num_items,), generator=g)
            lengths = torch.where(torch.arange(num_items) % 2 == 1, num_frames - cut, lengths)
        self.lengths = lengths

    @classmethod
    def from_config(cls, data_config: Any) -> ToyMotionDataset:
        """Build from ``TrainConfig.data`` (its ``num_frames`` and ``options``)."""
        opts = dict(data_config.options)
        opts.setdefault("num_frames", data_config.num_frames)
        # Take the config's dims when it fixes them, so a preset can be smoke-run on toy data.
        for key in ("feature_dim", "text_dim", "object_dim"):
            if getattr(data_config, key) is not None:
                opts.setdefault(key, getattr(data_config, key))
        return cls(**opts)

    def __len__(self) -> int:
        return self.num_items

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not 0 <= index < self.num_items:
            raise IndexError(index)
        c = index % self.num_classes
        f = torch.arange(self.num_frames, dtype=torch.float32)[:, None] / self.num_frames
        x = (
            self.amplitude[c] * torch.sin(2 * math.pi * (self.freq[c] * f + self.phase[index]))
            + self.noise[index]
        )
        mask = torch.arange(self.num_frames) < self.lengths[index]
        item = {"x": x * mask[:, None], "frame_mask": mask, "label": torch.tensor(c)}
        if self.text_dim:
            item["text_tokens"] = self.text[c].clone()
            item["text_mask"] = torch.ones(2, dtype=torch.bool)
            item["text_pooled"] = self.text[c].mean(0)
        if self.object_dim:
            item["object_code"] = self.objects[c].clone()
        return item

    def data_info(self) -> dict[str, Any]:
        return {
            "source": "toy",
            "feature_dim": self.feature_dim,
            "num_frames": self.num_frames,
            "text_dim": self.text_dim,
            "object_dim": self.object_dim,
            "extra_dim": 0,
            "num_classes": self.num_classes,
        }
