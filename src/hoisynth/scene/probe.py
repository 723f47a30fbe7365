"""A goal-localisation probe of the scene encoders (``hoisynth bench scene --probe``).

Not the HOI generation ablation (that needs a trained scene-conditioned two-stage model): a
measurement of what each encoder lets a DiT read from a scene. Each item is a sampled scene, one
of its goal regions and the caption "put it <phrase>" ("to the left of the red box", "on the top
shelf"); a :class:`~hoisynth.scene.model.SceneDiT` (text tokens from MiniLM, the scene encoder
under test) is trained to output the goal's centre (x-prediction from pure noise, one frame) on
``n_train`` scenes and evaluated on ``n_test`` unseen scenes: mean distance of the prediction
to the goal region (FDE, metres) and the share within 3 cm of it (success). The voxel ViT uses 16x16x8 patches (27 tokens) to fit CPU time. ``none`` can only
learn where goals usually are for each phrase, so the gap to it is what the scene adds.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from hoisynth.models.conditioning import Condition
from hoisynth.models.dit import DiTConfig
from hoisynth.scene.encoders import build_scene_encoder
from hoisynth.scene.features import (
    SceneBatch,
    SceneInput,
    collate_scene_inputs,
    prepare_scene_input,
)
from hoisynth.scene.format import GoalRegion
from hoisynth.scene.model import SceneDiT
from hoisynth.scene.sampler import sample_scene


def _items(n: int, seed: int, num_points: int) -> list[tuple[SceneInput, GoalRegion]]:
    rng = np.random.default_rng(seed)
    items = []
    s = seed * 100_000
    while len(items) < n:
        scene = sample_scene(s)
        s += 1
        if not scene.goals:
            continue
        goal = scene.goals[int(rng.integers(len(scene.goals)))]
        items.append((prepare_scene_input(scene, num_points=num_points, n_surface=6000), goal))
    return items


def run_goal_probe(
    kinds: tuple[str, ...] = ("none", "pointnet", "fused"),
    n_train: int = 256,
    n_test: int = 64,
    steps: int = 400,
    batch: int = 16,
    num_points: int = 512,
    seed: int = 0,
    progress: bool = True,
) -> list[dict]:
    """Train and evaluate one probe per encoder kind; rows with fde_m, success, seconds."""
    from tqdm import tqdm

    from hoisynth.text import get_text_encoder

    enc_text = get_text_encoder("minilm")
    train, test = _items(n_train, seed + 1, num_points), _items(n_test, seed + 2, num_points)

    def tensors(
        items: list[tuple[SceneInput, GoalRegion]],
    ) -> tuple[SceneBatch, torch.Tensor, torch.Tensor, torch.Tensor]:
        emb = enc_text.encode([f"put it {g.phrase}" for _, g in items])
        keep = int(emb.mask.any(0).nonzero().max()) + 1
        target = torch.tensor(np.stack([g.center for _, g in items]), dtype=torch.float32)
        return (
            collate_scene_inputs([s for s, _ in items]),
            emb.tokens[:, :keep],
            emb.mask[:, :keep],
            target,
        )

    tr, te = tensors(train), tensors(test)
    rows = []
    for kind in kinds:
        torch.manual_seed(seed)
        model = SceneDiT(
            DiTConfig(
                feature_dim=3,
                text_dim=enc_text.dim,
                object_dim=0,
                dim=64,
                ff_dim=128,
                num_layers=2,
                num_heads=4,
                dropout=0.0,
                time_freq_dim=64,
            ),
            build_scene_encoder(
                kind, hidden_dim=64, token_dim=64, num_tokens=16, patch=(16, 16, 8)
            ),
        )
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.01)
        gen = torch.Generator().manual_seed(seed)
        t0 = time.perf_counter()
        for _ in tqdm(range(steps), desc=f"probe {kind}", disable=not progress):
            idx = torch.randint(0, n_train, (batch,), generator=gen)
            scenes, tok, mask, target = tr[0].index(idx), tr[1][idx], tr[2][idx], tr[3][idx]
            cond = Condition(
                text_tokens=tok, text_mask=mask, frame_mask=torch.ones(batch, 1, dtype=torch.bool)
            )
            pred = model(torch.randn(batch, 1, 3, generator=gen), torch.zeros(batch), cond, scenes)
            loss = (pred[:, 0] - target).pow(2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        seconds = time.perf_counter() - t0
        model.eval()
        with torch.no_grad():
            n = len(test)
            cond = Condition(
                text_tokens=te[1], text_mask=te[2], frame_mask=torch.ones(n, 1, dtype=torch.bool)
            )
            noise = torch.randn(n, 1, 3, generator=torch.Generator().manual_seed(seed + 7))
            pred = model(noise, torch.zeros(n), cond, te[0])[:, 0].numpy()
        dist = np.array([g.distance(p) for p, (_, g) in zip(pred, test, strict=True)])
        rows.append(
            {
                "encoder": kind,
                "fde_m": float(dist.mean()),
                "success": float((dist < 0.03).mean()),
                "params": sum(p.numel() for p in model.encoder.parameters()),
                "train_seconds": seconds,
            }
        )
    return rows


def format_probe(rows: list[dict]) -> str:
    lines = ["encoder   FDE (m)  success (<3 cm)  encoder params  train s"]
    lines += [
        f"{r['encoder']:<9} {r['fde_m']:7.3f}  {r['success']:15.2f}  {r['params']:14d}  {r['train_seconds']:7.1f}"
        for r in rows
    ]
    return "\n".join(lines)
