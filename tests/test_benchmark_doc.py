"""The benchmark's Markdown: tables per block, bootstrap intervals as [low, high], the paired
FID difference against ground truth, and writing the tables into a document between markers."""

from __future__ import annotations

import numpy as np
import pytest

from hoisynth.errors import EvaluationError
from hoisynth.eval.benchmark import (
    MARKDOWN_BEGIN,
    MARKDOWN_END,
    REVERSED_GT,
    benchmark_markdown,
    check_markdown_target,
    paired_fid_difference,
    splice_markdown,
)
from hoisynth.eval.report import EvalReport, Summary


def _report() -> EvalReport:
    nan = float("nan")
    gt = {
        "ar": Summary(1.0, nan, nan, nan, 1),
        "fid_mt": Summary(50.0, 48.0, 90.0, nan, 80),
        "iv_cm3": Summary(0.45, 0.25, 0.65, 0.1, 80),
        "diffh2o_iv_cm3": Summary(1.2, 1.0, 1.4, 0.1, 80),
        "od": Summary(0.15, nan, nan, nan, 1),
    }
    rev = {"ar": Summary(0.9, nan, nan, nan, 1), "dfid_mt": Summary(30.0, -5.0, 70.0, nan, 80)}
    return EvalReport(
        rows={"ground truth": gt, REVERSED_GT: rev},
        metadata={"protocols": ["hoisynth", "diffh2o"]},
    )


def test_markdown_blocks_and_bootstrap_brackets():
    text = benchmark_markdown(_report())
    feature, physical, motion = text.split("**")[2::2]
    assert "FID-MT [feat^2] ↓" in feature and "ΔFID-MT vs GT" in feature
    # bootstrap intervals are asymmetric: [low, high]; Student-t ones stay ±
    assert "| 50 [48, 90] |" in feature and "| 30 [-5, 70] |" in feature
    assert "0.45 ± 0.2" in physical and "IV DiffH2O" in physical
    # the reversed row has no physical / motion cell: it is not in those tables
    assert REVERSED_GT in feature and REVERSED_GT not in physical + motion
    assert physical.index("IV [cm^3]") < physical.index("IV DiffH2O")


def test_paired_fid_difference_known_answer():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(400, 4))
    good = rng.normal(size=(300, 4))
    shifted = good + np.array([2.0, 0, 0, 0])  # the same items, mean moved by 2: FID + 4
    d = paired_fid_difference(shifted, good, ref, 100, 0)
    assert d.mean == pytest.approx(4.0, abs=0.3) and d.low < d.mean < d.high and d.low > 0
    same = paired_fid_difference(good, good, ref, 20, 0)
    assert same.mean == 0 and same.low == same.high == 0
    assert np.isnan(paired_fid_difference(good[:10], good, ref, 20, 0).mean)  # not paired
    assert np.isnan(paired_fid_difference(good, good, None, 20, 0).mean)  # no reference


def test_splice_markdown(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text(f"# Title\n\nbefore\n{MARKDOWN_BEGIN}\nold table\n{MARKDOWN_END}\nafter\n")
    splice_markdown(doc, "| new | table |\n")
    text = doc.read_text()
    assert text.startswith("# Title\n\nbefore\n" + MARKDOWN_BEGIN) and text.endswith("after\n")
    assert "| new | table |" in text and "old table" not in text
    splice_markdown(doc, "second")  # rerunnable: the markers stay
    assert doc.read_text().count(MARKDOWN_BEGIN) == 1 and "second" in doc.read_text()
    fresh = splice_markdown(tmp_path / "new.md", "alone")
    assert fresh.read_text() == f"{MARKDOWN_BEGIN}\n\nalone\n\n{MARKDOWN_END}\n"
    bare = tmp_path / "bare.md"
    bare.write_text("no markers\n")
    with pytest.raises(EvaluationError, match="add them or name a new file"):
        splice_markdown(bare, "x")
    assert bare.read_text() == "no markers\n"  # untouched
    with pytest.raises(EvaluationError, match="not a .md file"):
        check_markdown_target(tmp_path / "table.txt")
    with pytest.raises(EvaluationError, match="does not exist"):
        check_markdown_target(tmp_path / "nowhere" / "t.md")
