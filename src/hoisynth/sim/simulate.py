"""Retarget, simulate K trials and score them: the library entry point behind ``hoisynth simulate``."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from hoisynth.errors import HoisynthError
from hoisynth.sim.grasp import (
    GRASP_MODES,
    GRASP_VARIANTS,
    GraspConfig,
    GraspReport,
    synthesize_grasps,
)
from hoisynth.sim.metrics import (
    MetricConfig,
    SequenceMetrics,
    TrialMetrics,
    aggregate,
    trial_metrics,
)
from hoisynth.sim.motion import HumanMotion
from hoisynth.sim.retarget import RetargetConfig, Retargeting, retarget
from hoisynth.sim.robots import load_robot
from hoisynth.sim.rollout import ControlConfig, TrialRecord, run_trial
from hoisynth.sim.scene import Scene, SceneConfig, build_scene

__all__ = ["SimConfig", "SimResult", "plan_grasps", "simulate", "simulate_retargeted"]


@dataclass
class SimConfig:
    """Everything ``simulate`` needs besides the motion and the robot.

    ``grasp``: ``synth`` replaces the holding windows' grasps by robot grasps synthesised at the
    holding frames (:mod:`hoisynth.sim.grasp`), ``replay`` keeps the retargeted human grasp.
    ``grasp_retries``: with ``synth``, up to this many other contact sets
    (:data:`~hoisynth.sim.grasp.GRASP_VARIANTS`) are tried when a planning rollout of the
    previous one does not hold the object (:func:`plan_grasps`); 0 takes the first.
    ``plan_factors``: (friction scale, mass scale) of that planning rollout: 10 % less friction
    and 10 % more mass than modelled, never one of the scored trials (trial 0 is nominal, the
    others are drawn from 0.8-1.2). The hardest corner of that range, (0.8, 1.2), refused
    grasps that hold in most trials (20 items, Allegro SR 0.55 with it, 0.60 with (0.9, 1.1)).
    """

    trials: int = 10
    seed: int = 0
    grasp: str = "synth"
    grasp_retries: int = len(GRASP_VARIANTS) - 1
    plan_factors: tuple[float, float] = (0.9, 1.1)
    grasp_config: GraspConfig = field(default_factory=GraspConfig)
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    metrics: MetricConfig = field(default_factory=MetricConfig)


@dataclass
class SimResult:
    """One sequence on one robot.

    Attributes:
        robot, sides: what was simulated (``sides`` may be empty: no hand near the object).
        metrics: aggregates over the trials; trials: per trial.
        retarget: retargeting diagnostics (:meth:`Retargeting.summary`).
        seconds: wall time of retargeting (grasp synthesis included) and of simulating all
            trials.
        grasp: grasp synthesis summary (windows tried and accepted; empty for ``replay``).
        records: raw per-frame records (not serialised).
        trajectory: the retargeting that was simulated (not serialised).
    """

    robot: str
    sides: list[str]
    metrics: SequenceMetrics
    trials: list[TrialMetrics]
    retarget: dict[str, float]
    seconds: dict[str, float]
    grasp: dict[str, float] = field(default_factory=dict)
    records: list[TrialRecord] = field(default_factory=list, repr=False)
    trajectory: Retargeting | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """Plain JSON-ready dict (nan becomes None)."""

        def clean(x: object) -> object:
            if isinstance(x, float) and x != x:
                return None
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, list):
                return [clean(v) for v in x]
            return x

        return clean(
            {
                "robot": self.robot,
                "sides": self.sides,
                "metrics": self.metrics.as_dict(),
                "retarget": self.retarget,
                "seconds": self.seconds,
                "grasp": self.grasp,
                "trials": [asdict(t) for t in self.trials],
            }
        )


def reference_com(scene: Scene, motion: HumanMotion, scale: float) -> np.ndarray:
    """(T, 3) the reference object's centre of mass in the scaled world."""
    ipos = scene.model.body_ipos[scene.object_body]
    return np.einsum("tij,j->ti", motion.object_rot, ipos) + motion.object_pos * scale


def _scene(motion: HumanMotion, traj: Retargeting, config: SimConfig) -> tuple[Scene, np.ndarray]:
    scale = traj.world_scale
    robots = {s: load_robot(traj.robot, s) for s in traj.hands}
    names = {s: h.joint_names for s, h in traj.hands.items()}
    parts = None if motion.parts is None else [p * scale for p in motion.parts]
    scene = build_scene(
        robots, names, motion.vertices * scale, motion.faces, scale, config.scene, parts
    )
    return scene, reference_com(scene, motion, scale)


def plan_grasps(
    motion: HumanMotion, traj: Retargeting, config: SimConfig
) -> tuple[Retargeting, GraspReport, int]:
    """Robot grasps for ``traj``'s holding windows, checked in one planning rollout each.

    The contact sets of :data:`~hoisynth.sim.grasp.GRASP_VARIANTS` are synthesised in turn (at
    most ``1 + config.grasp_retries``); each is simulated once with the object's friction and
    mass scaled by ``config.plan_factors`` (not a scored trial: trial 0 is nominal and the
    others are drawn at random), up to the end of the holding window, and the first that passes
    the strict success test there is taken; if none does, the first (the person's contact
    points: a robot contact set is used only where it was seen to hold). A planner that checks
    its grasp in simulation before executing it, as a tracker trained in simulation does; the
    hands still act on the object through contacts alone. Returns the retargeting, its grasp
    report and the variant's index.
    """
    scene, ref = None, None
    first: tuple[Retargeting, GraspReport, int] | None = None
    seen: list[Retargeting] = []
    for v, changes in enumerate(GRASP_VARIANTS[: 1 + max(0, config.grasp_retries)]):
        cand, report = synthesize_grasps(motion, traj, replace(config.grasp_config, **changes))
        if first is None:
            first = (cand, report, v)
        if any(_same(cand, o) for o in seen):
            continue
        seen.append(cand)
        if config.grasp_retries <= 0:
            break
        if not any(g.accepted for g in report.grasps):
            continue
        scale = traj.world_scale
        if scene is None:
            scene, ref = _scene(motion, traj, config)
            # the check ends with the holding window: what follows does not change its verdict
            lifted = np.flatnonzero(ref[:, 2] - ref[0, 2] > config.metrics.window * scale)
            end = int(lifted[-1]) + 2 if lifted.size else motion.num_frames
            end = min(end, motion.num_frames)
        rec = run_trial(scene, cand, motion.object_pos[0] * scale, motion.object_rot[0],
                        end, config.seed, 0, config.control,
                        factors=config.plan_factors)  # fmt: skip
        tm = trial_metrics(rec, ref[:end], motion.fps, scale, config.metrics)
        if tm.window_s == 0:
            break
        if tm.success:
            return cand, report, v
    assert first is not None
    return first


def _same(a: Retargeting, b: Retargeting) -> bool:
    return all(
        np.array_equal(a.hands[s].joints, b.hands[s].joints)
        and np.array_equal(a.hands[s].root_pos, b.hands[s].root_pos)
        and np.array_equal(a.hands[s].root_quat, b.hands[s].root_quat)
        for s in a.hands
    )


def simulate_retargeted(
    motion: HumanMotion, traj: Retargeting, config: SimConfig
) -> tuple[list[TrialMetrics], list[TrialRecord]]:
    """Run ``config.trials`` trials of an existing retargeting of ``motion``."""
    scale = traj.world_scale
    scene, ref = _scene(motion, traj, config)
    metrics, records = [], []
    for k in range(config.trials):
        rec = run_trial(scene, traj, motion.object_pos[0] * scale, motion.object_rot[0],
                        motion.num_frames, config.seed, k, config.control)  # fmt: skip
        records.append(rec)
        metrics.append(trial_metrics(rec, ref, motion.fps, scale, config.metrics))
    return metrics, records


def simulate(motion: HumanMotion, robot: str, config: SimConfig | None = None) -> SimResult:
    """Retarget ``motion``'s hands to ``robot`` and simulate ``config.trials`` seeded trials."""
    config = config or SimConfig()
    if config.grasp not in GRASP_MODES:
        raise HoisynthError(f"unknown grasp mode {config.grasp!r}; pass --grasp synth or replay")
    t0 = time.perf_counter()
    traj = retarget(motion, robot, config.retarget)
    grasp: dict[str, float] = {}
    if config.grasp == "synth":
        traj, report, variant = plan_grasps(motion, traj, config)
        grasp = report.summary()
        grasp["grasp_variant"] = float(variant)
    t1 = time.perf_counter()
    trials, records = simulate_retargeted(motion, traj, config)
    t2 = time.perf_counter()
    return SimResult(
        robot=robot,
        sides=list(traj.hands),
        metrics=aggregate(trials),
        trials=trials,
        retarget=traj.summary(),
        seconds={"retarget": t1 - t0, "simulate": t2 - t1},
        grasp=grasp,
        records=records,
        trajectory=traj,
    )
