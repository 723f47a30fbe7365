"""The sharp edges of ``hoisynth generate``: output checks before any work, too few frames,
non-English prompts, progress, threads, summary fields; and the thread and language helpers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.errors import HoisynthError
from hoisynth.pipeline import GenerationConfig, HOIPipeline
from hoisynth.text.language import language_warning, looks_english
from hoisynth.threads import ENV_VAR, resolve_threads

PROMPT = "The person lifts the glass with their left hand."


def _base(tiny_model: Path, out: Path) -> list[str]:
    return ["generate", PROMPT, "--object", "glass_medium", "--checkpoint", str(tiny_model),
            "--steps", "2", "--out", str(out), "--no-html"]  # fmt: skip


def _no_model_load(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the model was loaded before the arguments were checked")

    monkeypatch.setattr(HOIPipeline, "from_pretrained", refuse)


def test_out_that_is_a_file_is_refused_before_any_work(tiny_model, tmp_path, monkeypatch) -> None:
    target = tmp_path / "taken"
    target.write_text("keep me")
    _no_model_load(monkeypatch)
    result = CliRunner().invoke(app, _base(tiny_model, target))
    assert result.exit_code == 2
    assert "is a file" in result.output and "folder" in result.output
    assert target.read_text() == "keep me"


def test_empty_prompt_is_refused_before_any_work(tiny_model, tmp_path, monkeypatch) -> None:
    _no_model_load(monkeypatch)
    args = _base(tiny_model, tmp_path / "out")
    args[1] = "   "
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "prompt is empty" in result.output
    assert not (tmp_path / "out").exists()


def test_frames_shorter_than_the_grasp_stage_are_refused(tiny_model, tmp_path) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(app, [*_base(tiny_model, out), "--frames", "5"])
    assert result.exit_code == 2, result.output
    assert "grasp stage" in result.output and "at least" in result.output
    assert not out.exists()
    pipe = HOIPipeline.from_pretrained(tiny_model)
    g, _ = pipe.typical_lengths(PROMPT)
    with pytest.raises(HoisynthError, match="grasp stage"):
        pipe.generate(PROMPT, "glass_medium", 1, 0, GenerationConfig(steps=2, num_frames=g))


def test_progress_threads_summary_and_language_warning(tiny_model, tmp_path) -> None:
    out = tmp_path / "out"
    german = "Die Person hebt das Glas mit der linken Hand und stellt es ab."
    args = _base(tiny_model, out)
    args[1] = german
    result = CliRunner().invoke(app, [*args, "--num-samples", "3", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "warning: the prompt does not look English" in result.output
    assert "generating" in result.output and "3/3" in result.output  # the progress bar
    summary = json.loads((out / "summary.json").read_text())
    assert summary["threads"] == 1
    sample = summary["prompts"][0]["samples"][0]
    assert 0.0 <= sample["near_surface_vertex_ratio"] <= 1.0
    assert set(sample["holding_frame_fraction"]) == {"right", "left"}
    assert "contact_ratio" not in sample and "contact_fraction" not in sample


def test_postprocess_flags_read_naturally() -> None:
    result = CliRunner().invoke(app, ["generate", "--help"], env={"COLUMNS": "200"})
    assert "--no-postprocess" in result.output and "--no-refine" in result.output
    assert "--no-no-" not in result.output and "--threads" in result.output


def test_summary_reuses_the_generation_grid(tiny_model) -> None:
    pipe = HOIPipeline.from_pretrained(tiny_model)
    seqs = pipe.generate(PROMPT, "glass_medium", 1, 0, GenerationConfig(steps=2))
    assert len(pipe._sdf_cache) == 1
    (grid,) = pipe._sdf_cache.values()
    built = []
    rows = pipe.summarize(seqs)
    assert len(pipe._sdf_cache) == 1  # the saved sample's object maps to the same grid
    from hoisynth.pipeline import summarize

    again = summarize(seqs, pipe.hand_model, sdf_for=lambda m: built.append(m) or grid)
    assert rows == again and len(built) == 1


def test_thread_count_does_not_change_the_motion(tiny_model) -> None:
    pipe = HOIPipeline.from_pretrained(tiny_model)
    before = torch.get_num_threads()
    try:
        runs = []
        for n in (1, 2):
            torch.set_num_threads(n)
            seq = pipe.generate(PROMPT, "glass_medium", 2, 3, GenerationConfig(steps=3))[1]
            runs.append(seq.hands["left"].transl)
    finally:
        torch.set_num_threads(before)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_resolve_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert resolve_threads(3) == 3
    assert 1 <= resolve_threads() <= 4
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert resolve_threads() == 2
    monkeypatch.setenv(ENV_VAR, "1")
    assert resolve_threads() == 1 and resolve_threads(5) == 5
    monkeypatch.setenv(ENV_VAR, "many")
    with pytest.raises(HoisynthError, match=ENV_VAR):
        resolve_threads()
    with pytest.raises(HoisynthError, match="at least 1"):
        resolve_threads(0)


@pytest.mark.parametrize(
    "text",
    [
        "The person picks up the mug with their left hand, drinks from it and puts it back.",
        "Someone grabs the bottle two-handed, shakes it a few times and sets it down.",
        "lift the apple",
        "A woman passes a banana from her right hand to her left.",
        "Mug: pick up, tilt, put down.",
    ],
)
def test_english_prompts_pass(text: str) -> None:
    assert looks_english(text) and language_warning(text) is None


@pytest.mark.parametrize(
    "text",
    [
        "Die Person nimmt die Tasse mit der rechten Hand und trinkt daraus.",
        "La personne prend la tasse avec la main droite puis la repose.",
        "La persona toma la botella con la mano izquierda y la agita.",
        "De persoon pakt de beker met de rechterhand.",
        "人が右手でマグカップを持ち上げる。",
        "Человек поднимает кружку правой рукой.",
    ],
)
def test_other_languages_are_flagged(text: str) -> None:
    assert not looks_english(text)
    assert "English" in language_warning(text)


@pytest.mark.parametrize(
    ("args", "taken"),
    [
        (["render", "SEQ", "-o", "OUT"], "folder"),
        (["export-html", "SEQ", "-o", "OUT"], "folder"),
        (["objects", "export", "mug_small", "-o", "OUT"], "folder"),
        (["hands", "render", "-o", "OUT"], "folder"),
        (["eval", "--generated", "DIR", "--out", "OUT"], "folder"),
        (["text-following", "--data", "DIR", "--out", "OUT"], "folder"),
        (["train", "--preset", "default", "--data", "DIR", "--out", "OUT"], "file"),
        (["data", "synth", "--out", "OUT"], "file"),
        (["recognizer", "train", "--data", "DIR", "--out", "OUT"], "file"),
    ],
)
def test_every_output_is_checked_first(args: list[str], taken: str, tmp_path: Path) -> None:
    """An output path that is already the wrong kind of thing is refused before any work."""
    seq = tmp_path / "seq.npz"
    seq.write_bytes(b"")  # never read: the output is checked first
    data = tmp_path / "data"
    data.mkdir()
    out = tmp_path / "taken"
    if taken == "folder":
        out.mkdir()
    else:
        out.write_text("keep me")
    names = {"SEQ": str(seq), "DIR": str(data), "OUT": str(out)}
    result = CliRunner().invoke(app, [names.get(a, a) for a in args])
    assert result.exit_code == 2, result.output
    assert f"is a {taken}" in result.output, result.output
    assert out.is_dir() if taken == "folder" else out.read_text() == "keep me"
