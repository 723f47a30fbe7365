"""Motion-text contrastive alignment (FlowHOI eq. 20)."""

from __future__ import annotations

import math

import pytest
import torch

from hoisynth.errors import GenerativeConfigError
from hoisynth.generative import AlignmentConfig, MotionTextAlignment, info_nce
from hoisynth.models.conditioning import Condition


def test_info_nce_closed_form_2x2():
    # unit embeddings with cosine similarities S = [[1, 0.6], [0, 0.8]]
    m = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    t = torch.tensor([[1.0, 0.0], [0.6, 0.8]])
    tau = 0.5
    s = [[1.0, 0.6], [0.0, 0.8]]
    # m2t: rows; t2m: columns; -log softmax of the diagonal entry
    m2t = 0.5 * (
        math.log(1 + math.exp((s[0][1] - s[0][0]) / tau))
        + math.log(1 + math.exp((s[1][0] - s[1][1]) / tau))
    )
    t2m = 0.5 * (
        math.log(1 + math.exp((s[1][0] - s[0][0]) / tau))
        + math.log(1 + math.exp((s[0][1] - s[1][1]) / tau))
    )
    loss, logs = info_nce(m * 3.0, t, tau)  # scale must not matter (cosine similarity)
    assert loss.item() == pytest.approx(0.5 * (m2t + t2m), rel=1e-6)
    assert logs["loss_m2t"] == pytest.approx(m2t, rel=1e-6)
    assert logs["loss_t2m"] == pytest.approx(t2m, rel=1e-6)


def test_temperature_init_clamp_and_switch():
    cfg = AlignmentConfig(embed_dim=16, d_model=16, num_heads=2, ff_dim=32, text_hidden=16)
    model = MotionTextAlignment(motion_dim=5, text_dim=4, config=cfg)
    assert model.temperature.item() == pytest.approx(0.7)
    with torch.no_grad():
        model.log_temperature.fill_(math.log(1e-5))
    assert model.temperature.item() == pytest.approx(0.01)
    with torch.no_grad():
        model.log_temperature.fill_(math.log(1e5))
    assert model.temperature.item() == pytest.approx(100.0)
    assert len(model.motion_encoder.encoder.layers) == 4  # FlowHOI: 4-layer transformer
    off = MotionTextAlignment(
        5,
        4,
        AlignmentConfig(
            enabled=False, embed_dim=16, d_model=16, num_heads=2, ff_dim=32, text_hidden=16
        ),
    )
    out = off(torch.randn(3, 6, 5), Condition(text_pooled=torch.randn(3, 4)))
    assert out.loss.item() == 0.0 and out.motion_emb is None
    with pytest.raises(GenerativeConfigError):
        AlignmentConfig(init_temperature=200.0)


def test_padding_frames_are_ignored():
    torch.manual_seed(0)
    cfg = AlignmentConfig(embed_dim=8, d_model=16, num_heads=2, ff_dim=32, dropout=0.0)
    model = MotionTextAlignment(3, 4, cfg).eval()
    motion = torch.randn(2, 6, 3)
    mask = torch.tensor([[True] * 4 + [False] * 2] * 2)
    other = motion.clone()
    other[:, 4:] = 100.0  # garbage in padded frames
    a = model.embed_motion(motion, mask)
    b = model.embed_motion(other, mask)
    assert torch.allclose(a, b, atol=1e-5)


def _toy_batch(n: int, g: torch.Generator, classes: int = 4, frames: int = 8):
    """Class k: a sinusoid with frequency k+1 in feature k, plus noise; text = one-hot(k)."""
    labels = torch.randint(0, classes, (n,), generator=g)
    tt = torch.linspace(0, 2 * math.pi, frames)
    motion = 0.3 * torch.randn(n, frames, classes, generator=g)
    wave = torch.sin((labels.float() + 1).view(-1, 1) * tt)  # (n, frames)
    motion[torch.arange(n), :, labels] += wave
    text = torch.nn.functional.one_hot(labels, classes).float().unsqueeze(1)  # (n, 1, classes)
    return motion, Condition(text_tokens=text, text_mask=torch.ones(n, 1, dtype=torch.bool)), labels


def _retrieval_accuracy(model, motion, labels, classes=4):
    with torch.no_grad():
        m = torch.nn.functional.normalize(model.embed_motion(motion), dim=-1)
        texts = torch.eye(classes).unsqueeze(1)
        t = torch.nn.functional.normalize(model.embed_text(Condition(text_tokens=texts)), dim=-1)
        return (m @ t.T).argmax(1).eq(labels).float().mean().item()


def test_brief_training_raises_retrieval_accuracy():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    cfg = AlignmentConfig(
        embed_dim=32, d_model=32, num_heads=2, ff_dim=64, text_hidden=32, dropout=0.0
    )
    model = MotionTextAlignment(motion_dim=4, text_dim=4, config=cfg)
    test_motion, _, test_labels = _toy_batch(400, torch.Generator().manual_seed(99))
    before = _retrieval_accuracy(model.eval(), test_motion, test_labels)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    model.train()
    first = last = None
    for i in range(60):
        motion, cond, _ = _toy_batch(64, g)
        out = model(motion, cond)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        if i == 0:
            first = out.loss.item()
        last = out.loss.item()
    after = _retrieval_accuracy(model.eval(), test_motion, test_labels)
    assert after > 0.9 and after > before + 0.3, (before, after)  # chance = 0.25
    assert last < first
    assert model.log_temperature.grad is not None  # the temperature is learned
