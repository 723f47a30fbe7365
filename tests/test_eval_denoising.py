"""bench denoising: per-tau error of the clean estimate against the identity x_tau / tau."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.data.sequence import HOISequence
from hoisynth.errors import EvaluationError
from hoisynth.eval.denoising import denoising_errors, format_denoising_table, mean_ratio_above
from hoisynth.eval.records import split_records
from hoisynth.pipeline import HOIPipeline


def _test_sequences(folder):
    return [HOISequence.load(folder / r.file) for r in split_records(folder, "test")]


def test_identity_error_is_closed_form_and_an_identity_network_scores_one(tiny_dataset, tiny_model):
    pipe = HOIPipeline.from_pretrained(tiny_model)
    seqs = _test_sequences(tiny_dataset)
    taus = (0.6, 0.9)
    rows = denoising_errors(pipe, seqs, taus, seed=0)
    for row in rows:
        a = 1.0 - (1.0 - pipe.full.process.config.sigma_min) * row.tau
        # x_tau / tau - x1 = a(tau) / tau * noise, noise ~ N(0, 1) on thousands of entries
        assert row.identity_mse == pytest.approx((a / row.tau) ** 2, rel=0.05)
        assert row.network_mse > 0 and row.sequences == len(seqs)
        assert set(row.groups) == set(pipe.codec.config.slices())

    # A network whose clean estimate is its input / tau is exactly the identity: ratio 1.
    pipe.full.net = lambda x, t, cond: x / t.view(-1, 1, 1)
    for row in denoising_errors(pipe, seqs, taus, seed=0):
        assert row.ratio == pytest.approx(1.0, rel=1e-5)
    assert mean_ratio_above(rows, 0.85) == pytest.approx(rows[1].ratio)
    table = format_denoising_table(rows, groups=True)
    assert "network / identity" in table and "object.position" in table
    with pytest.raises(EvaluationError, match="in \\(0, 1\\)"):
        denoising_errors(pipe, seqs, (1.0,))
    with pytest.raises(EvaluationError, match="no sequences"):
        denoising_errors(pipe, [], taus)


def test_bench_denoising_cli(tiny_dataset, tiny_model):
    runner = CliRunner()
    res = runner.invoke(
        app,
        ["bench", "denoising", "--data", str(tiny_dataset), "--model", f"tiny={tiny_model}",
         "--num", "1", "--taus", "0.9,0.95"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "| 0.90 |" in res.output and "| 0.95 |" in res.output
    res = runner.invoke(app, ["bench", "denoising", "--data", str(tiny_dataset), "--taus", "x"])
    assert res.exit_code != 0 and "comma-separated" in res.output


def test_bench_eval_times_a_dataset_split(tiny_dataset):
    """``bench eval --data`` reads the index records (it indexed them as dicts before)."""
    res = CliRunner().invoke(
        app, ["bench", "eval", "--frames", "10", "--data", str(tiny_dataset), "--split", "test"]
    )
    assert res.exit_code == 0, res.output
    assert "s per sequence" in res.output and "test split of" in res.output
