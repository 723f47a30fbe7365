"""Write fake MANO pickles with the official files' keys, shapes and dtypes (for tests only).

The fake hand is a capped tube along +x: 48 rings of 16 vertices, an apex vertex closing the far
end and 9 extra vertices splitting faces, giving MANO's 778 vertices and 1538 faces with one
16-vertex open loop at the wrist end (x = 0). ``shapedirs`` is pickled as a chumpy ``Ch``-like
object: a class named ``chumpy.ch.Ch`` exists in ``sys.modules`` only while pickling, so the
loader is exercised without chumpy installed.
"""

from __future__ import annotations

import contextlib
import pickle
import sys
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

from hoisynth._io import atomic_write_bytes

NUM_VERTS = 778
NUM_FACES = 1538
RING = 16
NUM_RINGS = 48
# Ring index of each of the 16 skeleton joints (MANO order: wrist, index, middle, pinky, ring,
# thumb, 3 joints each): the chains run up the tube, so parents always sit nearer the wrist.
JOINT_RINGS = (2, 14, 24, 33, 15, 25, 34, 12, 20, 28, 13, 22, 31, 8, 17, 26)
KINTREE_ROOT = 4294967295  # the official files mark the root's parent with uint32 -1


def _tube_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(778, 3) vertices, (1538, 3) faces (outward), (778,) ring coordinate of each vertex."""
    t = np.linspace(0.0, 1.0, NUM_RINGS)
    xs = 0.15 * t
    # Capsule-like profile: constant radius that rounds off towards the tip.
    radius = 0.02 * np.sqrt(np.clip(1.0 - ((t - 0.55) / 0.47).clip(0.0) ** 2, 0.05, 1.0))
    ang = 2.0 * np.pi * np.arange(RING) / RING
    verts = [
        np.stack([np.full(RING, x), r * np.cos(ang), r * np.sin(ang)], axis=1)
        for x, r in zip(xs, radius, strict=True)
    ]
    verts.append(np.array([[0.158, 0.0, 0.0]]))  # apex closing the tip
    v = np.concatenate(verts)
    ring_of = np.concatenate([np.repeat(np.arange(NUM_RINGS, dtype=float), RING), [NUM_RINGS]])
    faces = []
    for k in range(NUM_RINGS - 1):
        for i in range(RING):
            a, b = k * RING + i, k * RING + (i + 1) % RING
            c, d = a + RING, b + RING
            # a -> b runs counter-clockwise about +x and a -> c runs along +x, so (a, b, c) has
            # the outward normal (e_theta x e_x points away from the axis).
            faces += [(a, b, c), (b, d, c)]
    apex = NUM_RINGS * RING
    last = (NUM_RINGS - 1) * RING
    faces += [(last + i, last + (i + 1) % RING, apex) for i in range(RING)]
    f = np.array(faces, dtype=np.int64)
    # Split 9 faces at their centroids: +1 vertex and +2 faces each, to reach MANO's counts.
    extra_v, extra_ring = [], []
    for n, fi in enumerate(range(100, 100 + 9 * 50, 50)):
        a, b, c = f[fi]
        new = len(v) + n
        extra_v.append(v[[a, b, c]].mean(0))
        extra_ring.append(ring_of[[a, b, c]].mean())
        f[fi] = (a, b, new)
        f = np.concatenate([f, [(b, c, new), (c, a, new)]])
    v = np.concatenate([v, np.array(extra_v)])
    ring_of = np.concatenate([ring_of, extra_ring])
    assert v.shape == (NUM_VERTS, 3) and f.shape == (NUM_FACES, 3)
    return v, f, ring_of


def fake_mano_dict(side: str, seed: int = 0) -> dict[str, Any]:
    """The entries of a fake MANO pickle; the left side mirrors the right of the same seed."""
    rng = np.random.default_rng(seed)
    v, f, ring_of = _tube_mesh()
    # Skinning: Gaussian falloff in ring distance to each joint, rows normalised.
    joint_rings = np.asarray(JOINT_RINGS, dtype=float)
    logits = -((ring_of[:, None] - joint_rings[None]) ** 2) / (2.0 * 2.5**2)
    weights = np.exp(logits)
    weights /= weights.sum(1, keepdims=True)
    rows, cols, vals = [], [], []
    for j, ring in enumerate(JOINT_RINGS):  # each joint is the centre of its ring
        ids = np.arange(ring * RING, (ring + 1) * RING)
        rows += [j] * RING
        cols += ids.tolist()
        vals += [1.0 / RING] * RING
    j_regressor = scipy.sparse.csc_matrix((vals, (rows, cols)), shape=(16, NUM_VERTS))
    shapedirs = rng.normal(scale=2e-3, size=(NUM_VERTS, 3, 10))
    posedirs = rng.normal(scale=1e-3, size=(NUM_VERTS, 3, 135))
    components, _ = np.linalg.qr(rng.normal(size=(45, 45)))
    hands_mean = rng.normal(scale=0.2, size=45)
    if side == "left":
        # Mirror image in x, written out independently of hoisynth.hands.mirror.
        s = np.array([-1.0, 1.0, 1.0])
        v = v * s
        f = f[:, [0, 2, 1]]
        shapedirs = shapedirs * s[None, :, None]
        signs = np.einsum("d,r,c->drc", s, s, s).reshape(3, 9)  # offset axis x (R - I) entry
        posedirs = posedirs * np.tile(signs, (1, 15))[None]
        aa = np.tile([1.0, -1.0, -1.0], 15)
        components = components * aa
        hands_mean = hands_mean * aa
    elif side != "right":
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    kintree = np.array(
        [[KINTREE_ROOT, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14], list(range(16))],
        dtype=np.int64,
    )
    return {
        "v_template": v,
        "f": f.astype(np.uint32),
        "J_regressor": j_regressor,
        "weights": weights,
        "posedirs": posedirs,
        "shapedirs": shapedirs,
        "kintree_table": kintree,
        "hands_components": components,
        "hands_mean": hands_mean,
        "hands_coeffs": rng.normal(size=(32, 45)),
        "J": np.asarray(j_regressor @ v),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


class _FakeCh:
    """Pickles like a chumpy ``Ch``: its state dict keeps the array under ``'x'``."""

    def __init__(self, x: np.ndarray) -> None:
        self.x = x
        self._dirty_vars: set[str] = set()


@contextlib.contextmanager
def _fake_chumpy_module() -> Iterator[None]:
    """Register ``chumpy`` / ``chumpy.ch`` (with ``Ch``) in sys.modules just while pickling."""
    saved = {name: sys.modules.get(name) for name in ("chumpy", "chumpy.ch")}
    pkg, mod = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    _FakeCh.__module__, _FakeCh.__qualname__, _FakeCh.__name__ = "chumpy.ch", "Ch", "Ch"
    mod.Ch = _FakeCh  # type: ignore[attr-defined]
    pkg.ch = mod  # type: ignore[attr-defined]
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = pkg, mod
    try:
        yield
    finally:
        for name, old in saved.items():
            if old is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = old


def fake_mano_bytes(
    side: str,
    seed: int = 0,
    *,
    protocol: int = 2,
    chumpy: bool = True,
    legacy_names: bool = True,
    copy_right_shapedirs: bool = False,
) -> bytes:
    """Pickled fake MANO file.

    Args:
        chumpy: store ``shapedirs`` as a chumpy ``Ch``; False stores a plain array.
        legacy_names: rename globals to the module paths of the Python-2 era files
            (``numpy.core.multiarray``, ``scipy.sparse.csc``).
        copy_right_shapedirs: for the left side, store the right side's shapedirs like the
            official ``MANO_LEFT.pkl`` does.
    """
    data = fake_mano_dict(side, seed)
    if copy_right_shapedirs and side == "left":
        data["shapedirs"] = fake_mano_dict("right", seed)["shapedirs"]
    if chumpy:
        with _fake_chumpy_module():
            data["shapedirs"] = _FakeCh(data["shapedirs"])
            blob = pickle.dumps(data, protocol=protocol)
    else:
        blob = pickle.dumps(data, protocol=protocol)
    if legacy_names and protocol <= 3:  # GLOBAL opcodes are "module\nname\n" text
        blob = blob.replace(b"numpy._core.multiarray\n", b"numpy.core.multiarray\n")
        blob = blob.replace(b"scipy.sparse._csc\ncsc_matrix", b"scipy.sparse.csc\ncsc_matrix")
    return blob


def write_fake_mano_pickle(path: str | Path, side: str, seed: int = 0, **kwargs: Any) -> Path:
    """Write a fake MANO pickle to ``path``; options as for :func:`fake_mano_bytes`."""
    out = Path(path)
    atomic_write_bytes(out, fake_mano_bytes(side, seed, **kwargs))
    return out


def write_fake_mano_dir(folder: str | Path, seed: int = 0, **kwargs: Any) -> Path:
    """Write both fake MANO files into ``folder``; returns the folder."""
    root = Path(folder)
    write_fake_mano_pickle(root / "MANO_RIGHT.pkl", "right", seed, **kwargs)
    write_fake_mano_pickle(root / "MANO_LEFT.pkl", "left", seed, **kwargs)
    return root
