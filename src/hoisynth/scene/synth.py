"""Synthetic sequences in scenes: collision-aware choreography, goal placements, checks.

:func:`compose_in_scene` wraps the generator's ``compose_sequence``: for each try it samples a
scene from the sequence's seed (:func:`~hoisynth.scene.sampler.sample_scene`, its own random
stream, so the scene-less data is unchanged), turns lift-and-place sequences into **goal
placements** with probability ``goal_prob`` when the scene has a goal the object fits
(:func:`plan_goal_choreography`: a carry path that clears every part by ``margin``, from
:func:`~hoisynth.scene.paths.plan_carry`), composes the sequence and **checks it against the
scene's SDF**: every hand and object vertex of every frame must be at most ``max_depth``
(2 mm) inside the scene, and a goal placement must end in its region. A failed check resamples
the scene and the sequence's own draws (grasp, timing; up to ``tries``); when every try fails the sequence keeps the plain table
(:func:`~hoisynth.scene.sampler.table_only`) and says so in ``labels["scene_fallback"]``.

A kept sequence carries its scene in ``metadata["scene"]`` (:meth:`Scene.to_dict`), its
checks in ``labels["scene_check"]`` and, for a goal placement, ``labels["scene_goal"]``, the
action ``move`` and captions that name the goal (:mod:`hoisynth.scene.texts`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from hoisynth.scene.format import GoalRegion, Scene
from hoisynth.scene.metrics import COLLISION_DEPTH, sequence_scene_metrics
from hoisynth.scene.paths import choose_goal_point, plan_carry
from hoisynth.scene.sampler import add_obstacle_in_path, sample_scene, table_only
from hoisynth.scene.texts import goal_texts

if TYPE_CHECKING:
    from hoisynth.data.objects import ProceduralObject
    from hoisynth.data.sequence import HOISequence
    from hoisynth.data.synth.choreography import Choreography
    from hoisynth.data.synth.generate import (
        HandKinematics,
        ObjectGrasps,
        SequenceSpec,
        SynthConfig,
    )
    from hoisynth.hands.base import HandModel

SCENE_SALT = 16  # the scene's random stream: default_rng([sequence seed, SCENE_SALT, try])
#: Actions a scene may turn into a goal placement.
GOAL_FROM = ("lift_place", "move")


@dataclass
class SceneSynthConfig:
    goal_prob: float = 0.6
    tries: int = 6
    margin: float = 0.02
    max_depth: float = COLLISION_DEPTH
    #: a goal placement gets a box between the object's start and its goal
    #: (:func:`~hoisynth.scene.sampler.add_obstacle_in_path`) that the carry must clear
    obstacle_in_path: bool = False


def goal_action() -> str:
    """The action class of a goal placement: ``move`` when the generator has it."""
    from hoisynth.data.synth.choreography import ACTIONS

    return "move" if "move" in ACTIONS else "lift_place"


def plan_goal_choreography(
    active_hands: str,
    start: np.ndarray,
    yaw: float,
    local: np.ndarray,
    scene: Scene,
    goal: GoalRegion,
    rng: np.random.Generator,
    margin: float = 0.02,
) -> Choreography | None:
    """A :class:`~hoisynth.data.synth.choreography.Choreography` that lifts the object from
    ``start``, carries it clear of the scene and sets it down in ``goal``; None when the object
    does not fit there or no carry height clears the scene. Its plan steps are those of a lift
    and place (the captions are replaced by :func:`goal_texts`)."""
    from hoisynth.data.synth.choreography import Choreography, HoldInterval, StepLabel
    from hoisynth.data.synth.trajectory import PoseTrack

    verts = Rotation.from_euler("z", yaw).apply(np.asarray(local, float))
    target = choose_goal_point(goal, verts, scene, rng, margin=margin / 2)
    if target is None:
        return None
    carry = plan_carry(start, target, verts, scene, rng, margin=margin)
    if carry is None:
        return None
    ident = Rotation.identity()
    grasp_time = float(rng.uniform(1.3, 2.2))
    t = grasp_time + float(rng.uniform(0.05, 0.15))
    track = PoseTrack().add(0.0, start, ident).hold(t)
    _, up, over, near, end = carry.waypoints
    reach = float(np.linalg.norm((over - up)[:2]))
    for point, dt in (
        (up, rng.uniform(0.6, 0.9)),
        (over, 0.6 + 1.4 * reach + rng.uniform(0, 0.2)),
        (near, rng.uniform(0.5, 0.8)),
        (end, rng.uniform(0.35, 0.55)),
    ):
        t += float(dt)
        track.add(t, point, ident)
    t += float(rng.uniform(0.1, 0.3))
    track.hold(t)
    holders = ["right", "left"] if active_hands == "both" else [active_hands]
    duration = t + float(rng.uniform(0.8, 1.1))
    track.hold(duration)
    return Choreography(
        action="lift_place",
        active_hands=active_hands,
        object_track=track,
        holds=[HoldInterval(h, grasp_time, t) for h in holders],
        grasp_time=grasp_time,
        duration=duration,
        steps=[StepLabel("lift", active_hands), StepLabel("place", active_hands, "table")],
        details={"target": goal.name, "carry_height": f"{carry.height:.3f}"},
    )


def check_in_scene(
    seq: HOISequence,
    scene: Scene,
    hand_model: HandModel,
    goal: GoalRegion | None,
    max_depth: float = COLLISION_DEPTH,
) -> tuple[bool, dict[str, Any]]:
    """(passes, metrics): no hand/object vertex deeper than ``max_depth`` in the scene on any
    frame, and the goal (if any) reached."""
    m = sequence_scene_metrics(seq, scene, hand_model, goal, threshold=max_depth)
    ok = m["object_scene_max_depth_mm"] <= max_depth * 1000.0
    ok = ok and m.get("hand_scene_max_depth_mm", 0.0) <= max_depth * 1000.0
    if goal is not None:
        ok = ok and bool(m["goal_success"])
    return bool(ok), m


def compose_in_scene(
    compose: Callable[..., HOISequence],
    spec: SequenceSpec,
    obj: ProceduralObject,
    grasps: ObjectGrasps,
    kin: HandKinematics,
    config: SynthConfig,
    scene_config: SceneSynthConfig | None = None,
) -> HOISequence:
    """One sequence in a sampled scene (see the module docstring). ``compose`` is the
    generator's ``compose_sequence(spec, obj, grasps, kin, config, planner=None)``."""
    cfg = scene_config or SceneSynthConfig(
        goal_prob=float(getattr(config, "scene_goal_prob", SceneSynthConfig.goal_prob)),
        obstacle_in_path=bool(getattr(config, "scene_obstacle_in_path", False)),
    )
    local = np.asarray(obj.mesh.vertices, float)
    checks: list[dict[str, Any]] = []
    for attempt in range(cfg.tries):
        rng = np.random.default_rng([int(spec.seed), SCENE_SALT, attempt])
        scene = sample_scene(rng)
        goal = None
        if spec.action in GOAL_FROM and scene.goals and rng.random() < cfg.goal_prob:
            goal = scene.goals[int(rng.integers(len(scene.goals)))]
        planner = None
        # The planner may add an obstacle between the start and the goal: the scene the
        # sequence is checked against and saved with is the one it planned in.
        planned = [scene]
        if goal is not None:

            def planner(
                start: np.ndarray,
                yaw: float,
                seq_rng: np.random.Generator,
                _scene: Scene = scene,
                _goal: GoalRegion = goal,
                _rng: np.random.Generator = rng,
                _planned: list[Scene] = planned,
            ) -> Choreography:
                if cfg.obstacle_in_path:
                    radius = float(np.linalg.norm(local[:, :2], axis=1).max())
                    with_box = add_obstacle_in_path(_scene, start, _goal.center, _rng, radius)
                    if with_box is None:
                        raise _NoPlan()
                    _scene = _planned[0] = with_box
                return planner_or_raise(
                    plan_goal_choreography(
                        spec.active_hands, start, yaw, local, _scene, _goal, seq_rng, cfg.margin
                    )
                )

        # Later tries also redraw the sequence itself (grasp, timing, amplitudes).
        spec_try = spec if attempt == 0 else replace(spec, seed=int(rng.integers(2**31)))
        try:
            seq = compose(spec_try, obj, grasps, kin, config, planner=planner)
        except _NoPlan:
            checks.append({"attempt": attempt, "why": "no carry path"})
            continue
        scene = planned[0]
        ok, m = check_in_scene(seq, scene, kin.hand, goal, cfg.max_depth)
        if ok:
            return _finish(seq, scene, goal, m, attempt, obj, spec, rng)
        checks.append(
            {
                "attempt": attempt,
                "why": "collision" if goal is None or m.get("goal_success") else "goal missed",
            }
        )
    seq = compose(spec, obj, grasps, kin, config)
    scene = table_only()
    _, m = check_in_scene(seq, scene, kin.hand, None, cfg.max_depth)
    seq = _finish(seq, scene, None, m, cfg.tries, obj, spec, None)
    seq.labels["scene_fallback"] = True
    return seq


class _NoPlan(Exception):
    """The goal planner found no placement (the caller resamples the scene)."""


def planner_or_raise(plan: Choreography | None) -> Choreography:
    """The plan, or :class:`_NoPlan` when there is none (the generator's planner hook raises)."""
    if plan is None:
        raise _NoPlan()
    return plan


def _finish(
    seq: HOISequence,
    scene: Scene,
    goal: GoalRegion | None,
    metrics: dict[str, Any],
    attempt: int,
    obj: ProceduralObject,
    spec: SequenceSpec,
    rng: np.random.Generator | None,
) -> HOISequence:
    seq.metadata = {**seq.metadata, "scene": scene.to_dict()}
    check = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in metrics.items()}
    labels = {**seq.labels, "scene_check": {**check, "attempt": attempt}}
    if goal is not None:
        labels.update(action=goal_action(), scene_goal=goal.name, detail_target=goal.name)
        seq = replace(seq, texts=goal_texts(obj.caption_name, spec.active_hands, goal.phrase, rng))
    seq.labels = labels
    return seq
