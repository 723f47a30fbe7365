"""Evaluation metrics of generated hand-object motions (DiffH2O and FlowHOI definitions).

- :mod:`.physical`: interpenetration volume/depth, contact ratio, IVU, Phy, in-contact flags.
- :mod:`.motion`: sample/overall diversity, jerk, accelerations, T_vel, GE, HA, FDE, active hands.
- :mod:`.controllability`: hand correctness of text prompts (DiffH2O Table 5).
- :mod:`.recognition`: the action-recognition evaluator (GRU over hand joints, optionally with
  the object's motion) trained on ground truth; :mod:`.feature_metrics`: AR, FID, KID, DIV, MM
  on its embeddings.
- :mod:`.benchmark`: the paper-style table (ground truth first, then models).
- :mod:`.report`: evaluate folders of sequences, aggregate (mean and 95% interval) and write
  Markdown/CSV/JSON tables.

Each module's docstring lists its metrics with formula, unit and the paper variant followed.
"""

from hoisynth.eval.controllability import ControllabilityResult, prompt_of, text_controllability
from hoisynth.eval.feature_metrics import (
    FeatureMetrics,
    MetricEstimate,
    diversity,
    feature_metrics,
    fid,
    frechet_distance,
    kid,
    multimodality,
    top1_accuracy,
)
from hoisynth.eval.motion import (
    MotionTrajectories,
    ReferenceMotionMetrics,
    SequenceMotionMetrics,
    active_hands,
    final_displacement_error,
    grasp_error,
    hand_accelerations,
    handedness_accuracy,
    motion_metrics,
    motion_trajectories,
    object_jerk,
    overall_diversity,
    reference_motion_metrics,
    sample_diversity,
    transition_wrist_velocity,
)
from hoisynth.eval.physical import (
    HandPhysicalMetrics,
    PhysicalBenchmark,
    PhysicalConfig,
    SequencePhysicalMetrics,
    benchmark_physical,
    hand_physical_metrics,
    physical_metrics,
    prepare_object,
)
from hoisynth.eval.report import (
    METRICS,
    EvalConfig,
    EvalReport,
    build_report,
    evaluate_folder,
    evaluate_sequence,
    summarize,
)

__all__ = [
    "METRICS",
    "FeatureMetrics",
    "MetricEstimate",
    "diversity",
    "feature_metrics",
    "fid",
    "frechet_distance",
    "kid",
    "multimodality",
    "top1_accuracy",
    "ControllabilityResult",
    "EvalConfig",
    "EvalReport",
    "HandPhysicalMetrics",
    "MotionTrajectories",
    "PhysicalBenchmark",
    "PhysicalConfig",
    "ReferenceMotionMetrics",
    "SequenceMotionMetrics",
    "SequencePhysicalMetrics",
    "active_hands",
    "benchmark_physical",
    "build_report",
    "evaluate_folder",
    "evaluate_sequence",
    "final_displacement_error",
    "grasp_error",
    "hand_accelerations",
    "hand_physical_metrics",
    "handedness_accuracy",
    "motion_metrics",
    "motion_trajectories",
    "object_jerk",
    "overall_diversity",
    "physical_metrics",
    "prepare_object",
    "prompt_of",
    "reference_motion_metrics",
    "sample_diversity",
    "summarize",
    "text_controllability",
    "transition_wrist_velocity",
]
