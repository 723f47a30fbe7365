"""The model shipped in the package loads and has learned to reach for and hold objects."""

from __future__ import annotations

import numpy as np
import pytest

from hoisynth.pipeline import GenerationConfig, HOIPipeline


@pytest.fixture(scope="module")
def default_pipe() -> HOIPipeline:
    return HOIPipeline.from_pretrained("default")


def test_default_model_is_small_and_complete() -> None:
    from hoisynth.pipeline import DEFAULT_MODEL_DIR

    size = sum(p.stat().st_size for p in DEFAULT_MODEL_DIR.rglob("*") if p.is_file())
    assert size < 25 * 2**20
    assert {p.name for p in DEFAULT_MODEL_DIR.iterdir()} >= {"grasp", "full", "bps.npz"}


def test_default_model_reaches_the_object(default_pipe) -> None:
    from hoisynth.data.stats import hand_object_distances

    cfg = GenerationConfig(steps=20)
    seqs = default_pipe.generate(
        "The person picks up the mug with their right hand and puts it back.",
        "mug_medium",
        3,
        0,
        cfg,
    )
    closest_start, closest_grasp = [], []
    for seq in seqs:
        seq.validate()
        g = seq.labels["grasp_frame"]
        dist = hand_object_distances(seq, default_pipe.hand_model, np.array([0, g]))
        nearest = np.min([d.min(axis=1) for d in dist.values()], axis=0)  # (2,) over hands
        closest_start.append(nearest[0])
        closest_grasp.append(nearest[1])
    # Hands start away from the object (rest pose) and touch it when the grasp is done:
    # a random network would not bring any vertex within a centimetre of the surface.
    assert np.mean(closest_start) > 0.05
    assert np.median(closest_grasp) < 0.01, closest_grasp
