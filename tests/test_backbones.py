"""Tests for the denoising backbones (UNet1D, MDM transformer, DiT) and their registry."""

from __future__ import annotations

import json

import pytest
import torch

from hoisynth.errors import ModelConfigError
from hoisynth.models import (
    Condition,
    DiT,
    backbone_spec,
    build_backbone,
    build_backbone_from_spec,
    count_parameters,
    list_backbones,
)
from hoisynth.models.dit import ContextTokens
from hoisynth.models.unet1d import Downsample, UNet1D

TINY = ["unet1d-tiny", "transformer-tiny", "dit-tiny"]
D, DT, DO, DE = 12, 16, 20, 5


def make_cond(b: int, seed: int = 0, length: int = 7, drop=None) -> Condition:
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(b, length, dtype=torch.bool)
    mask[1:, length // 2 :] = False
    return Condition(
        text_tokens=torch.randn(b, length, DT, generator=g),
        text_mask=mask,
        text_pooled=torch.randn(b, DT, generator=g),
        object_code=torch.randn(b, DO, generator=g),
        extra=torch.randn(b, DE, generator=g),
        drop=drop,
    )


def build(name: str, seed: int = 0, **kw) -> torch.nn.Module:
    torch.manual_seed(seed)
    return build_backbone(name, D, DT, DO, DE, **kw).eval()


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny models are dominated by per-op overhead; extra threads only add contention."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def randomise_zero_inits(net: torch.nn.Module, seed: int = 1) -> None:
    """Perturb every parameter so zero-initialised gates/projections do not hide a signal path."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.05)


@pytest.mark.parametrize("name", TINY)
@pytest.mark.parametrize("length", [1, 37, 50, 200])
def test_output_shape_any_length(name: str, length: int) -> None:
    net = build(name)
    x, t = torch.randn(3, length, D), torch.rand(3)
    assert net(x, t, make_cond(3)).shape == (3, length, D)
    assert net(x, t, None).shape == (3, length, D)
    assert torch.isfinite(net(x, t, make_cond(3))).all()


@pytest.mark.parametrize("name", TINY)
def test_padded_frames_do_not_influence_real_frames(name: str) -> None:
    net = build(name)
    randomise_zero_inits(net)
    lengths = [37, 20, 29]
    x, t = torch.randn(3, 37, D), torch.rand(3)
    mask = torch.arange(37)[None] < torch.tensor(lengths)[:, None]
    cond = make_cond(3)
    cond.frame_mask = mask
    out = net(x, t, cond)
    x2 = torch.where(mask[..., None], x, 100.0 * torch.randn_like(x))
    out2 = net(x2, t, cond)
    real = mask[..., None].expand_as(out)
    torch.testing.assert_close(out[real], out2[real], atol=1e-5, rtol=1e-5)
    assert torch.all(out[~real] == 0)
    # Padding is equivalent to running the short sequence alone.
    short = Condition(**{**cond.__dict__, "frame_mask": None}).map(lambda v: v[1:2])
    alone = net(x[1:2, :20], t[1:2], short)
    torch.testing.assert_close(alone[0], out[1, :20], atol=1e-5, rtol=1e-4)
    # Sanity: without the mask the same change does reach the real frames.
    cond.frame_mask = None
    assert not torch.allclose(net(x, t, cond)[real], net(x2, t, cond)[real], atol=1e-3)


def test_dit_adaln_zero_starts_as_identity() -> None:
    """At init every DiT block is the identity: the block stack returns its input exactly, so the
    network is 'identity up to the final projection', and the zero final projection outputs 0."""
    net = build("dit-tiny", context_dim=8)
    x, t, cond = torch.randn(2, 37, D), torch.rand(2), make_cond(2)
    ctx = ContextTokens(torch.randn(2, 4, 8))
    h, c, fmask, tokens, tmask = net.embed(x, t, cond, ctx)
    assert torch.equal(net.forward_blocks(h, c, fmask, tokens, tmask), h)
    assert torch.equal(net(x, t, cond, ctx), torch.zeros_like(x))
    # Sanity: once the modulation is non-zero the blocks are no longer the identity.
    randomise_zero_inits(net)
    h, c, fmask, tokens, tmask = net.embed(x, t, cond, ctx)
    assert not torch.allclose(net.forward_blocks(h, c, fmask, tokens, tmask), h, atol=1e-4)


@pytest.mark.parametrize("name", TINY)
def test_drop_gives_condition_independent_output(name: str) -> None:
    net = build(name)
    randomise_zero_inits(net)
    x, t = torch.randn(3, 37, D), torch.rand(3)
    all_drop = torch.ones(3, dtype=torch.bool)
    a = net(x, t, make_cond(3, seed=1, drop=all_drop))
    b = net(x, t, make_cond(3, seed=2, drop=all_drop))
    torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(a, net(x, t, None), atol=1e-5, rtol=1e-5)
    # Not dropped: the condition matters.
    c1, c2 = net(x, t, make_cond(3, seed=1)), net(x, t, make_cond(3, seed=2))
    assert (c1 - c2).abs().max() > 1e-3
    # Per-row drop: dropped row equals the null output, kept rows equal the conditional output.
    mixed = net(x, t, make_cond(3, seed=1, drop=torch.tensor([True, False, False])))
    torch.testing.assert_close(mixed[0], a[0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(mixed[1:], c1[1:], atol=1e-5, rtol=1e-5)


def test_dit_context_token_hook() -> None:
    net = build("dit-tiny", context_dim=8)
    randomise_zero_inits(net)
    x, t, cond = torch.randn(2, 37, D), torch.rand(2), make_cond(2)
    ctx1, ctx2 = ContextTokens(torch.randn(2, 4, 8)), ContextTokens(torch.randn(2, 4, 8))
    assert (net(x, t, cond, ctx1) - net(x, t, cond, ctx2)).abs().max() > 1e-3
    cond.drop = torch.ones(2, dtype=torch.bool)
    torch.testing.assert_close(net(x, t, cond, ctx1), net(x, t, cond, ctx2))
    with pytest.raises(ModelConfigError):
        build("dit-tiny")(x, t, cond, ctx1)


@pytest.mark.parametrize("name", TINY)
def test_gradients_reach_all_parameters(name: str) -> None:
    kw = {"context_dim": 8, "use_pooled_text": True} if name.startswith("dit") else {}
    net = build(name, **kw).train()
    x, t, y = torch.randn(4, 37, D), torch.rand(4), torch.randn(4, 37, D)
    cond = make_cond(4, drop=torch.tensor([True, False, False, False]))
    cond.frame_mask = torch.arange(37)[None] < torch.tensor([37, 30, 25, 37])[:, None]
    extra = (ContextTokens(torch.randn(4, 3, 8)),) if kw else ()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    # Zero-initialised gates/projections block gradients at step 0; a few steps open them.
    for _ in range(4):
        opt.zero_grad()
        ((net(x, t, cond, *extra) - y) ** 2).mean().backward()
        opt.step()
    opt.zero_grad()
    ((net(x, t, cond, *extra) - y) ** 2).mean().backward()
    dead = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not dead, dead


def _smooth_batch(length: int = 37, b: int = 4):
    g = torch.Generator().manual_seed(0)
    s = torch.linspace(0, 1, length)[None, :, None]
    freq = torch.rand(b, 1, D, generator=g) * 3 + 0.5
    phase = torch.rand(b, 1, D, generator=g) * 6.28
    clean = torch.sin(6.28 * freq * s + phase)
    t = torch.rand(b, generator=g)
    noisy = (1 - t)[:, None, None] * clean + t[:, None, None] * torch.randn(
        b, length, D, generator=g
    )
    return noisy, t, make_cond(b), clean


@pytest.mark.parametrize("name", TINY)
def test_tiny_backbone_overfits_fixed_batch(name: str) -> None:
    net = build(name).train()
    x, t, cond, clean = _smooth_batch()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(100):
        loss = ((net(x, t, cond) - clean) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10, (losses[0], losses[-1])


@pytest.mark.parametrize("name", TINY)
def test_seeded_build_is_deterministic(name: str) -> None:
    a, b, c = build(name, seed=3), build(name, seed=3), build(name, seed=4)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert any(not torch.equal(sa[k], sc[k]) for k in sa)
    x, t = torch.randn(2, 37, D), torch.rand(2)
    assert torch.equal(a(x, t, make_cond(2)), b(x, t, make_cond(2)))


def test_registry_names_overrides_and_specs() -> None:
    names = set(list_backbones())
    assert {
        "unet1d-diffh2o",
        "unet1d-tiny",
        "transformer-mdm",
        "transformer-tiny",
        "dit-flowhoi-512",
        "dit-flowhoi-256",
        "dit-tiny",
    } <= names
    with pytest.raises(ModelConfigError, match="unknown backbone"):
        build_backbone("dit-huge", D, DT, DO)
    with pytest.raises(ModelConfigError, match="num_layerz"):
        build_backbone("dit-tiny", D, DT, DO, num_layerz=3)
    net = build("dit-tiny", num_layers=3)
    assert len(net.blocks) == 3
    spec = json.loads(json.dumps(backbone_spec(net)))
    clone = build_backbone_from_spec(spec).eval()
    clone.load_state_dict(net.state_dict())
    x, t = torch.randn(2, 11, D), torch.rand(2)
    assert torch.equal(clone(x, t, make_cond(2)), net(x, t, make_cond(2)))
    unet = build("unet1d-tiny")
    assert (
        build_backbone_from_spec(json.loads(json.dumps(backbone_spec(unet)))).config == unet.config
    )
    with pytest.raises(ModelConfigError):
        build_backbone_from_spec({"kind": "gan", "config": {}})


def test_bad_inputs_raise_model_config_error() -> None:
    net = build("dit-tiny")
    t = torch.rand(2)
    with pytest.raises(ModelConfigError, match="feature dimension"):
        net(torch.randn(2, 10, D + 1), t, None)
    bad = make_cond(2)
    bad.text_tokens = torch.randn(2, 7, DT + 3)
    with pytest.raises(ModelConfigError, match="text"):
        net(torch.randn(2, 10, D), t, bad)
    with pytest.raises(ModelConfigError, match="drop"):
        net(torch.randn(2, 10, D), t, make_cond(2, drop=torch.ones(3, dtype=torch.bool)))
    with pytest.raises(ModelConfigError, match="num_heads"):
        build("dit-tiny", num_heads=5)


def _dit_expected_params(feature_dim, text_dim, object_dim, d, ff, layers, obj_proj, freq):
    """Closed-form DiT parameter count (independent of the module code)."""
    lin = lambda i, o: i * o + o  # noqa: E731
    time = lin(freq, d) + lin(d, d)
    text = lin(text_dim, d) + d
    obj = lin(object_dim, obj_proj) + obj_proj
    block = 8 * lin(d, d) + lin(d, ff) + lin(ff, d) + lin(d, 9 * d)
    final = lin(d, 2 * d) + lin(d, feature_dim)
    return time + text + obj + lin(feature_dim + obj_proj, d) + layers * block + final


def test_paper_preset_sizes_and_parameter_counts() -> None:
    # Meta tensors: the architecture without allocating the 258M-parameter UNet.
    with torch.device("meta"):
        dit512 = build_backbone("dit-flowhoi-512", 117, 1024, 1024)
        dit256 = build_backbone("dit-flowhoi-256", 117, 1024, 1024)
        unet_i = build_backbone("unet1d-diffh2o", 99, 512, 1024)
        unet_g = build_backbone("unet1d-diffh2o-grasp", 99, 512, 1024)
    assert count_parameters(dit512) == _dit_expected_params(117, 1024, 1024, 512, 1024, 8, 256, 256)
    assert count_parameters(dit256) == _dit_expected_params(117, 1024, 1024, 256, 512, 8, 256, 256)
    # Table 6: interaction 512 x (2,2,2,2) -> 1024 channels on 4 levels (3 downsamplings);
    # grasping 256 x (1,1,1) -> 256 channels on 3 levels (2 downsamplings).
    for net, chans, downs in ((unet_i, 1024, 3), (unet_g, 256, 2)):
        assert isinstance(net, UNet1D)
        assert net.input_conv.out_channels == chans
        assert sum(isinstance(m, Downsample) for m in net.modules()) == downs
        assert net.config.downsample_factor == 2**downs
    assert count_parameters(unet_i) > 10 * count_parameters(unet_g)
    # The 512-wide DiT is small enough to instantiate and run once for real.
    torch.manual_seed(0)
    real = build_backbone("dit-flowhoi-512", 117, 1024, 1024).eval()
    assert isinstance(real, DiT)
    x = torch.randn(1, 200, 117)
    cond = Condition(
        text_tokens=torch.randn(1, 9, 1024),
        text_mask=torch.ones(1, 9, dtype=torch.bool),
        object_code=torch.randn(1, 1024),
    )
    with torch.no_grad():
        out = real(x, torch.rand(1), cond)
    assert out.shape == x.shape and torch.equal(out, torch.zeros_like(out))
