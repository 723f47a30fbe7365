"""Retarget, simulate K trials and score them: the library entry point behind ``hoisynth simulate``."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from hoisynth.errors import HoisynthError
from hoisynth.sim.grasp import GRASP_MODES, GraspConfig, synthesize_grasps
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

__all__ = ["SimConfig", "SimResult", "simulate", "simulate_retargeted"]


@dataclass
class SimConfig:
    """Everything ``simulate`` needs besides the motion and the robot.

    ``grasp``: ``synth`` replaces the holding windows' grasps by robot grasps synthesised at the
    holding frames (:mod:`hoisynth.sim.grasp`), ``replay`` keeps the retargeted human grasp.
    """

    trials: int = 10
    seed: int = 0
    grasp: str = "synth"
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


def simulate_retargeted(
    motion: HumanMotion, traj: Retargeting, config: SimConfig
) -> tuple[list[TrialMetrics], list[TrialRecord]]:
    """Run ``config.trials`` trials of an existing retargeting of ``motion``."""
    scale = traj.world_scale
    robots = {s: load_robot(traj.robot, s) for s in traj.hands}
    names = {s: h.joint_names for s, h in traj.hands.items()}
    parts = None if motion.parts is None else [p * scale for p in motion.parts]
    scene = build_scene(
        robots, names, motion.vertices * scale, motion.faces, scale, config.scene, parts
    )
    ref = reference_com(scene, motion, scale)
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
        traj, report = synthesize_grasps(motion, traj, config.grasp_config)
        grasp = report.summary()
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
