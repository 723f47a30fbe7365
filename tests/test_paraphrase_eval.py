"""The paraphrase evaluation: its summary on a hand-built result, and the bench command."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from hoisynth.errors import HoisynthError
from hoisynth.eval.paraphrases import ParaphrasePrompt, ParaphraseResult


def _prompt(action: str, hands: str) -> ParaphrasePrompt:
    return ParaphrasePrompt("test", action, hands, "mug_medium", f"{action} with {hands}")


def test_summary_counts_what_it_says():
    prompts = [_prompt("pour", "right"), _prompt("pour", "none"), _prompt("shake", "both")]
    res = ParaphraseResult(
        prompts=prompts,
        recognized=["pour", "drink", "shake"],
        active_hands=["right", "left", "right"],
        action_accuracy=2 / 3,
        hands_accuracy=0.5,
        functional=[{"pour_ok": 1.0}, {"pour_ok": 0.0}, {"pour_ok": math.nan}],
        evaluator_actions=["pour", "pour", "shake"],
        forward_prob=[0.9, 0.2, 0.7],  # the second is read backwards: not credited by AR dir
    )
    s = res.summary()
    assert s["n"] == 3 and s["ar"] == pytest.approx(2 / 3)
    assert s["ar_evaluator"] == 1.0 and s["ar_dir"] == pytest.approx(2 / 3)
    assert s["hands"] == 0.5  # prompt 2 names no hand; prompt 3 wants both, got right
    assert s["pour_ok"] == 0.5  # the NaN row left out
    assert s["ar_dir_pour"] == 0.5 and s["ar_dir_shake"] == 1.0
    sub = res.summary([False, True, False])
    assert sub["n"] == 1 and sub["ar"] == 0.0 and math.isnan(sub["hands"])
    with pytest.raises(HoisynthError, match="mask has 2 entries for 3 prompts"):
        res.summary([True, False])


def test_bench_paraphrases_cli(tiny_model, tmp_path):
    from hoisynth.cli import app

    out = tmp_path / "para.json"
    res = CliRunner().invoke(
        app,
        ["bench", "paraphrases", "--model", f"tiny={tiny_model}", "--limit", "2",
         "--out", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "| tiny | all | 2 |" in res.output and "| tiny | share nothing |" in res.output
    report = json.loads(out.read_text())["tiny"]
    assert len(report["prompts"]) == 2
    for row in report["prompts"]:
        assert row["active_hands"] in ("right", "left", "both", "none")
        assert 0.0 <= row["forward_prob"] <= 1.0 and row["evaluator"]
    summary = report["summary"]["all"]
    assert summary["n"] == 2 and 0.0 <= summary["ar_dir"] <= summary["ar_evaluator"] <= 1.0
    bad = CliRunner().invoke(app, ["bench", "paraphrases", "--model", "default", "--split", "x"])
    assert bad.exit_code != 0 and len(bad.output.strip().splitlines()) == 1
