"""The paper-style benchmark and the single-stage model it compares against."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hoisynth.errors import EvaluationError
from hoisynth.pipeline import PipelineError


@pytest.fixture(scope="module")
def single_stage_model(tiny_dataset, tmp_path_factory):
    from hoisynth.training.two_stage import train_two_stage

    out = tmp_path_factory.mktemp("single") / "model"
    overrides = [
        "max_steps=20", "batch_size=4", "progress=false", "ckpt_every=20", "warmup_steps=2",
        "backbone_overrides.dim=32", "backbone_overrides.ff_dim=64",
        "backbone_overrides.num_layers=1", "ema_decay=0.9", "data.num_frames=64",
    ]  # fmt: skip
    return train_two_stage("bench-single", tiny_dataset, out, overrides)


def test_single_stage_model_loads_and_generates(single_stage_model) -> None:
    from hoisynth.pipeline import GenerationConfig, GraspReference, HOIPipeline

    meta = json.loads((single_stage_model / "model.json").read_text())
    assert meta["single_stage"] is True and not (single_stage_model / "grasp").exists()
    pipe = HOIPipeline.from_pretrained(single_stage_model)
    assert pipe.grasp is None
    cfg = GenerationConfig(sampler="ddim", steps=5, num_frames=40, grasp_frames=10)
    seqs = pipe.generate(
        "The person lifts the glass with the right hand.", "glass_medium", 2, 0, cfg
    )
    assert len(seqs) == 2 and all(s.num_frames == 40 for s in seqs)
    assert 1 <= seqs[0].labels["grasp_frame"] < 39
    again = pipe.generate(
        "The person lifts the glass with the right hand.", "glass_medium", 2, 0, cfg
    )
    assert np.array_equal(seqs[0].hands["right"].transl, again[0].hands["right"].transl)
    ref = GraspReference({"right": {"global_orient": np.zeros(3), "transl": np.zeros(3),
                                    "hand_pose": np.zeros(45)}})  # fmt: skip
    with pytest.raises(PipelineError, match="single-stage"):
        pipe.generate("The person lifts the glass.", "glass_medium", 1, 0, cfg, ref)


def test_model_spec_parsing() -> None:
    from hoisynth.eval.benchmark import BenchmarkModel

    m = BenchmarkModel.parse("DiffH2O=runs/d,guided,sampler=ddim,steps=50,raw,cfg=4")
    assert m.guidance_scale == 4.0
    assert m.refine is False
    assert (m.name, m.checkpoint, m.grasp_guidance, m.sampler, m.steps) == (
        "DiffH2O",
        "runs/d",
        True,
        "ddim",
        50,
    )
    for bad in ("no-equals", "=path", "x=p,unknown"):
        with pytest.raises(EvaluationError):
            BenchmarkModel.parse(bad)


def test_benchmark_table_ground_truth_scores_what_it_should(
    tiny_dataset, tiny_model, single_stage_model, tmp_path
) -> None:
    from hoisynth.eval.benchmark import (
        BenchmarkConfig,
        BenchmarkModel,
        run_benchmark,
        save_benchmark,
    )
    from hoisynth.eval.physical import PhysicalConfig
    from hoisynth.eval.report import EvalConfig

    models = [
        BenchmarkModel("two-stage", str(tiny_model), steps=4),
        # The contact track is covered by the first row; the others skip it (time).
        BenchmarkModel(
            "two-stage guided", str(tiny_model), grasp_guidance=True, steps=4, track=False
        ),
        BenchmarkModel("single", str(single_stage_model), sampler="ddim", steps=4, track=False),
    ]
    cfg = BenchmarkConfig(
        split="train",
        max_items=3,
        repetitions=2,
        reference_items=6,
        eval=EvalConfig(physical=PhysicalConfig(frame_stride=10)),
        feature_repetitions=2,
        # The motion-text evaluator's columns have their own test
        # (test_eval_motion_text.py::test_shipped_evaluator_in_the_benchmark_and_eval).
        evaluator=None,
    )
    report = run_benchmark(tiny_dataset, models, cfg, progress=False)
    assert list(report.rows) == ["ground truth", "two-stage", "two-stage guided", "single"]
    gt = report.rows["ground truth"]
    # The shipped recognizer was trained on the full synthetic set: it knows these actions.
    assert gt["ar"].mean >= 2 / 3
    # Ground truth touches its object, barely penetrates, and uses the hands its text names.
    assert gt["cr"].mean > 0 and gt["id_max_mm"].mean < 6.0
    assert gt["hand_total"].mean == 1.0
    # The reference for FID is different motions (other items): finite and non-negative.
    for name, row in report.rows.items():
        assert np.isfinite(row["fid"].mean) and row["fid"].mean >= 0, name
        assert 0.0 <= row["ar"].mean <= 1.0
    assert report.rows["two-stage"]["seconds"].mean > 0
    # Two repetitions: model cells are means over repetitions with an interval (n = 2).
    assert report.rows["single"]["fid"].n == 2 and report.rows["single"]["cr"].n == 2
    assert report.metadata["items"] == 3
    paths = save_benchmark(report, tmp_path / "table", command="hoisynth benchmark ...")
    md = paths[0].read_text()
    assert "| ground truth |" in md and "AR" in md and "hoisynth benchmark" in md
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    assert {p.suffix for p in paths} == {".md", ".csv", ".json", ".png"}


def test_recognizer_cli_reports_accuracy(tiny_dataset) -> None:
    from typer.testing import CliRunner

    from hoisynth.cli import app

    result = CliRunner().invoke(app, ["recognizer", "eval", "--data", str(tiny_dataset), "--split", "train"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "train accuracy" in result.output
    # Sequences of actions the 8-class recognizer does not know are left out and said so.
    import json

    from hoisynth.eval.benchmark import DEFAULT_RECOGNIZER
    from hoisynth.eval.recognition import load_recognizer

    known = set(load_recognizer(DEFAULT_RECOGNIZER).classes)
    train = [r for r in json.loads((tiny_dataset / "index.json").read_text())["sequences"]
             if r["split"] == "train"]  # fmt: skip
    kept = sum(r["action"] in known for r in train)
    assert f"on {kept} sequences" in result.output
    assert ("left out" in result.output) == (kept < len(train))
    bad = CliRunner().invoke(app, ["recognizer", "eval", "--data", str(tiny_dataset), "--recognizer", "/nonexistent"])  # fmt: skip
    assert bad.exit_code != 0 and "error" in bad.output.lower()


def test_parallel_evaluation_matches_serial(tiny_dataset) -> None:
    from hoisynth.data.sequence import HOISequence
    from hoisynth.eval.benchmark import evaluate_all
    from hoisynth.eval.physical import PhysicalConfig
    from hoisynth.eval.report import EvalConfig

    index = json.loads((tiny_dataset / "index.json").read_text())["sequences"][:3]
    seqs = [HOISequence.load(tiny_dataset / r["file"]) for r in index]
    names = [r["file"] for r in index]
    cfg = EvalConfig(physical=PhysicalConfig(frame_stride=10))
    serial = evaluate_all(seqs, names, cfg, workers=1, progress=False)
    parallel = evaluate_all(seqs, names, cfg, workers=2, progress=False)
    assert [e.name for e in parallel] == names
    for a, b in zip(serial, parallel, strict=True):
        assert a.values() == pytest.approx(b.values(), nan_ok=True)


def test_benchmark_cli_writes_the_table(tiny_dataset, tiny_model, tmp_path) -> None:
    from typer.testing import CliRunner

    from hoisynth.cli import app
    from hoisynth.eval.benchmark import MARKDOWN_BEGIN, MARKDOWN_END

    out = tmp_path / "bench" / "table"
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Benchmark\n{MARKDOWN_BEGIN}\n{MARKDOWN_END}\nwords\n")
    args = ["benchmark", "--data", str(tiny_dataset), "--checkpoint", str(tiny_model),
            "--split", "train", "--items", "2", "--reference-items", "4", "--frame-stride", "10",
            "--out", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, [*args, "--markdown", str(doc)])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "bench" / "table.md").read_text()
    assert "| ground truth |" in text and f"| {tiny_model.name} |" in text
    assert "Command: `hoisynth" in text
    assert text.strip() in doc.read_text() and doc.read_text().endswith("words\n")
    (tmp_path / "bare.md").write_text("no markers\n")
    bad = CliRunner().invoke(app, [*args[:-1], str(tmp_path / "b3"), "--markdown",
                                   str(tmp_path / "bare.md")])  # fmt: skip
    assert bad.exit_code != 0 and "add them or name a new file" in bad.output
    assert not (tmp_path / "b3.md").exists()
    bad = CliRunner().invoke(app, [*args[:-2], "--out", str(tmp_path / "b2"), "--model", "oops"])
    assert bad.exit_code != 0 and "NAME=PATH" in bad.output
    assert not (tmp_path / "b2.md").exists()
