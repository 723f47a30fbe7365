"""Scene-conditioned DiT: the shipped model is unchanged, a briefly trained model uses the scene."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hoisynth.errors import HoisynthError
from hoisynth.models.conditioning import Condition
from hoisynth.models.dit import ContextTokens, DiT, DiTConfig
from hoisynth.scene import Scene, SceneBox
from hoisynth.scene.encoders import build_scene_encoder
from hoisynth.scene.features import collate_scene_inputs, prepare_scene_input
from hoisynth.scene.model import SceneDiT

# CPU-test sizes: 24x24x12 voxel patches (8 instead of 216 ViT tokens), 64 scene points.
STEPS = 60
SMALL = {
    "hidden_dim": 32,
    "token_dim": 32,
    "num_tokens": 8,
    "num_heads": 4,
    "vit_layers": 1,
    "fourier_bands": 4,
    "fourier_dim": 16,
    "patch": (24, 24, 12),
}


class _HashText:
    """A stand-in label encoder (a fixed random vector per text): these tests are about the
    geometry, and the MiniLM path is tested in test_scene.py."""

    name, dim = "test-hash", 384

    def encode(self, texts: list[str]) -> SimpleNamespace:
        vecs = [np.random.default_rng(sum(map(ord, t))).normal(size=self.dim) for t in texts]
        vecs = [v / np.linalg.norm(v) for v in vecs]  # unit norm, like MiniLM's pooled output
        return SimpleNamespace(pooled=torch.tensor(np.stack(vecs), dtype=torch.float32))


TEXT = _HashText()


def _tiny_dit(feature_dim: int = 3) -> DiTConfig:
    return DiTConfig(
        feature_dim=feature_dim,
        text_dim=0,
        object_dim=0,
        dim=32,
        ff_dim=64,
        num_layers=1,
        num_heads=4,
        dropout=0.0,
        time_freq_dim=32,
    )


def test_shipped_checkpoint_keys_are_unchanged_and_scene_streams_are_optional():
    from safetensors.torch import load_file

    from hoisynth.training.checkpoint import load_for_inference

    folder = "src/hoisynth/assets/models/default/full"
    net, _, _ = load_for_inference(folder)  # strict: any new key would fail here
    assert isinstance(net, DiT) and net.config.scene_dim == 0 and net.scene_vector is None
    assert set(net.state_dict()) == set(load_file(f"{folder}/ema.safetensors"))
    with pytest.raises(HoisynthError, match="scene_dim=0"):
        net(
            torch.zeros(1, 4, net.config.feature_dim),
            torch.zeros(1),
            None,
            ContextTokens(None, vector=torch.zeros(1, 8)),
        )


def _box_scenes() -> tuple[list[Scene], torch.Tensor]:
    table = SceneBox("table", (0, 0.15, -0.02), (0.6, 0.6, 0.02), name="table")
    spots = [(-0.3, 0.2), (0.3, 0.2), (-0.1, 0.45), (0.25, 0.5)]
    scenes = [
        Scene([table, SceneBox("red box", (x, y, 0.06), (0.05, 0.05, 0.06), name="box_0")])
        for x, y in spots
    ]
    targets = torch.tensor([[x, y, 0.12] for x, y in spots], dtype=torch.float32)
    return scenes, targets


@pytest.mark.parametrize("kind", ["pointnet", "fused"])
def test_briefly_trained_model_output_depends_on_the_scene(kind):
    """x-prediction of 'where the box is' (4 scenes): an untrained AdaLN-Zero DiT outputs 0 for
    every scene; after STEPS (60) steps each scene's prediction is near its own box, not the others'."""
    torch.manual_seed(0)
    scenes, targets = _box_scenes()
    batch = collate_scene_inputs(
        [prepare_scene_input(s, num_points=64, n_surface=1500, text_encoder=TEXT) for s in scenes]
    )
    model = SceneDiT(_tiny_dit(), build_scene_encoder(kind, **SMALL))
    frames = 6
    x0 = targets[:, None, :].expand(-1, frames, -1)
    cond = Condition(frame_mask=torch.ones(8, frames, dtype=torch.bool))  # not dropped
    probe_t = torch.full((4,), 0.3)
    probe_x = 0.3 * x0 + 0.7 * torch.randn(4, frames, 3, generator=torch.Generator().manual_seed(1))
    probe_cond = Condition(frame_mask=torch.ones(4, frames, dtype=torch.bool))
    with torch.no_grad():
        untrained = model(probe_x, probe_t, probe_cond, batch)
    assert torch.count_nonzero(untrained) == 0  # AdaLN-Zero: the scene cannot matter yet
    opt = torch.optim.Adam(model.parameters(), lr=5e-3)
    scene2 = batch.repeat(2)
    for _ in range(STEPS):
        t = torch.rand(8)
        x = x0.repeat(2, 1, 1)
        xt = t[:, None, None] * x + (1 - t[:, None, None]) * torch.randn_like(x)
        loss = (model(xt, t, cond, scene2) - x).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = model(probe_x, probe_t, probe_cond, batch).mean(dim=1)  # (4, 3)
        swapped = model(probe_x, probe_t, probe_cond, batch.index([1, 0, 3, 2])).mean(dim=1)
    err = torch.cdist(pred, targets)  # (4 predictions, 4 targets)
    own = err.diagonal()
    other = err.masked_fill(torch.eye(4, dtype=torch.bool), float("inf")).min(dim=1).values
    assert torch.all(own < 0.5 * other), err
    # Swapping the scenes (same noisy input) moves the prediction toward the other box.
    assert torch.all(torch.cdist(swapped, targets).argmin(dim=1) == torch.tensor([1, 0, 3, 2]))


def test_cfg_batches_repeat_the_scene_and_bind_matches_forward():
    torch.manual_seed(0)
    scenes, _ = _box_scenes()
    batch = collate_scene_inputs(
        [
            prepare_scene_input(s, num_points=64, n_surface=800, text_encoder=TEXT)
            for s in scenes[:2]
        ]
    )
    model = SceneDiT(_tiny_dit(), build_scene_encoder("fused", **SMALL)).eval()
    with torch.no_grad():
        for p in model.parameters():  # leave AdaLN-Zero so the output is not trivially 0
            p.add_(torch.randn_like(p) * 0.05)
        x, t = torch.randn(4, 5, 3), torch.rand(4)
        cond = Condition(frame_mask=torch.ones(4, 5, dtype=torch.bool))
        a = model(x, t, cond, batch)  # 4 motions, 2 scenes: repeated
        b = model(x, t, cond, batch.repeat(2))
        c = model.bind(batch)(x, t, cond)
        dropped = model(
            x, t, Condition(frame_mask=cond.frame_mask, drop=torch.ones(4, dtype=torch.bool)), batch
        )
        other = model(
            x,
            t,
            Condition(frame_mask=cond.frame_mask, drop=torch.ones(4, dtype=torch.bool)),
            batch.index([1, 0]),
        )
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(a, c)
    torch.testing.assert_close(dropped, other)  # dropped rows ignore the scene (CFG's null)
    assert not torch.allclose(a, dropped)
    with pytest.raises(HoisynthError, match="one scene per motion"):
        model(torch.randn(3, 5, 3), torch.rand(3), None, batch)


def test_no_scene_encoder_gives_the_plain_dit():
    model = SceneDiT(_tiny_dit(), build_scene_encoder("none"))
    plain = DiT(_tiny_dit())
    assert set(model.dit.state_dict()) == set(plain.state_dict())
    assert model.config.context_dim == 0 and model.config.scene_dim == 0
    assert np.isclose(sum(p.numel() for p in model.encoder.parameters()), 0)


def test_scene_checkpoint_spec_rebuilds_without_importing_the_scene_package(tmp_path):
    """A loader that knows nothing of hoisynth.scene (a fresh process) rebuilds the network."""
    import json
    import subprocess
    import sys

    from hoisynth.models.registry import backbone_spec

    spec = backbone_spec(SceneDiT(_tiny_dit(), build_scene_encoder("pointnet")))
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    code = (
        "import json, sys; from hoisynth.models.registry import build_backbone_from_spec; "
        "assert 'hoisynth.scene' not in sys.modules; "
        f"net = build_backbone_from_spec(json.load(open({str(tmp_path / 'spec.json')!r}))); "
        "print(type(net).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "SceneDiT"
