"""Scene-aware synthetic sequences: goal plans, the check-and-resample loop, goal captions."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoisynth.data.objects import ProceduralObject, builtin_object
from hoisynth.data.sequence import HOISequence
from hoisynth.data.synth.choreography import Choreography
from hoisynth.scene import Scene, sample_scene
from hoisynth.scene.paths import object_clearance
from hoisynth.scene.synth import (
    SceneSynthConfig,
    compose_in_scene,
    goal_action,
    plan_goal_choreography,
    planner_or_raise,
)
from hoisynth.scene.texts import goal_texts
from hoisynth.text.prompt import parse_prompt

OBJ = builtin_object("can_small")


def test_goal_plans_end_in_the_goal_and_clear_the_scene():
    local = np.asarray(OBJ.mesh.vertices, float)
    made = 0
    for seed in range(5):
        scene = sample_scene(seed)
        for goal in scene.goals:
            rng = np.random.default_rng(seed)
            plan = plan_goal_choreography(
                "right", np.array([0.0, 0.04, 0.0]), 0.3, local, scene, goal, rng
            )
            if plan is None:
                continue
            made += 1
            times = np.arange(0.0, plan.duration, 0.05)
            pos, rot = plan.object_track.sample(times)
            assert goal.contains(pos[-1], tol=1e-9)
            assert [h.side for h in plan.holds] == ["right"]
            assert plan.holds[0].start == plan.grasp_time < plan.holds[0].end < plan.duration
            # The generator turns the object by its yaw after the plan's rotation.
            clear = object_clearance(local, pos, scene, rot * Rotation.from_euler("z", 0.3))
            assert clear.min() >= -5e-4  # never inside the scene, touching only to stand
    assert made >= 5


@dataclass
class _Spec:
    index: int
    split: str
    object_name: str
    action: str
    active_hands: str
    seed: int


@dataclass
class _Kin:
    hand: object = None


def _object_only(
    spec: _Spec,
    obj: ProceduralObject,
    grasps: None,
    kin: _Kin,
    config: None,
    planner: Callable[..., Choreography] | None = None,
    sink: float = 0.0,
) -> HOISequence:
    """A stand-in for compose_sequence without hands: the object follows the plan."""
    rng = np.random.default_rng(spec.seed)
    start = np.array([0.0, 0.04, 0.0])
    if planner is not None:
        plan = planner_or_raise(planner(start, 0.0, rng))
        pos, rot = plan.object_track.sample(np.arange(0.0, plan.duration, 0.05))
    else:
        z = np.concatenate([np.linspace(0, 0.15, 20), np.linspace(0.15, 0, 20)]) - sink
        pos, rot = start + np.stack([np.zeros(40), np.zeros(40), z], 1), None
    t = len(pos)
    return HOISequence(
        fps=20.0,
        object_name=obj.name,
        object_transl=pos,
        object_orient=np.zeros((t, 3)) if rot is None else rot.as_rotvec(),
        hands={},
        object_vertices=np.asarray(obj.mesh.vertices),
        object_faces=np.asarray(obj.mesh.faces),
        labels={"action": spec.action, "active_hands": spec.active_hands},
        metadata={"seed": spec.seed},
    )


def test_goal_placements_carry_scene_goal_labels_and_captions():
    cfg = SceneSynthConfig(goal_prob=1.0)
    goals = 0
    for seed in range(6):
        spec = _Spec(0, "train", OBJ.name, "lift_place", "left", seed)
        seq = compose_in_scene(_object_only, spec, OBJ, None, _Kin(), None, cfg)
        scene = Scene.from_dict(seq.metadata["scene"])
        check = seq.labels["scene_check"]
        assert check["object_scene_max_depth_mm"] <= 2.0
        if "scene_goal" not in seq.labels:
            assert seq.labels.get("scene_fallback") or not scene.goals
            continue
        goals += 1
        goal = scene.goal(seq.labels["scene_goal"])
        assert seq.labels["action"] == goal_action() and check["goal_success"]
        assert goal.contains(seq.object_transl[-1], tol=1e-6)
        for level in ("simple", "detailed"):
            assert all(goal.phrase in text for text in seq.texts[level])
        for text in seq.texts["detailed"]:
            assert parse_prompt(text).hands == "left"
    assert goals >= 4


def test_a_sequence_that_always_collides_falls_back_to_the_table():
    spec = _Spec(0, "train", OBJ.name, "drink", "right", 5)

    def sinking(*args: Any, **kwargs: Any) -> HOISequence:
        return _object_only(*args, **kwargs, sink=0.01)  # 1 cm into the table

    seq = compose_in_scene(sinking, spec, OBJ, None, _Kin(), None, SceneSynthConfig(tries=3))
    assert seq.labels["scene_fallback"] is True
    assert seq.metadata["scene"]["name"] == "table"
    assert seq.labels["scene_check"]["object_scene_max_depth_mm"] == pytest.approx(10.0, abs=1e-3)


@pytest.mark.parametrize("hands", ["right", "left", "both"])
def test_goal_captions_read_as_a_move_with_the_named_hands(hands):
    rng = np.random.default_rng(0)
    for phrase in (
        "on the top shelf",
        "to the left of the red box",
        "to the right of the blue box",
    ):
        texts = goal_texts("mug", hands, phrase, rng, n=3)
        for text in texts["simple"] + texts["detailed"]:
            assert parse_prompt(text).action == "move", text
        for text in texts["detailed"] + texts["grasp"]:
            assert parse_prompt(text).hands == hands, text


def test_generate_with_a_scene_reads_it_then_says_the_model_has_no_scene_input(tmp_path):
    from typer.testing import CliRunner

    from hoisynth.cli import app

    path = sample_scene(1).save(tmp_path / "scene.json")
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app,
        ["generate", "The person lifts the mug.", "--scene", str(path), "--out", str(out),
         "--scene-guidance", "off"],
    )  # fmt: skip
    assert result.exit_code == 2 and "has no scene input" in result.output
    assert not out.exists()
    (tmp_path / "bad.json").write_text("{}")
    result = CliRunner().invoke(
        app,
        [
            "generate",
            "The person lifts the mug.",
            "--scene",
            str(tmp_path / "bad.json"),
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 2 and "not a hoisynth scene" in result.output
