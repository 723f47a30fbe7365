"""``hoisynth bench scene``: how long the scene pieces take on this machine.

Times (median of ``repeats``): sampling a scene, 20k surface samples, FPS at the default and the
paper's sizes, the 48x48x24 voxels, the whole :func:`prepare_scene_input` (features included,
label embeddings cached), each encoder's forward pass for one scene and a batch of 8, and the
scene SDF on two hands' vertices over 160 frames (what the collision check evaluates).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
import torch


def _time(fn: Callable[[], object], repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def run_scene_benchmark(repeats: int = 3, seed: int = 0) -> list[tuple[str, float, str]]:
    """Rows (what, seconds, note)."""
    from hoisynth.scene.encoders import build_scene_encoder
    from hoisynth.scene.features import collate_scene_inputs, prepare_scene_input, voxelize
    from hoisynth.scene.points import farthest_point_sample, points_from_scene
    from hoisynth.scene.sampler import sample_scene

    rows: list[tuple[str, float, str]] = []
    scene = sample_scene(seed)
    rows.append(
        ("sample a scene", _time(lambda: sample_scene(seed), repeats), f"{len(scene.parts)} parts")
    )
    dense = points_from_scene(scene, 20000, seed)
    rows.append(
        ("20k surface samples", _time(lambda: points_from_scene(scene, 20000, seed), repeats), "")
    )
    for n, k in ((len(dense), 1024), (len(dense), 2048)):
        rows.append(
            (f"FPS {n} -> {k}", _time(lambda k=k: farthest_point_sample(dense.xyz, k), repeats), "")
        )
    big = np.random.default_rng(seed).uniform(-0.6, 0.6, (25000, 3)).astype(np.float32)
    rows.append(
        (
            "FPS 25000 -> 2048 (paper's N_s scale)",
            _time(lambda: farthest_point_sample(big, 2048), 1),
            "1 run",
        )
    )
    rows.append(("voxels 48x48x24", _time(lambda: voxelize(dense.xyz), repeats), ""))
    prepare_scene_input(scene)  # loads the text encoder, caches the label embeddings
    rows.append(
        (
            "prepare_scene_input (1,024 points)",
            _time(
                lambda: prepare_scene_input(sample_scene(seed + 1 + int(time.time_ns() % 1000))),
                repeats,
            ),
            "new scene each run, label texts cached",
        ),
    )
    inputs = [prepare_scene_input(sample_scene(seed + i)) for i in range(8)]
    one, eight = collate_scene_inputs(inputs[:1]), collate_scene_inputs(inputs)
    for kind in ("pointnet", "fused"):
        enc = build_scene_encoder(kind).eval()
        n_par = sum(p.numel() for p in enc.parameters())
        with torch.no_grad():
            enc(one)
            rows.append(
                (
                    f"{kind} encoder, 1 scene",
                    _time(lambda e=enc: e(one), repeats),
                    f"{n_par / 1e6:.2f} M params",
                )
            )
            rows.append((f"{kind} encoder, 8 scenes", _time(lambda e=enc: e(eight), repeats), ""))
    verts = np.random.default_rng(seed).uniform(
        [-0.5, -0.3, -0.02], [0.5, 0.6, 0.5], (160, 2 * 778, 3)
    )
    rows.append(
        (
            "scene SDF, 160 frames x 2 hands",
            _time(lambda: scene.sdf(verts), repeats),
            f"{verts.shape[0] * verts.shape[1]} points",
        )
    )
    return rows


def format_rows(rows: list[tuple[str, float, str]]) -> str:
    width = max(len(r[0]) for r in rows)
    lines = [f"{'what':<{width}}  {'seconds':>9}  note"]
    lines += [f"{w:<{width}}  {s:9.4f}  {n}" for w, s, n in rows]
    return "\n".join(lines)
