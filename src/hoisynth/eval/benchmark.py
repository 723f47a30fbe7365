"""The paper-style benchmark: ground truth and models on a dataset split, one table.

For every item of a split (by default the unseen-object test split), each model generates a
motion from the item's detailed text and object mesh; ground truth ("real mocap" in the papers)
is the first row. Every row gets

- physical metrics per hand on every frame (or a stride): IV, ID, CR, IVU, Phy
  (:mod:`hoisynth.eval.physical`);
- motion metrics: OD (and SD with ``samples_per_item >= 2``), jerk, accelerations, T_vel, and
  against the item's ground truth GE, HA, FDE (:mod:`hoisynth.eval.motion`);
- text controllability: whether the active hand(s) match the hands the text names;
- feature metrics on an action recognizer's embeddings (:mod:`hoisynth.eval.recognition`):
  AR (top-1 accuracy against the item's action), FID and KID against a **reference set of
  ground-truth training motions** (objects the test split never shows, so ground truth itself
  scores a small, non-zero FID: the floor a model can reach), DIV and MM
  (:mod:`hoisynth.eval.feature_metrics`);
- the motion-text evaluator's metrics (:mod:`hoisynth.eval.motion_text`, ``evaluator``):
  direction-aware AR (``ar_dir``: the action head names the item's action **and** the direction
  head reads the motion forward), FID / KID on its embedding against the **class-matched**
  reference (the reference resampled to the items' action mix) with percentile bootstrap 95%
  intervals over items and reference, R-precision top-1/2/3 and the matching score of the
  item's text (batches of 32), and the effective dimension of the row's embeddings;
  ``dfid_mt``, a model row's FID-MT minus ground truth's on the same items and the same
  class-matched reference, with a paired bootstrap 95% interval (significant when it excludes
  0; one sample per item);
- seconds per generated sequence.

With ``reversed_ground_truth`` a row "ground truth, time-reversed" scores every item's ground
truth played backwards on the embedding columns only (its physical metrics are those of ground
truth): what an evaluator that cannot tell the time direction would credit.

Intervals: with ``repetitions = R >= 2`` generations per model (different seeds), a cell is the
mean over repetitions and the Student-t 95% interval of that mean (as DiffH2O / FlowHOI report
+-); with R = 1 the interval is over the sequences of the one repetition (feature metrics then
have no interval). Ground truth is evaluated once.

Models are folders that :meth:`hoisynth.HOIPipeline.from_pretrained` loads (two-stage or
single-stage); a row may use DiffH2O's grasp guidance with the item's ground-truth grasp as the
reference ("dataset keyframe", DiffH2O Sec. 4.3).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoisynth.errors import EvaluationError
from hoisynth.eval.physics_labels import physics_keys, register_metrics
from hoisynth.eval.recognition import DEFAULT_RECOGNIZER, ActionRecognizer
from hoisynth.eval.records import read_index, split_records, subset_records
from hoisynth.eval.report import (
    FEATURE_METRIC_KEYS,
    METRICS,
    EvalConfig,
    EvalReport,
    SequenceEvaluation,
    Summary,
    build_report,
    evaluate_sequence,
    summarize,
)

if TYPE_CHECKING:
    from hoisynth.eval.motion_text import MotionTextEvaluator
    from hoisynth.hands import HandModelSet

#: Columns of the Markdown table (the CSV/JSON have every metric).
TABLE_METRICS: tuple[str, ...] = (
    "ar", "ar_dir", "fid", "fid_mt", "kid", "kid_mt", "r_top1", "r_top3", "match", "eff_dim",
    "div", "mm", "iv_cm3", "id_max_mm", "cr", "phy", "od", "sd",
    "jerk_pos", "t_vel", "ge", "hand_total", "seconds",
)  # fmt: skip

#: The Markdown report's tables: the embedding (text and realism) columns, the physical columns
#: of the chosen protocols side by side (:func:`physical_table`), and the motion columns.
FEATURE_TABLE: tuple[str, ...] = (
    "ar", "ar_dir", "forward", "fid", "fid_mt", "fid_mt_unmatched", "dfid_mt", "kid_mt",
    "r_top1", "r_top2", "r_top3", "match", "eff_dim", "div", "mm",
)  # fmt: skip
MOTION_TABLE: tuple[str, ...] = ("od", "sd", "jerk_pos", "t_vel", "ge", "hand_total", "seconds")

#: The row of the time-reversed ground truth (``BenchmarkConfig.reversed_ground_truth``).
REVERSED_GT = "ground truth, time-reversed"


def table_metrics(protocols: tuple[str, ...] | list[str] = ("hoisynth",)) -> tuple[str, ...]:
    """:data:`TABLE_METRICS` with the physical block (IV, ID, CR) replaced by the columns of
    the named protocols, in order (:mod:`hoisynth.eval.protocols`)."""
    from hoisynth.eval.protocols import protocol_columns

    block = ("iv_cm3", "id_max_mm", "cr")
    at = TABLE_METRICS.index(block[0])
    rest = tuple(k for k in TABLE_METRICS if k not in block)
    return rest[:at] + protocol_columns(protocols) + rest[at:]


def physical_table(protocols: tuple[str, ...] | list[str] = ("hoisynth",)) -> tuple[str, ...]:
    """The physical table's columns: each protocol's IV / ID / CR (...) in order, then Phy."""
    from hoisynth.eval.protocols import protocol_columns

    return (*protocol_columns(protocols), "phy")


@dataclass(frozen=True)
class BenchmarkModel:
    """One table row: a name, a model folder (or ``"default"``) and how to sample it.

    Attributes:
        name: row label.
        checkpoint: model folder or ``"default"``.
        grasp_guidance: steer the grasping stage toward the item's ground-truth grasp.
        sampler, steps: sampling settings (None: the model's defaults).
        guidance_scale: classifier-free guidance scale (None: the model's default).
        refine: apply the contact refinement (:mod:`hoisynth.refine`); ``raw`` in a spec
            turns it off to score the network's own output.
        track: make the object track consistent with contact (:mod:`hoisynth.refine_track`);
            ``notrack`` (or ``raw``) in a spec turns it off.
    """

    name: str
    checkpoint: str
    grasp_guidance: bool = False
    sampler: str | None = None
    steps: int | None = None
    refine: bool = True
    guidance_scale: float | None = None
    track: bool = True

    @classmethod
    def parse(cls, spec: str) -> BenchmarkModel:
        """``NAME=PATH`` with optional ``,guided``, ``,raw``, ``,notrack``, ``,sampler=S``, ``,steps=K``,
        ``,cfg=G`` (classifier-free guidance scale)."""
        if "=" not in spec:
            raise EvaluationError(
                f"model spec {spec!r} is not NAME=PATH; write e.g. 'FlowHOI=runs/flowhoi'"
            )
        name, rest = spec.split("=", 1)
        path, *opts = rest.split(",")
        kwargs: dict[str, Any] = {}
        for opt in opts:
            key, _, value = opt.partition("=")
            if key == "guided":
                kwargs["grasp_guidance"] = True
            elif key == "raw":
                kwargs["refine"] = False
                kwargs["track"] = False
            elif key == "notrack":
                kwargs["track"] = False
            elif key == "sampler" and value:
                kwargs["sampler"] = value
            elif key == "steps" and value.isdigit():
                kwargs["steps"] = int(value)
            elif key == "cfg" and value.replace(".", "", 1).isdigit():
                kwargs["guidance_scale"] = float(value)
            else:
                raise EvaluationError(
                    f"unknown option {opt!r} in model spec {spec!r}; use guided, raw, notrack, sampler=S, steps=K, cfg=G"
                )
        if not name.strip() or not path.strip():
            raise EvaluationError(f"model spec {spec!r} needs a name and a path: NAME=PATH")
        return cls(name.strip(), path.strip(), **kwargs)


@dataclass(frozen=True)
class BenchmarkConfig:
    """Settings of :func:`run_benchmark`.

    Attributes:
        split: dataset split of the items.
        max_items: at most this many items (seeded random subset), None for all.
        repetitions: generations per model (different seeds) for the intervals.
        samples_per_item: samples per item and repetition (>= 2 gives SD).
        reference_split, reference_items: ground-truth set for FID/KID (seeded subset).
        recognizer: recognizer path or ``"default"`` (the one shipped in the package).
        evaluator: motion-text evaluator path, ``"default"`` (shipped) or None (no columns).
        bootstrap: bootstrap resamples of the evaluator's FID / KID intervals.
        feature_repetitions: repetitions of the random pairs/subsets of DIV/MM/KID.
        eval: per-sequence evaluation settings (pitch, frame stride, ...).
        seed: seed of the item subset and of the generations.
        workers: processes for the per-sequence metrics (1: in this process).
        hand_model: hand model the dataset and the models must use (None: the dataset's, see
            its index; each model folder's ``model.json`` must agree).
        mano_dir: MANO folder for MANO data and models (None: ``$HOISYNTH_MANO_DIR``).
        physics: robots to simulate every row's motions on (``hoisynth.sim.evaluate``: SR,
            SR lift, HT, HT share per robot; first repetition only); empty for none.
        physics_trials: simulation trials per sequence.
        reversed_ground_truth: add the row :data:`REVERSED_GT` (every item's ground truth
            played backwards; embedding columns only).
    """

    split: str = "test"
    max_items: int | None = None
    repetitions: int = 1
    samples_per_item: int = 1
    reference_split: str = "train"
    reference_items: int = 500
    recognizer: str = "default"
    evaluator: str | None = "default"
    bootstrap: int = 200
    feature_repetitions: int = 10
    eval: EvalConfig = field(default_factory=EvalConfig)
    seed: int = 0
    workers: int = 1
    hand_model: str | None = None
    mano_dir: str | None = None
    physics: tuple[str, ...] = ()
    physics_trials: int = 10
    reversed_ground_truth: bool = False


#: The simulator's physics columns (:func:`hoisynth.sim.evaluate.physics_columns`): (sequences,
#: robots, trials, seed, progress) -> (row summaries, per-sequence values). The caller passes it
#: in, so that the evaluation layer does not import the simulator above it.
PhysicsColumns = Callable[
    [Sequence[Any], Sequence[str], int, int, bool],
    tuple[dict[str, Summary], list[dict[str, float]]],
]


@dataclass
class _Row:
    """Evaluations of one model (all repetitions)."""

    evaluations: list[list[SequenceEvaluation]] = field(default_factory=list)
    sequences: list[list[Any]] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)


def _feature_summary(
    recognizer: ActionRecognizer,
    seqs: list,
    actions: list[str],
    ref_emb: np.ndarray,
    cfg: BenchmarkConfig,
    hand_model: HandModelSet,
) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    from hoisynth.eval.feature_metrics import feature_metrics, top1_accuracy
    from hoisynth.eval.recognition import embed_sequences

    emb, logits = embed_sequences(recognizer, seqs, hand_model)
    # Actions the recognizer was not trained on (e.g. data v2's move / turn_over) get their own
    # label codes after its C classes (for MM) and are left out of AR.
    classes = list(recognizer.classes)
    extra = sorted({a for a in actions if a not in classes})
    codes = {c: i for i, c in enumerate(classes + extra)}
    labels = np.array([codes[a] for a in actions], np.int64)
    padded = np.concatenate([logits, np.full((len(logits), len(extra)), -1e9, logits.dtype)], 1)
    fm = feature_metrics(emb, padded, labels, ref_emb, cfg.feature_repetitions, cfg.seed)
    values = {k: v for k, v in fm.as_dict().items() if k in FEATURE_METRIC_KEYS}
    known = labels < len(classes)
    values["ar"] = top1_accuracy(logits[known], labels[known]) if known.any() else float("nan")
    return values, logits.argmax(axis=1), labels


def _evaluator_summary(
    evaluator: MotionTextEvaluator,
    seqs: list,
    actions: list[str],
    texts: list[str],
    reference: tuple[np.ndarray, np.ndarray] | None,
    cfg: BenchmarkConfig,
    hand_model: HandModelSet,
) -> tuple[dict[str, Summary], np.ndarray, np.ndarray]:
    """The evaluator's columns of one row (bootstrap intervals where there are), the
    per-sequence hits of the direction-aware AR and the row's embeddings (FID-MT features)."""
    from hoisynth.eval.motion_text import set_metrics

    feats = evaluator.embed(seqs, hand_model)
    values = set_metrics(evaluator, feats, actions, texts, reference, cfg.bootstrap, cfg.seed)
    n = len(seqs)
    row = {k: Summary(v, lo, hi, float("nan"), n if np.isfinite(lo) else 1)
           for k, (v, lo, hi) in values.items()}  # fmt: skip
    known = np.array([a in evaluator.classes for a in actions], dtype=bool)
    labels = np.full(len(actions), -1, dtype=np.int64)
    if known.any():
        labels[known] = evaluator.class_indices(
            [a for a, k in zip(actions, known, strict=True) if k]
        )
    hits = ((feats.action_logits.argmax(1) == labels) & (feats.forward_prob > 0.5)).astype(float)
    hits[~known] = np.nan  # an action the evaluator has no class for (GRAB's pick_all): no AR
    return row, hits, np.asarray(feats.embedding)


def matched_reference(
    reference: tuple[np.ndarray, np.ndarray], actions: list[str], seed: int
) -> np.ndarray | None:
    """The class-matched reference embeddings FID-MT uses for items of these ``actions``
    (:func:`hoisynth.eval.motion_text.set_metrics`: the same subset for the same seed), or
    None where an action has no reference motion."""
    from hoisynth.eval.feature_metrics import class_matched_indices

    ref_emb, ref_actions = reference
    try:
        return ref_emb[class_matched_indices(ref_actions, np.asarray(actions), seed)]
    except EvaluationError:
        return None


def paired_fid_difference(
    emb: np.ndarray, gt_emb: np.ndarray, ref: np.ndarray | None, num: int, seed: int
) -> Summary:
    """``FID(emb, ref) - FID(gt_emb, ref)`` with the paired bootstrap 95% interval (row i of
    both is the same item); NaN where the covariances are degenerate (a handful of motions)."""
    from hoisynth.eval.feature_metrics import fid_difference_interval

    nan = float("nan")
    if ref is None or len(emb) != len(gt_emb) or len(emb) < 2:
        return Summary(nan, nan, nan, nan, 1)
    try:
        d = fid_difference_interval(emb, gt_emb, ref, num, seed)
    except EvaluationError:
        return Summary(nan, nan, nan, nan, 1)
    return Summary(d.value, d.low, d.high, nan, len(emb))


def run_benchmark(
    dataset_dir: str | Path,
    models: list[BenchmarkModel],
    config: BenchmarkConfig | None = None,
    progress: bool = True,
    physics_columns: PhysicsColumns | None = None,
) -> EvalReport:
    """Evaluate ground truth and every model on the split's items; see the module docstring.

    ``physics_columns`` computes the physics columns when ``config.physics`` names robots
    (the CLI passes :func:`hoisynth.sim.evaluate.physics_columns`).

    Returns an :class:`EvalReport` (``.save(path)`` writes Markdown/CSV/JSON); its metadata
    holds per-action AR per row (``"per_action_ar"``) and the settings.
    """
    from tqdm.auto import tqdm

    from hoisynth.data.sequence import HOISequence
    from hoisynth.eval.recognition import embed_sequences, load_recognizer
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.hands import HandModelSet, check_name
    from hoisynth.pipeline import GenerationConfig, GraspReference, HOIPipeline

    cfg = config or BenchmarkConfig()
    if cfg.repetitions < 1 or cfg.samples_per_item < 1:
        raise EvaluationError("repetitions and samples_per_item must be >= 1")
    if cfg.physics and physics_columns is None:
        raise EvaluationError(
            "the benchmark's physics columns need the simulator; pass "
            "physics_columns=hoisynth.sim.evaluate.physics_columns or no physics robots"
        )
    names = [m.name for m in models]
    if len(set(names)) != len(names) or "ground truth" in names:
        raise EvaluationError(f"model names must be unique and not 'ground truth': {names}")
    directory = Path(dataset_dir)
    index = read_index(directory)
    hand_name = index.hand_model if cfg.hand_model is None else check_name(cfg.hand_model)
    if hand_name != index.hand_model:
        raise EvaluationError(
            f"the sequences in {directory} are for the {index.hand_model!r} hand model, not "
            f"{hand_name!r}; pass --hand-model {index.hand_model}"
        )
    items = subset_records(split_records(directory, cfg.split), cfg.max_items, cfg.seed)
    refs = subset_records(
        split_records(directory, cfg.reference_split), cfg.reference_items, cfg.seed + 1
    )
    recognizer = load_recognizer(
        DEFAULT_RECOGNIZER if cfg.recognizer == "default" else cfg.recognizer
    )
    hand = HandModelSet(cfg.mano_dir)
    hand(hand_name)  # a missing MANO folder fails here, before any work
    # Every model is loaded (and its hand model checked) before any work, too.
    pipes = {
        m.name: HOIPipeline.from_pretrained(
            m.checkpoint, hand_model=hand_name, mano_dir=cfg.mano_dir
        )
        for m in models
    }
    ref_emb, _ = embed_sequences(recognizer, [directory / r.file for r in refs], hand)
    evaluator = ev_reference = None
    if cfg.evaluator is not None:
        from hoisynth.eval.motion_text import load_evaluator, reference_set

        evaluator = load_evaluator(cfg.evaluator)
        ev_reference = reference_set(
            evaluator, [directory / r.file for r in refs], [r.action for r in refs], hand
        )

    gt = [HOISequence.load(directory / r.file) for r in items]
    names_gt = [Path(r.file).stem for r in items]
    actions = [r.action for r in items]
    prompts = [truth.texts["detailed"][0] for truth in gt]
    t_start = time.perf_counter()
    gt_evals = evaluate_all(
        gt, names_gt, cfg.eval, cfg.workers, "eval ground truth", progress, cfg.mano_dir
    )
    gt_eval_seconds = time.perf_counter() - t_start

    rows: dict[str, dict[str, Summary]] = {}
    per_seq: dict[str, list[dict[str, Any]]] = {}
    per_action: dict[str, dict[str, float]] = {}
    gt_report = build_report(gt_evals, None, cfg.eval, generated_name="ground truth")
    rows["ground truth"] = gt_report.rows["ground truth"]
    per_seq["ground truth"] = gt_report.per_sequence["ground truth"]
    feats, pred, labels = _feature_summary(recognizer, gt, actions, ref_emb, cfg, hand)
    rows["ground truth"].update({k: summarize([v]) for k, v in feats.items()})
    per_action["ground truth"] = _per_action(pred, labels, recognizer.classes)
    if cfg.physics:
        assert physics_columns is not None  # checked above
        sim_rows, _ = physics_columns(gt, cfg.physics, cfg.physics_trials, cfg.seed, progress)
        rows["ground truth"].update(sim_rows)
    per_action_dir: dict[str, dict[str, float]] = {}
    gt_emb = ev_ref = None
    if evaluator is not None:
        ev_row, hits, gt_emb = _evaluator_summary(
            evaluator, gt, actions, prompts, ev_reference, cfg, hand
        )
        rows["ground truth"].update(ev_row)
        per_action_dir["ground truth"] = _per_action_hits(hits, actions)
        ev_ref = matched_reference(ev_reference, actions, cfg.seed)
    if cfg.reversed_ground_truth:
        from hoisynth.eval.motion_text import reverse_sequence

        rev = [reverse_sequence(s) for s in gt]
        feats, pred, labels = _feature_summary(recognizer, rev, actions, ref_emb, cfg, hand)
        rows[REVERSED_GT] = {k: summarize([v]) for k, v in feats.items()}
        per_action[REVERSED_GT] = _per_action(pred, labels, recognizer.classes)
        if evaluator is not None:
            ev_row, hits, emb = _evaluator_summary(
                evaluator, rev, actions, prompts, ev_reference, cfg, hand
            )
            rows[REVERSED_GT].update(ev_row)
            rows[REVERSED_GT]["dfid_mt"] = paired_fid_difference(
                emb, gt_emb, ev_ref, cfg.bootstrap, cfg.seed
            )
            per_action_dir[REVERSED_GT] = _per_action_hits(hits, actions)

    for model in models:
        pipe = pipes[model.name]
        gen_cfg = GenerationConfig(
            sampler=model.sampler,
            steps=model.steps,
            refine_contacts=model.refine,
            contact_track=model.track,
            guidance_scale=model.guidance_scale,
        )
        rep_rows: list[dict[str, Summary]] = []
        rep_feats: list[dict[str, float]] = []
        rep_ev: list[dict[str, Summary]] = []
        records: list[dict[str, Any]] = []
        for rep in range(cfg.repetitions):
            seqs, seq_names, seq_actions, seconds = [], [], [], []
            bar = tqdm(
                list(zip(items, gt, names_gt, strict=True)),
                desc=f"{model.name} ({rep + 1}/{cfg.repetitions})",
                disable=not progress,
                unit="item",
            )
            for k, (rec, truth, name) in enumerate(bar):
                text = truth.texts["detailed"][0]
                mesh = ObjectMesh.from_trimesh(
                    truth.object_mesh_trimesh(), repair=False, name=rec.object
                )
                reference = (
                    GraspReference.from_sequence(truth, hand_model=pipe.hand_model)
                    if model.grasp_guidance
                    else None
                )
                t0 = time.perf_counter()
                out = pipe.generate(
                    text, mesh, cfg.samples_per_item, cfg.seed + 100_003 * rep + k, gen_cfg,
                    grasp_reference=reference,
                )  # fmt: skip
                seconds.append((time.perf_counter() - t0) / cfg.samples_per_item)
                for j, seq in enumerate(out):
                    seq.metadata["reference_id"] = name
                    seq.metadata["condition_id"] = f"{name}/{rep}"
                    seqs.append(seq)
                    seq_names.append(f"{name}_s{j}")
                    seq_actions.append(actions[k])
            evals = evaluate_all(
                seqs, seq_names, cfg.eval, cfg.workers, f"eval {model.name}", progress,
                cfg.mano_dir,
            )  # fmt: skip
            report = build_report(evals, gt_evals, cfg.eval, generated_name=model.name)
            row = report.rows[model.name]
            row["seconds"] = summarize(seconds)
            rep_rows.append(row)
            feats, pred, labels = _feature_summary(
                recognizer, seqs, seq_actions, ref_emb, cfg, hand
            )
            rep_feats.append(feats)
            if evaluator is not None:
                item_texts = [prompts[i] for i in range(len(items))
                              for _ in range(cfg.samples_per_item)]  # fmt: skip
                ev_row, hits, emb = _evaluator_summary(
                    evaluator, seqs, seq_actions, item_texts, ev_reference, cfg, hand
                )
                if cfg.samples_per_item == 1:  # paired with ground truth item by item
                    ev_row["dfid_mt"] = paired_fid_difference(
                        emb, gt_emb, ev_ref, cfg.bootstrap, cfg.seed
                    )
                rep_ev.append(ev_row)
                if rep == 0:
                    per_action_dir[model.name] = _per_action_hits(hits, seq_actions)
            if rep == 0:
                records = report.per_sequence[model.name]
                per_action[model.name] = _per_action(pred, labels, recognizer.classes)
                if cfg.physics:
                    assert physics_columns is not None  # checked above
                    sim_rows, _ = physics_columns(
                        seqs, cfg.physics, cfg.physics_trials, cfg.seed, progress
                    )
        rows[model.name] = _combine(rep_rows, rep_feats)
        if cfg.physics:
            rows[model.name].update(sim_rows)
        if rep_ev:
            rows[model.name].update(_combine_evaluator(rep_ev))
        per_seq[model.name] = records
    meta = {
        "dataset": str(directory),
        "split": cfg.split,
        "items": len(items),
        "reference_split": cfg.reference_split,
        "reference_items": len(refs),
        "repetitions": cfg.repetitions,
        "samples_per_item": cfg.samples_per_item,
        "recognizer": str(cfg.recognizer),
        "evaluator": None if cfg.evaluator is None else str(cfg.evaluator),
        "bootstrap": cfg.bootstrap,
        "per_action_ar_dir": per_action_dir,
        "frame_stride": cfg.eval.physical.frame_stride,
        "pitch_m": cfg.eval.physical.pitch_m,
        "protocols": list(cfg.eval.protocols),
        "shell_voxels": cfg.eval.shell_voxels,
        "models": [m.__dict__ for m in models],
        "per_action_ar": per_action,
        "seed": cfg.seed,
        "workers": cfg.workers,
        "hand_model": hand_name,
        "physics": {"robots": list(cfg.physics), "trials": cfg.physics_trials},
        "reversed_ground_truth": cfg.reversed_ground_truth,
        "seconds_total": round(time.perf_counter() - t_start, 1),
        "seconds_eval_per_gt_sequence": round(gt_eval_seconds / max(len(gt), 1), 3),
    }
    return EvalReport(rows=rows, per_sequence=per_seq, metadata=meta)


_WORKER_HANDS: dict[str | None, Any] = {}


def _worker_hands(mano_dir: str | None) -> Any:
    from hoisynth.hands import HandModelSet

    if mano_dir not in _WORKER_HANDS:
        _WORKER_HANDS[mano_dir] = HandModelSet(mano_dir)
    return _WORKER_HANDS[mano_dir]


def _worker_init(one_thread: bool = True) -> None:
    import torch

    if one_thread:  # worker processes share the cores: one thread each
        torch.set_num_threads(1)


def _worker_eval(task: tuple) -> SequenceEvaluation:
    seq, name, config, mano_dir = task
    return evaluate_sequence(seq, _worker_hands(mano_dir).for_sequence(seq), name, config)


def evaluate_all(
    seqs: list,
    names: list[str],
    config: EvalConfig,
    workers: int = 1,
    desc: str = "eval",
    progress: bool = True,
    mano_dir: str | Path | None = None,
) -> list[SequenceEvaluation]:
    """:func:`evaluate_sequence` of every sequence (each with its own hand model; MANO from
    ``mano_dir`` or ``$HOISYNTH_MANO_DIR``), in order, on ``workers`` processes (spawned, one
    torch thread each); results do not depend on ``workers``."""
    from tqdm.auto import tqdm

    where = None if mano_dir is None else str(mano_dir)
    tasks = [(s, n, config, where) for s, n in zip(seqs, names, strict=True)]
    if workers <= 1 or len(tasks) < 2:
        return [_worker_eval(t) for t in tqdm(tasks, desc=desc, disable=not progress, unit="seq")]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(tasks)), ctx, initializer=_worker_init) as pool:
        it = pool.map(_worker_eval, tasks, chunksize=2)
        return list(tqdm(it, total=len(tasks), desc=desc, disable=not progress, unit="seq"))


def _per_action(pred: np.ndarray, labels: np.ndarray, classes: list[str]) -> dict[str, float]:
    out = {}
    for c, name in enumerate(classes):
        sel = labels == c
        if sel.any():
            out[name] = float((pred[sel] == c).mean())
    return out


def _per_action_hits(hits: np.ndarray, actions: list[str]) -> dict[str, float]:
    acts = np.asarray(actions)
    return {a: float(hits[acts == a].mean()) for a in sorted(set(actions))}  # NaN: no class


def _combine_evaluator(rep_ev: list[dict[str, Summary]]) -> dict[str, Summary]:
    """One repetition: its values and bootstrap intervals; several: the Student-t interval of
    the mean over repetitions."""
    if len(rep_ev) == 1:
        return dict(rep_ev[0])
    keys = dict.fromkeys(k for r in rep_ev for k in r)
    return {k: summarize([r[k].mean for r in rep_ev if k in r]) for k in keys}


def _combine(rep_rows: list[dict[str, Summary]], rep_feats: list[dict[str, float]]) -> dict:
    """One row from R repetitions (see the module docstring for the intervals)."""
    if len(rep_rows) == 1:
        row = dict(rep_rows[0])
        row.update({k: summarize([v]) for k, v in rep_feats[0].items()})
        return row
    keys = dict.fromkeys(k for r in rep_rows for k in r)
    row = {k: summarize([r[k].mean for r in rep_rows if k in r]) for k in keys}
    for k in rep_feats[0]:
        row[k] = summarize([f[k] for f in rep_feats])
    return row


def save_benchmark(report: EvalReport, out: str | Path, command: str | None = None) -> list[Path]:
    """Write ``OUT.md`` (table, command, notes), ``OUT.csv``, ``OUT.json`` and plots
    ``OUT_metrics.png`` (bars with intervals), ``OUT_ar_per_action.png`` and
    ``OUT_distributions.png`` (per-sequence IV / CR / penetration)."""
    from hoisynth._io import atomic_write_text
    from hoisynth.viz.plots import plot_metric_bars

    paths = report.save(out)
    base = paths[0].with_suffix("")
    protocols = report.metadata.get("protocols") or ["hoisynth"]
    keys = [k for k in table_metrics(protocols) if any(k in r for r in report.rows.values())]
    text = benchmark_markdown(report)
    if command:
        text += f"\nCommand: `{command}`\n"
    meta = report.metadata
    text += (
        f"\n{meta['items']} {meta['split']} items, {meta['repetitions']} repetition(s) x "
        f"{meta['samples_per_item']} sample(s) per model; FID/KID against {meta['reference_items']} "
        f"ground-truth {meta['reference_split']} motions; physical metrics every "
        f"{meta['frame_stride']} frame(s) at {meta['pitch_m'] * 1000:g} mm pitch; "
        f"protocols {', '.join(protocols)}"
        f"{' (IV by surface-shell voxels)' if meta.get('shell_voxels') else ''}.\n"
    )
    if meta.get("evaluator"):
        text += (
            f"AR dir, forward, FID-MT, KID-MT, R@k, MM-Dist and eff. dim from the motion-text "
            f"evaluator ({meta['evaluator']}); FID-MT / KID-MT against the reference resampled "
            f"to the items' action mix (FID-MT all: against the whole reference), with the "
            f"percentile bootstrap 95% interval [low, high] ({meta['bootstrap']} resamples of "
            f"items and reference); ΔFID-MT vs GT: the row's FID-MT minus ground truth's on the "
            f"same items and reference, paired bootstrap 95% interval (a difference is "
            f"significant when its interval excludes 0).\n"
        )
    from hoisynth.eval.functional import FUNCTIONAL_TABLE

    functional = [k for k in FUNCTIONAL_TABLE if any(k in r for r in report.rows.values())]
    if functional:
        text += "\nFunctional checks (`hoisynth/eval/functional.py`):\n\n"
        text += _table(report, functional)
    robots = (meta.get("physics") or {}).get("robots") or []
    if robots:
        register_metrics(robots)
        physics = physics_keys(robots)
        text += (
            f"\nPhysics (`hoisynth/sim`, MuJoCo, {meta['physics']['trials']} trials per "
            "sequence; SR strict, SR lift = FlowHOI Eq. S11, HT over successes, HT share of "
            "the holding window; docs/physics.md):\n\n"
        )
        text += _table(report, physics)
    atomic_write_text(paths[0], text)
    table = {
        name: {
            METRICS[k].label: (s.mean, s.half_width if np.isfinite(s.half_width) else 0.0)
            for k, s in row.items()
            if k in keys and np.isfinite(s.mean)
        }
        for name, row in report.rows.items()
    }
    bars = base.with_name(base.name + "_metrics.png")
    plot_metric_bars(
        table, bars, title="Benchmark (mean, 95% interval)",
        lower_is_better={METRICS[k].label: METRICS[k].better == "lower" for k in keys
                         if METRICS[k].better != "closer"},
    )  # fmt: skip
    per_action = meta["per_action_ar"]
    ar_table = {name: dict(v) for name, v in per_action.items()}
    ar_png = base.with_name(base.name + "_ar_per_action.png")
    plot_metric_bars(ar_table, ar_png, title="Action recognition accuracy per action")
    dist_png = base.with_name(base.name + "_distributions.png")
    _distributions(report, dist_png)
    return [*paths, bars, ar_png, dist_png]


def benchmark_markdown(report: EvalReport) -> str:
    """The report's three tables: embedding metrics (:data:`FEATURE_TABLE`), physical
    metrics of its protocols side by side (:func:`physical_table`), motion and control
    (:data:`MOTION_TABLE`); columns no row has are left out, as are rows with no cell in a table
    (the time-reversed ground truth has no physical or motion cells)."""
    protocols = report.metadata.get("protocols") or ["hoisynth"]
    parts = []
    for title, table in (
        ("Text and realism (embeddings)", FEATURE_TABLE),
        (f"Physical ({', '.join(protocols)} protocol{'s' if len(protocols) > 1 else ''})",
         physical_table(protocols)),
        ("Motion and control", MOTION_TABLE),
    ):  # fmt: skip
        keys = [k for k in table if any(k in r for r in report.rows.values())]
        if keys:
            parts.append(f"**{title}**\n\n" + _table(report, keys))
    return "\n".join(parts)


def _table(report: EvalReport, keys: list[str]) -> str:
    """``report.to_markdown(keys)`` without the rows that have none of the ``keys``."""
    rows = {n: r for n, r in report.rows.items() if any(k in r for k in keys)}
    return EvalReport(rows=rows, per_sequence={}, metadata={}).to_markdown(keys)


#: The markers between which ``--markdown`` writes the benchmark into a document.
MARKDOWN_BEGIN = "<!-- hoisynth benchmark: begin (generated, do not edit by hand) -->"
MARKDOWN_END = "<!-- hoisynth benchmark: end -->"


def check_markdown_target(path: str | Path) -> None:
    """Raise :class:`EvaluationError` unless ``path`` can take the benchmark: a missing file
    (written whole) or one with exactly one pair of :data:`MARKDOWN_BEGIN` / ``END`` markers."""
    path = Path(path)
    if path.suffix != ".md":
        raise EvaluationError(f"--markdown {path} is not a .md file; name a Markdown document")
    if not path.exists():
        if not path.parent.is_dir():
            raise EvaluationError(f"--markdown {path}: folder {path.parent} does not exist")
        return
    text = path.read_text(encoding="utf-8")
    begin, end = text.count(MARKDOWN_BEGIN), text.count(MARKDOWN_END)
    if begin != 1 or end != 1 or text.index(MARKDOWN_BEGIN) > text.index(MARKDOWN_END):
        raise EvaluationError(
            f"{path} needs one '{MARKDOWN_BEGIN}' line and one '{MARKDOWN_END}' line after it "
            "where the benchmark goes; add them or name a new file"
        )


def splice_markdown(path: str | Path, block: str) -> Path:
    """Write ``block`` between the markers of the document ``path`` (atomically; the rest of
    the document is kept byte for byte), or a new document of the block between markers."""
    from hoisynth._io import atomic_write_text

    path = Path(path)
    check_markdown_target(path)
    inner = f"{MARKDOWN_BEGIN}\n\n{block.strip()}\n\n{MARKDOWN_END}"
    if not path.exists():
        atomic_write_text(path, inner + "\n")
        return path
    text = path.read_text(encoding="utf-8")
    head, rest = text.split(MARKDOWN_BEGIN, 1)
    _, tail = rest.split(MARKDOWN_END, 1)
    atomic_write_text(path, head + inner + tail)
    return path


def _distributions(report: EvalReport, out_png: Path) -> None:
    """Box plots of per-sequence IV, max penetration depth and contact ratio per row."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    from hoisynth._io import atomic_open

    metrics = [k for k in ("iv_cm3", "id_max_mm", "cr") if k in METRICS]
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.5 * len(metrics), 3.8))
    for ax, k in zip(np.atleast_1d(axes), metrics, strict=True):
        data, labels = [], []
        for name, recs in report.per_sequence.items():
            vals = np.array([r.get(k, np.nan) for r in recs], np.float64)
            vals = vals[np.isfinite(vals)]
            if vals.size:
                data.append(vals)
                labels.append(name)
        if data:
            ax.boxplot(data, tick_labels=labels, showfliers=False)
        ax.set_title(f"{METRICS[k].label} [{METRICS[k].unit}] per sequence", fontsize=10)
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
        ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    with atomic_open(out_png, "wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
