"""A tiny synthetic dataset shared by the data, feature and model tests (built once per session)."""

from __future__ import annotations

from pathlib import Path

from hoisynth.data.synth.generate import SynthConfig, generate_dataset

#: One training object and one unseen-object test object (see ``object_split``).
TINY_OBJECTS = ["glass_medium", "cylinder_medium"]


#: The data-v2 two-hand rule, which the fixtures' tests were written against (their two-hand
#: cylinder, the lift-and-place the simulator tests replay) and which needs no pair grasps (fast);
#: the v3 rule is tested on its own in test_synth_two_hands.py.
V2_TWO_HANDS = {"two_hand_min_size_m": 0.10, "two_hand_share": 0.20, "two_hand_clearance_m": None}


def tiny_config(num_train: int = 6, num_test: int = 2) -> SynthConfig:
    return SynthConfig(
        num_train=num_train,
        num_test=num_test,
        seed=3,
        workers=1,
        objects=TINY_OBJECTS,
        grasp_steps=60,
        grasp_candidates=2,
        texts_per_level=2,
        **V2_TWO_HANDS,
    )


def make_tiny_dataset(root: Path) -> Path:
    return generate_dataset(root / "tiny", tiny_config(), progress=False)
