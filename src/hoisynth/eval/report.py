"""Evaluate folders of motions and write paper-style tables (Markdown, CSV, JSON).

Every per-sequence metric is summarised over the sequences of a row by its mean and a 95%
Student-t confidence interval of the mean, ``mean +- t(0.975, n-1) * std / sqrt(n)`` (``std``
with ``ddof=1``; no interval for n = 1). NaN values (e.g. ``ivu_cm`` of a motion without contact)
are left out and ``n`` says how many counted. Set-level metrics: ``sd`` is summarised over the
conditions that have at least two samples, ``od`` is one number per row, ``ha``/``ge``/``fde``
over the generated motions that have a reference, ``hand_*`` over the motions whose prompt names
a hand.

File conventions (``hoisynth eval --generated DIR [--reference DIR]``):

- Every ``*.npz`` directly in a folder is a ``HOISequence``; names are the file stems.
- A generated motion's reference is the reference file with stem ``metadata["reference_id"]``,
  else its own stem with a trailing ``_sample<k>`` / ``_s<k>`` removed.
- Samples of one condition (for SD) share ``metadata["condition_id"]``, else the reference key.
- A generated motion's prompt is ``texts["detailed"][0]``.
"""

from __future__ import annotations

import csv
import inspect
import io
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy import stats

from hoisynth._io import atomic_write_text
from hoisynth.errors import EvaluationError
from hoisynth.eval.controllability import prompt_of, text_controllability
from hoisynth.eval.functional import FUNCTIONAL_INFO, functional_metrics
from hoisynth.eval.motion import (
    MotionTrajectories,
    SequenceMotionMetrics,
    active_hands,
    diversity_features,
    mean_pairwise_distance,
    motion_metrics,
    motion_trajectories,
    reference_motion_metrics,
)
from hoisynth.eval.physical import PhysicalConfig, SequencePhysicalMetrics, physical_metrics
from hoisynth.eval.protocols import PROTOCOLS, protocol_metrics

__all__ = [
    "BOOTSTRAP_KEYS",
    "METRICS",
    "EvalConfig",
    "EvalReport",
    "MetricInfo",
    "SequenceEvaluation",
    "Summary",
    "build_report",
    "evaluate_folder",
    "evaluate_sequence",
    "summarize",
]


@dataclass(frozen=True)
class MetricInfo:
    """How a metric is printed: column label, unit, which direction is better, source."""

    label: str
    unit: str
    better: Literal["lower", "higher", "closer"]
    source: str


METRICS: dict[str, MetricInfo] = {
    "iv_cm3": MetricInfo("IV", "cm^3", "lower", "voxel volume, DiffH2O code / FlowHOI S2"),
    "iv_vertex_count": MetricInfo("IV#", "vertices", "lower", "DiffH2O Sec. 5.3.1 wording"),
    "id_max_mm": MetricInfo("ID max", "mm", "lower", "DiffH2O"),
    "id_mean_mm": MetricInfo("ID mean", "mm", "lower", "FlowHOI S4"),
    "cr": MetricInfo("CR", "ratio", "higher", "DiffH2O (all frames)"),
    "cr_contact": MetricInfo("CR contact", "ratio", "higher", "FlowHOI S5 (contact frames)"),
    "ivu_cm": MetricInfo("IVU", "cm", "lower", "FlowHOI S6-S7"),
    "phy": MetricInfo("Phy", "ratio", "higher", "LatentHOI via FlowHOI"),
    "sd": MetricInfo("SD", "m", "higher", "FlowHOI S9 / DiffH2O"),
    "od": MetricInfo("OD", "m", "higher", "FlowHOI S10 / DiffH2O"),
    "jerk_pos": MetricInfo("Jerk pos", "m/s^3", "lower", "FlowHOI S15"),
    "jerk_ang": MetricInfo("Jerk ang", "rad/s^3", "lower", "FlowHOI S15"),
    "acc_g_pos": MetricInfo("Acc_g pos", "m/s^2", "lower", "FlowHOI S16"),
    "acc_l_pos": MetricInfo("Acc_l pos", "m/s^2", "lower", "FlowHOI S16"),
    "acc_g_rot": MetricInfo("Acc_g rot", "rad/s^2", "lower", "FlowHOI S16"),
    "acc_l_rot": MetricInfo("Acc_l rot", "rad/s^2", "lower", "FlowHOI S16"),
    "t_vel": MetricInfo("T_vel", "m/s", "lower", "DiffH2O Sec. 5.3.3"),
    "ge": MetricInfo("GE", "m", "lower", "FlowHOI S13 / DiffH2O"),
    "ha": MetricInfo("HA", "ratio", "higher", "DiffH2O Sec. 5.3.3"),
    "fde": MetricInfo("FDE", "m", "lower", "FlowHOI S14"),
    "fde_rot": MetricInfo("FDE rot", "rad", "lower", "ours (rotation part of FDE)"),
    "hand_right": MetricInfo("Hand R", "ratio", "higher", "DiffH2O Table 5"),
    "hand_left": MetricInfo("Hand L", "ratio", "higher", "DiffH2O Table 5"),
    "hand_both": MetricInfo("Hand both", "ratio", "higher", "DiffH2O Table 5"),
    "hand_total": MetricInfo("Hand total", "ratio", "higher", "DiffH2O Table 5"),
    # feature metrics and timing of the benchmark (hoisynth.eval.benchmark)
    "ar": MetricInfo("AR", "ratio", "higher", "FlowHOI S8 / DiffH2O B.2 (recognizer top-1)"),
    "fid": MetricInfo("FID", "feat^2", "lower", "DiffH2O B.2 (vs GT training motions)"),
    "kid": MetricInfo("KID", "kernel", "lower", "Binkowski et al. 2018 (vs GT training motions)"),
    "div": MetricInfo("DIV", "feat", "closer", "DiffH2O Eq. 7 (closer to GT is better)"),
    "mm": MetricInfo("MM", "feat", "closer", "DiffH2O B.2 (closer to GT is better)"),
    # the motion-text evaluator (hoisynth.eval.motion_text, hoisynth.eval.retrieval)
    "ar_dir": MetricInfo("AR dir", "ratio", "higher", "motion-text evaluator: action + forward"),
    "forward": MetricInfo("forward", "ratio", "higher", "motion-text evaluator: reads forward"),
    "fid_mt": MetricInfo(
        "FID-MT", "feat^2", "lower", "motion-text evaluator vs class-matched GT, bootstrap 95%"
    ),
    "fid_mt_unmatched": MetricInfo(
        "FID-MT all", "feat^2", "lower", "motion-text evaluator vs the whole GT reference"
    ),
    "kid_mt": MetricInfo(
        "KID-MT", "kernel", "lower", "motion-text evaluator vs class-matched GT, bootstrap 95%"
    ),
    "dfid_mt": MetricInfo(
        "ΔFID-MT vs GT", "feat^2", "lower", "FID-MT(row) - FID-MT(ground truth), paired bootstrap"
    ),
    "r_top1": MetricInfo("R@1", "ratio", "higher", "R-precision, batches of 32 (Guo et al.)"),
    "r_top2": MetricInfo("R@2", "ratio", "higher", "R-precision, batches of 32 (Guo et al.)"),
    "r_top3": MetricInfo("R@3", "ratio", "higher", "R-precision, batches of 32 (Guo et al.)"),
    "match": MetricInfo("MM-Dist", "latent", "lower", "matching score (Guo et al.)"),
    "eff_dim": MetricInfo("eff. dim", "count", "closer", "eigenvalues holding 99% variance"),
    "seconds": MetricInfo("s/seq", "s", "lower", "ours (generation time per sequence)"),
}

# The named protocols' columns (hoisynth.eval.protocols): "IV DiffH2O", "CR FlowHOI", ...
for _protocol in PROTOCOLS.values():
    for _m in _protocol.metrics:
        METRICS.setdefault(_m.key, MetricInfo(_m.label, _m.unit, _m.better, _m.source))

# The functional checks (hoisynth.eval.functional): "unsupported_ok", "hand_hand_penetration_mm", ...
for _key, (_label, _unit, _better) in FUNCTIONAL_INFO.items():
    METRICS.setdefault(_key, MetricInfo(_label, _unit, _better, "hoisynth.eval.functional"))

#: Metrics whose interval is a percentile bootstrap interval (asymmetric: printed as [low, high]).
BOOTSTRAP_KEYS: tuple[str, ...] = ("fid_mt", "kid_mt", "dfid_mt")

#: The metrics computed on action-recognizer embeddings (:mod:`hoisynth.eval.feature_metrics`).
FEATURE_METRIC_KEYS: tuple[str, ...] = ("ar", "fid", "kid", "div", "mm")


# ----------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Summary:
    """Mean and 95% confidence interval of a metric over n values (NaN when undefined)."""

    mean: float
    low: float
    high: float
    std: float
    n: int

    @property
    def half_width(self) -> float:
        return 0.5 * (self.high - self.low)

    def as_dict(self) -> dict[str, float | int | None]:
        def clean(x: float) -> float | None:
            return None if not math.isfinite(x) else float(x)

        return {
            "mean": clean(self.mean),
            "ci_low": clean(self.low),
            "ci_high": clean(self.high),
            "std": clean(self.std),
            "n": self.n,
        }


def summarize(values: Sequence[float] | np.ndarray) -> Summary:
    """Mean, Student-t 95% interval of the mean and sample std of the finite ``values``."""
    x = np.asarray(values, np.float64).reshape(-1)
    x = x[np.isfinite(x)]
    n = int(x.size)
    nan = float("nan")
    if n == 0:
        return Summary(nan, nan, nan, nan, 0)
    mean = float(x.mean())
    if n == 1:
        return Summary(mean, nan, nan, nan, 1)
    std = float(x.std(ddof=1))
    h = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return Summary(mean, mean - h, mean + h, std, n)


# ----------------------------------------------------------------------------------------------
# Per-sequence evaluation
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EvalConfig:
    """Settings of :func:`evaluate_folder` / :func:`build_report`.

    Attributes:
        physical: physical-metric settings (pitch, threshold, frame stride).
        diversity: ``"flowhoi"`` (joint trajectories / T) or ``"diffh2o"`` (wrists) for SD/OD.
        active_min_fraction: share of interaction frames a hand must touch to be active.
        ge_hands: ``"grasping"`` (FlowHOI) or ``"all"`` (DiffH2O) hands for GE.
        trim_edges: average jerk only over frames with central differences.
        od_max_samples: cap on OD's sample count (seeded subset), None for all.
        seed: seed for OD's subset.
        protocols: named protocols whose columns are added (:mod:`hoisynth.eval.protocols`;
            ``"hoisynth"``, the default physical metrics, adds none).
        shell_voxels: the protocols' IV by the released DiffH2O code's surface-shell voxels.
        functional: add the functional checks (:mod:`hoisynth.eval.functional`).
    """

    physical: PhysicalConfig = field(default_factory=PhysicalConfig)
    diversity: Literal["flowhoi", "diffh2o"] = "flowhoi"
    active_min_fraction: float = 0.1
    ge_hands: Literal["grasping", "all"] = "grasping"
    trim_edges: bool = False
    od_max_samples: int | None = 2000
    seed: int = 0
    protocols: tuple[str, ...] = ("hoisynth",)
    shell_voxels: bool = False
    functional: bool = True


@dataclass
class SequenceEvaluation:
    """Per-sequence results that set-level metrics are built from."""

    name: str
    physical: SequencePhysicalMetrics
    motion: SequenceMotionMetrics
    trajectories: MotionTrajectories
    active: str | None
    prompt: str | None
    reference_key: str
    condition: str

    def values(self) -> dict[str, float]:
        """Flat per-sequence metrics (physical summary + motion metrics)."""
        return {**self.physical.summary(), **self.motion.summary()}

    def in_contact_at(self, frame: int) -> dict[str, bool]:
        """side -> in contact at the evaluated frame nearest ``frame`` (at or before it)."""
        f = self.physical.frames
        k = int(np.searchsorted(f, frame, side="right")) - 1
        k = min(max(k, 0), len(f) - 1)
        return {s: bool(h.in_contact[k]) for s, h in self.physical.hands.items()}


_SAMPLE_SUFFIX = re.compile(r"(_sample\d+|_s\d+)$")


def _reference_key(name: str, seq: object) -> str:
    meta = getattr(seq, "metadata", {}) or {}
    ref = meta.get("reference_id")
    return str(ref) if ref is not None else _SAMPLE_SUFFIX.sub("", name)


def evaluate_sequence(
    seq: object, hand_model: object, name: str = "sequence", config: EvalConfig | None = None
) -> SequenceEvaluation:
    """Physical and motion metrics, active hands and keys of one ``HOISequence``."""
    cfg = config or EvalConfig()
    phys = physical_metrics(seq, hand_model, config=cfg.physical)
    phys.extra.update(
        protocol_metrics(seq, hand_model, cfg.protocols, cfg.physical, phys, None, cfg.shell_voxels)
    )
    if cfg.functional:
        phys.extra.update(functional_metrics(seq, hand_model).values())
    traj = motion_trajectories(seq, hand_model)
    active = active_hands(
        phys.in_contact(), phys.frames, phys.interaction_start, cfg.active_min_fraction
    )
    key = _reference_key(name, seq)
    meta = getattr(seq, "metadata", {}) or {}
    return SequenceEvaluation(
        name=name,
        physical=phys,
        motion=motion_metrics(traj, trim_edges=cfg.trim_edges),
        trajectories=traj,
        active=active,
        prompt=prompt_of(seq),
        reference_key=key,
        condition=str(meta.get("condition_id", key)),
    )


# ----------------------------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------------------------


_CSV_STATS = ("mean", "ci_low", "ci_high", "std")


@dataclass
class EvalReport:
    """Rows of summarised metrics plus the per-sequence values they came from.

    Attributes:
        rows: row name (e.g. ``"reference"``, ``"generated"``) -> metric -> :class:`Summary`.
        per_sequence: row name -> list of {"name": ..., metric: value} records.
        metadata: settings and counts (written to the JSON file).
    """

    rows: dict[str, dict[str, Summary]]
    per_sequence: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def metric_keys(self) -> list[str]:
        """Metrics present in any row, in :data:`METRICS` order, then the rest sorted."""
        present = {k for row in self.rows.values() for k in row}
        known = [k for k in METRICS if k in present]
        return known + sorted(present - set(known))

    def to_markdown(
        self,
        metrics: Sequence[str] | None = None,
        digits: int = 3,
        brackets: Sequence[str] | None = None,
    ) -> str:
        """A table: one row per method, cells ``mean ± half-width`` of the 95% interval, or
        ``mean [low, high]`` for the keys in ``brackets`` (default :data:`BOOTSTRAP_KEYS`:
        percentile bootstrap intervals, which are asymmetric)."""
        keys = list(metrics) if metrics is not None else self.metric_keys()
        bracketed = set(BOOTSTRAP_KEYS if brackets is None else brackets)
        arrow = {"lower": "↓", "higher": "↑", "closer": "→"}

        def head(k: str) -> str:
            info = METRICS.get(k)
            return f"{info.label} [{info.unit}] {arrow[info.better]}" if info else k

        def cell(s: Summary | None, key: str) -> str:
            if s is None or s.n == 0:
                return "-"
            text = f"{s.mean:.{digits}g}"
            if s.n > 1 and math.isfinite(s.half_width):
                if key in bracketed:
                    text += f" [{s.low:.{digits}g}, {s.high:.{digits}g}]"
                else:
                    text += f" ± {s.half_width:.{max(1, digits - 1)}g}"
            return text

        lines = [
            "| Method | " + " | ".join(head(k) for k in keys) + " |",
            "|---" * (len(keys) + 1) + "|",
        ]
        for name, row in self.rows.items():
            lines.append(f"| {name} | " + " | ".join(cell(row.get(k), k) for k in keys) + " |")
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        """Long format: row, metric, unit, mean, ci_low, ci_high, std, n."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["row", "metric", "unit", "mean", "ci_low", "ci_high", "std", "n"])
        for name, row in self.rows.items():
            for k in self.metric_keys():
                if k not in row:
                    continue
                s = row[k].as_dict()
                unit = METRICS[k].unit if k in METRICS else ""
                w.writerow(
                    [name, k, unit]
                    + [
                        "" if s[c] is None else repr(s[c])
                        for c in ("mean", "ci_low", "ci_high", "std")
                    ]
                    + [s["n"]]
                )
        return buf.getvalue()

    def to_json(self) -> str:
        """Everything, NaN written as null."""

        def clean(v: Any) -> Any:
            if isinstance(v, float | np.floating):
                return float(v) if math.isfinite(v) else None
            if isinstance(v, np.integer | np.bool_):
                return v.item()
            if isinstance(v, dict):
                return {str(k): clean(x) for k, x in v.items()}
            if isinstance(v, list | tuple):
                return [clean(x) for x in v]
            return v

        payload = {
            "metrics": {
                k: {"unit": m.unit, "better": m.better, "source": m.source}
                for k, m in METRICS.items()
            },
            "rows": {n: {k: s.as_dict() for k, s in r.items()} for n, r in self.rows.items()},
            "per_sequence": clean(self.per_sequence),
            "metadata": clean(self.metadata),
        }
        return json.dumps(payload, indent=2, allow_nan=False) + "\n"

    def save(self, path: str | Path) -> list[Path]:
        """Write ``<path>.md``, ``<path>.csv`` and ``<path>.json`` atomically (a given
        .md/.csv/.json suffix is replaced); returns the three paths."""
        p = Path(path)
        base = p.with_suffix("") if p.suffix.lower() in (".md", ".csv", ".json") else p
        out = []
        for suffix, text in (
            (".md", self.to_markdown()),
            (".csv", self.to_csv()),
            (".json", self.to_json()),
        ):
            target = base.with_name(base.name + suffix)
            atomic_write_text(target, text)
            out.append(target)
        return out


def _row_from(evals: Sequence[SequenceEvaluation], cfg: EvalConfig) -> tuple[dict, list]:
    records = [{"name": e.name, **e.values()} for e in evals]
    keys = [k for k in records[0] if k != "name"] if records else []
    row = {k: summarize([r[k] for r in records]) for k in keys}
    trajs = [e.trajectories for e in evals]
    if len(trajs) >= 2:
        feats = diversity_features(trajs, cfg.diversity)
        if cfg.od_max_samples is not None and len(trajs) > cfg.od_max_samples:
            pick = np.random.default_rng(cfg.seed).choice(len(trajs), cfg.od_max_samples, False)
            feats = feats[np.sort(pick)]
        row["od"] = summarize([mean_pairwise_distance(feats, cfg.diversity)])
    groups: dict[str, list[MotionTrajectories]] = {}
    for e in evals:
        groups.setdefault(e.condition, []).append(e.trajectories)
    sds = [
        mean_pairwise_distance(diversity_features(g, cfg.diversity), cfg.diversity)
        for g in groups.values()
        if len(g) >= 2
    ]
    if sds:
        row["sd"] = summarize(sds)
    return row, records


def build_report(
    generated: Sequence[SequenceEvaluation],
    reference: Sequence[SequenceEvaluation] | None = None,
    config: EvalConfig | None = None,
    generated_name: str = "generated",
    reference_name: str = "reference",
) -> EvalReport:
    """Summarise evaluated sequences into an :class:`EvalReport` (reference row first).

    Generated motions are matched to references by ``reference_key`` (see the module
    docstring); matched pairs give GE, HA and FDE. Prompts that name a hand give ``hand_*``.
    """
    cfg = config or EvalConfig()
    if not generated:
        raise EvaluationError("no generated motions to evaluate; pass at least one")
    rows: dict[str, dict[str, Summary]] = {}
    per_seq: dict[str, list[dict[str, Any]]] = {}
    if reference:
        rows[reference_name], per_seq[reference_name] = _row_from(reference, cfg)
    row, records = _row_from(generated, cfg)
    by_key = {r.name: r for r in reference or []}
    matched = 0
    ref_metrics: dict[str, list[float]] = {"ge": [], "ha": [], "fde": [], "fde_rot": []}
    for e, rec in zip(generated, records, strict=True):
        ref = by_key.get(e.reference_key)
        if ref is None:
            continue
        matched += 1
        t_g = ref.trajectories.grasp_frame
        m = reference_motion_metrics(
            e.trajectories,
            ref.trajectories,
            e.active,
            ref.active,
            ref.in_contact_at(t_g) if t_g is not None else None,
            hands=cfg.ge_hands,
        )
        for k, v in m.summary().items():
            ref_metrics[k].append(v)
            rec[k] = v
        rec["reference"] = ref.name
    if matched:
        for k, v in ref_metrics.items():
            row[k] = summarize(v)
    ctrl = text_controllability((e.prompt, e.active) for e in generated)
    for cat in ("right", "left", "both"):
        vals = [float(ok) for p, _, ok in ctrl.records if p == cat]
        if vals:
            row[f"hand_{cat}"] = summarize(vals)
    if ctrl.records:
        row["hand_total"] = summarize([float(ok) for _, _, ok in ctrl.records])
    for e, rec in zip(generated, records, strict=True):
        rec["active"] = e.active
    rows[generated_name] = row
    per_seq[generated_name] = records
    meta = {
        "pitch_m": cfg.physical.pitch_m,
        "contact_threshold_m": cfg.physical.contact_threshold_m,
        "frame_stride": cfg.physical.frame_stride,
        "diversity": cfg.diversity,
        "ge_hands": cfg.ge_hands,
        "protocols": list(cfg.protocols),
        "shell_voxels": cfg.shell_voxels,
        "num_generated": len(generated),
        "num_reference": len(reference or []),
        "num_matched": matched,
        "controllability_counts": ctrl.counts,
    }
    return EvalReport(rows=rows, per_sequence=per_seq, metadata=meta)


def _load_folder(folder: str | Path, what: str) -> list[tuple[str, object]]:
    from hoisynth.data.sequence import HOISequence

    d = Path(folder)
    if not d.is_dir():
        raise EvaluationError(f"{what} folder '{d}' does not exist; pass a folder of .npz files")
    files = sorted(d.glob("*.npz"))
    if not files:
        raise EvaluationError(f"{what} folder '{d}' has no .npz files; pass a folder of sequences")
    return [(f.stem, HOISequence.load(f)) for f in files]


def evaluate_folder(
    generated_dir: str | Path,
    reference_dir: str | Path | None = None,
    hand_model: object | None = None,
    config: EvalConfig | None = None,
    progress: bool = False,
    mano_dir: str | Path | None = None,
    evaluator: str | Path | None = None,
) -> EvalReport:
    """Evaluate every ``HOISequence`` in ``generated_dir`` (and ``reference_dir``).

    Args:
        generated_dir: folder of generated ``*.npz`` sequences.
        reference_dir: optional folder of ground-truth sequences (first table row; GE/HA/FDE).
        hand_model: a :class:`~hoisynth.hands.base.HandModel` for every sequence, a hand-model
            name (``"openhand"``, ``"mano"``: every sequence must use it), or None: each
            sequence's own model (its ``hand_model``), built once per name.
        config: evaluation settings.
        progress: show a progress bar.
        mano_dir: MANO folder for MANO sequences (None: ``$HOISYNTH_MANO_DIR``).
        evaluator: a motion-text evaluator (path or ``"default"``; None: no such columns) whose
            columns are added to each row (:func:`add_evaluator_columns`).

    Returns:
        The :class:`EvalReport`; ``report.save(path)`` writes the Markdown/CSV/JSON files.
    """
    from hoisynth.hands import HandModelSet, check_name

    cfg = config or EvalConfig()
    models = HandModelSet(mano_dir)
    wanted = check_name(hand_model) if isinstance(hand_model, str) else None

    def model_for(seq: Any) -> object:
        if hand_model is not None and wanted is None:
            return hand_model
        if wanted is not None and seq.hand_model != wanted:
            raise EvaluationError(
                f"a sequence uses the {seq.hand_model!r} hand model, not {wanted!r}; drop "
                "--hand-model to use each sequence's own"
            )
        return models.for_sequence(seq)

    def run(items: list[tuple[str, object]], label: str) -> list[SequenceEvaluation]:
        it: Any = items
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(items, desc=f"eval {label}", unit="seq")
        return [evaluate_sequence(s, model_for(s), n, cfg) for n, s in it]

    gen_items = _load_folder(generated_dir, "generated")
    ref_items = _load_folder(reference_dir, "reference") if reference_dir else None
    gen = run(gen_items, "generated")
    ref = run(ref_items, "reference") if ref_items else None
    report = build_report(gen, ref, cfg)
    if evaluator is not None:
        add_evaluator_columns(
            report,
            evaluator,
            [s for _, s in gen_items],
            [s for _, s in ref_items] if ref_items else None,
            model_for,
        )
    return report


def add_evaluator_columns(
    report: EvalReport,
    evaluator: str | Path,
    generated: Sequence[Any],
    reference: Sequence[Any] | None,
    hand_model: Any = None,
    bootstrap: int = 200,
    seed: int = 0,
) -> None:
    """Add the motion-text evaluator's columns (:func:`hoisynth.eval.motion_text.set_metrics`)
    to the ``"generated"`` and ``"reference"`` rows of ``report``.

    Actions come from each sequence's ``labels["action"]`` (AR and the class-matched FID need
    them on every sequence), texts from its prompt (``texts["detailed"][0]``); FID / KID are
    against the reference sequences when given. ``hand_model``: a hand model or
    :class:`~hoisynth.hands.HandModelSet` for every sequence, a function ``seq -> model``, or
    None (each sequence's own).
    """
    from hoisynth.eval.motion_text import load_evaluator, set_metrics

    model = load_evaluator(evaluator)

    def labels(seqs: Sequence[Any]) -> tuple[list[str] | None, list[str] | None]:
        actions = [s.labels.get("action") for s in seqs]
        known = all(a in model.classes for a in actions)
        prompts = [prompt_of(s) for s in seqs]
        return (actions if known else None), (prompts if all(prompts) else None)

    def embed(seqs: Sequence[Any]) -> Any:
        if inspect.isfunction(hand_model):  # a per-sequence chooser (evaluate_folder's)
            return model.embed_raw([_raw(model, s, hand_model(s)) for s in seqs])
        return model.embed(seqs, hand_model)

    ref_feats = None
    ref_set = None
    if reference:
        ref_feats = embed(reference)
        ref_actions, _ = labels(reference)
        ref_set = (ref_feats.embedding, np.asarray(ref_actions or ["?"] * len(reference)))
    targets = [("generated", generated, None)]
    if reference:
        targets.insert(0, ("reference", reference, ref_feats))
    for name, seqs, feats in targets:
        if name not in report.rows:
            continue
        actions, prompts = labels(seqs)
        feats = feats if feats is not None else embed(seqs)
        against = None if name == "reference" else ref_set  # not the reference against itself
        values = set_metrics(model, feats, actions, prompts, against, bootstrap, seed)
        n = len(seqs)
        for k, (v, lo, hi) in values.items():
            report.rows[name][k] = Summary(v, lo, hi, float("nan"), n if math.isfinite(lo) else 1)
    report.metadata["evaluator"] = str(evaluator)


def _raw(model: Any, seq: Any, hand: Any) -> Any:
    from hoisynth.eval.motion_text import motion_raw

    return motion_raw(seq, hand, model.config.fps, model.config.max_frames)
