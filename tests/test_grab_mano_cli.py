"""GRAB + MANO end to end through the CLI, on the GRAB-format and MANO-format fixtures.

``data prepare-grab`` -> ``train`` (a few steps of a tiny model) -> ``generate --checkpoint``
-> ``eval`` -> ``recognizer train`` -> ``benchmark`` -> ``text-following``, all with the MANO
hand model (from ``--mano-dir``; ``$HOISYNTH_MANO_DIR`` is unset for every command). The
annotation folder is written here in DiffH2O's format (no third-party files needed).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner, Result

from annotation_fixture import GRAB_FIXTURE_ANNOTATIONS, FakeAnnotation, write_fake_annotations
from grab_fixture import FakeGrab, write_fake_grab
from hoisynth.cli import app
from hoisynth.data.index import DatasetIndex, DatasetIndexError, IndexRecord
from hoisynth.data.sequence import HOISequence
from hoisynth.errors import HoisynthError
from hoisynth.hands import HandModelSet, create
from hoisynth.hands.base import HandModel
from hoisynth.training.checkpoint import resolve_checkpoint
from mano_fixture import write_fake_mano_dir

# Train objects (stapler, wineglass, cube) and DiffH2O's unseen test objects (mug, apple); the
# test actions (drink, pick_all) also occur in training, so a recognizer trained here knows them.
SEQUENCES = [
    ("s1", "mug", "drink", 1),
    ("s1", "stapler", "lift", None),
    ("s10", "apple", "lift", None),
    ("s2", "wineglass", "drink", 2),
    ("s2", "cube", "squeeze", 7),  # not annotated: no texts, sits out of text-conditioned training
]
ANNOTATIONS = [
    *GRAB_FIXTURE_ANNOTATIONS[:2],
    FakeAnnotation(
        "000746",
        "s10_apple_pick_all",
        "The person picks up the apple with the right hand and puts it back.",
    ),
    FakeAnnotation(
        "000400",
        "s2_wineglass_drink_2",
        "The person drinks from the wine glass held in their right hand.",
    ),
]
TINY = [
    "max_steps=3", "batch_size=4", "progress=false", "ckpt_every=3", "warmup_steps=1",
    "backbone_overrides.dim=32", "backbone_overrides.ff_dim=64",
    "backbone_overrides.num_layers=1", "ema_decay=0.9", "data.options.feature_workers=1",
]  # fmt: skip
NO_ENV = {"HOISYNTH_MANO_DIR": None}


@dataclass
class Run:
    grab: FakeGrab
    mano: Path
    data: Path
    model: Path
    generated: Path
    root: Path


def cli(*args: object) -> Result:
    return CliRunner().invoke(app, [str(a) for a in args], env=NO_ENV)


def ok(result: Result) -> Result:
    assert result.exit_code == 0, result.output
    return result


def one_line_error(result: Result, *fragments: str) -> str:
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def finite(row: dict, key: str) -> float:
    value = row[key]["mean"]
    assert value is not None and math.isfinite(value), (key, row[key])
    return float(value)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The fixtures, then prepare-grab, train and generate once for the module's tests."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("grab_mano")
    grab = write_fake_grab(root / "GRAB", SEQUENCES, n_frames=240, lift_frame=100)
    mano = write_fake_mano_dir(root / "mano")
    ann = write_fake_annotations(root / "annotations", ANNOTATIONS)
    data, model, generated = root / "data", root / "model", root / "generated"
    ok(cli("data", "prepare-grab", "--grab-dir", grab.root, "--mano-dir", mano,
           "--annotations", ann, "--out", data, "--fps", "20"))  # fmt: skip
    ok(cli("train", "--preset", "default", "--data", data, "--out", model,
           "--mano-dir", mano, *TINY))  # fmt: skip
    mesh = grab.root / "tools/object_meshes/contact_meshes/mug.ply"
    ok(cli("generate", "The person picks up the mug with their right hand.", "--object", mesh,
           "--checkpoint", model, "--mano-dir", mano, "--steps", "2", "--num-samples", "2",
           "--out", generated))  # fmt: skip
    return Run(grab, mano, data, model, generated, root)


def test_prepare_grab_writes_the_one_dataset_index(run: Run) -> None:
    index = DatasetIndex.read(run.data)
    assert (index.source, index.hand_model, index.fps) == ("grab", "mano", 20.0)
    assert len(index) == 10 and index.splits == ["test", "train"]
    assert {r.object for r in index.records("test")} == {"mug", "apple"}
    for rec in index.sequences:
        seq = HOISequence.load(run.data / rec.file)
        assert seq.hand_model == "mano" and seq.num_frames == rec.frames == 40
        assert rec.grasp_frame == seq.labels["grasp_frame"]
    # Every consumer reads it: data stats measures the MANO hands against the objects.
    out = ok(cli("data", "stats", run.data, "--mano-dir", run.mano, "--max-sequences", "2"))
    assert "sequences: 10" in out.output and "mean penetration depth" in out.output
    one_line_error(cli("data", "stats", run.data, "--max-sequences", "1"), "HOISYNTH_MANO_DIR")


def test_train_records_the_mano_hand_model(run: Run) -> None:
    meta = json.loads((run.model / "model.json").read_text())
    assert meta["hand_model"] == "mano" and set(meta["lengths_by_action"]) >= {"drink"}
    # The feature cache is keyed by the hand model.
    assert (run.data / "features" / "mano_scalar_pca24.npz").is_file()
    assert not list((run.data / "features").glob("openhand_*"))
    for stage in ("grasp", "full"):
        config = json.loads((resolve_checkpoint(run.model / stage) / "config.json").read_text())
        assert config["train_config"]["data"]["hand_model"] == "mano"
        assert config["train_config"]["data"]["fps"] == 20.0
    # The OpenHand model cannot be trained on MANO sequences: one line, before any work.
    bad = cli("train", "--preset", "default", "--data", run.data, "--out", run.root / "bad",
              "--hand-model", "openhand", *TINY)  # fmt: skip
    one_line_error(bad, "'mano' hand model", "--hand-model mano")


def test_generate_writes_mano_sequences(run: Run) -> None:
    summary = json.loads((run.generated / "summary.json").read_text())
    files = [s["file"] for p in summary["prompts"] for s in p["samples"]]
    assert files == ["sample_00.npz", "sample_01.npz"]
    mano = create("mano", run.mano, flat_hand_mean=True)
    for name in files:
        seq = HOISequence.load(run.generated / name)
        assert seq.hand_model == "mano" and seq.fps == 20.0
        verts = seq.hand_outputs(mano)["right"].vertices
        assert verts.shape[1] == mano.model_data("right").v_template.shape[0]
        assert torch.isfinite(verts).all()
    assert (run.generated / "index.html").is_file()
    # The model says which hand model it needs; another one is refused in one line.
    bad = cli("generate", "The person lifts the mug.", "--checkpoint", run.model,
              "--hand-model", "openhand", "--out", run.root / "bad_gen")  # fmt: skip
    one_line_error(bad, "trained with the 'mano' hand model")
    missing = cli("generate", "The person lifts the mug.", "--checkpoint", run.model,
                  "--out", run.root / "no_mano")  # fmt: skip
    one_line_error(missing, "--mano-dir", "HOISYNTH_MANO_DIR")
    assert not (run.root / "no_mano" / "sample_00.npz").exists()


def test_eval_on_mano_sequences(run: Run) -> None:
    out = run.root / "eval" / "report"
    ok(cli("eval", "--generated", run.generated, "--mano-dir", run.mano, "--out", out))
    row = json.loads(out.with_suffix(".json").read_text())["rows"]["generated"]
    assert row["iv_cm3"]["n"] == 2
    for key in ("iv_cm3", "id_max_mm", "cr", "jerk_pos", "acc_g_pos"):
        finite(row, key)
    missing = cli("eval", "--generated", run.generated, "--out", run.root / "eval2" / "r")
    one_line_error(missing, "--mano-dir", "HOISYNTH_MANO_DIR")
    assert not (run.root / "eval2").exists()
    wrong = cli("eval", "--generated", run.generated, "--hand-model", "openhand",
                "--out", run.root / "eval3" / "r")  # fmt: skip
    one_line_error(wrong, "'mano' hand model")


def test_benchmark_and_text_following_on_mano_data(run: Run) -> None:
    recognizer = run.root / "recognizer"
    ok(cli("recognizer", "train", "--data", run.data, "--out", recognizer, "--epochs", "2",
           "--mano-dir", run.mano))  # fmt: skip
    table = run.root / "bench" / "table"
    ok(cli("benchmark", "--data", run.data, "--checkpoint", run.model, "--mano-dir", run.mano,
           "--items", "2", "--reference-items", "2", "--frame-stride", "5",
           "--recognizer", recognizer, "--out", table))  # fmt: skip
    report = json.loads(table.with_suffix(".json").read_text())
    assert report["metadata"]["hand_model"] == "mano"
    truth, model = report["rows"]["ground truth"], report["rows"][run.model.name]
    # The fixture's right hand holds each object: MANO hands posed in the right place.
    assert finite(truth, "cr") > 0
    for key in ("iv_cm3", "cr", "jerk_pos", "ar", "fid", "seconds"):
        finite(model, key)
    # The shipped (OpenHand) model does not fit MANO data: one line, no table.
    bad = cli("benchmark", "--data", run.data, "--checkpoint", "default", "--mano-dir",
              run.mano, "--items", "1", "--recognizer", recognizer, "--out", run.root / "b2")  # fmt: skip
    one_line_error(bad, "trained with the 'openhand' hand model")
    assert not (run.root / "b2.md").exists()

    out = run.root / "text" / "tf"
    ok(cli("text-following", "--data", run.data, "--checkpoint", run.model, "--mano-dir",
           run.mano, "--per-hand", "1", "--steps", "2", "--out", out))  # fmt: skip
    result = json.loads(out.with_suffix(".json").read_text())
    assert result["samples"] == 2 and result["hand_counts"] == {
        "right": 1, "left": 1, "both": 0, "total": 2
    }  # fmt: skip
    assert {r["object"] for r in result["rows"]} <= {"mug", "apple"}
    assert math.isfinite(result["mean_penetration_mm"])


def test_render_and_hand_model_set_pick_the_sequences_model(run: Run) -> None:
    seq_path = run.generated / "sample_00.npz"
    png = run.root / "render" / "strip.png"
    ok(cli("render", seq_path, "-o", png, "--mano-dir", run.mano, "--width", "64",
           "--height", "48", "--stride", "10"))  # fmt: skip
    assert png.is_file() and png.stat().st_size > 0
    models = HandModelSet(run.mano)
    seq = HOISequence.load(seq_path)
    assert models.for_sequence(seq).name == "mano" and models("mano") is models("mano")


# ---------------------------------------------------------------------------- the index type
def _record(i: int, split: str = "train") -> IndexRecord:
    return IndexRecord(f"{split}/{i:06d}.npz", split, "mug_medium", "drink", "right", 50, 12)


def test_index_round_trip_and_errors(tmp_path: Path) -> None:
    index = DatasetIndex([_record(0), _record(1, "test")], "synthetic", fps=20.0,
                         info={"seconds": 1.0})  # fmt: skip
    index.records()[0].extra["quality"] = 0.5
    index.write(tmp_path)
    back = DatasetIndex.read(tmp_path)
    assert back == index and back.records("test")[0].file == "test/000001.npz"
    assert not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(DatasetIndexError, match="no index.json"):
        DatasetIndex.read(tmp_path / "empty")
    with pytest.raises(DatasetIndexError, match="unknown"):
        DatasetIndex([], "synthetic", hand_model="robot")


def test_index_reads_the_earlier_synthetic_index(tmp_path: Path) -> None:
    old = {"version": 3, "seconds": 2.5, "sequences": [_record(0).to_dict()]}
    (tmp_path / "index.json").write_text(json.dumps(old))
    (tmp_path / "config.json").write_text(json.dumps({"fps": 30.0}))
    index = DatasetIndex.read(tmp_path)
    assert (index.source, index.hand_model, index.fps) == ("synthetic", "openhand", 30.0)
    assert index.sequences == [_record(0)] and index.info == {"version": 3, "seconds": 2.5}


def test_index_refuses_the_earlier_grab_index_with_the_fix(tmp_path: Path) -> None:
    old = {"000001": {"file": "000001.npz", "sequence": "s1_stapler_pick_all", "object": "stapler",
                      "action": "pick_all", "subject": "s1", "mirrored": False}}  # fmt: skip
    (tmp_path / "index.json").write_text(json.dumps(old))
    with pytest.raises(DatasetIndexError, match="prepare-grab") as info:
        DatasetIndex.read(tmp_path)
    assert "\n" not in str(info.value) and "same --out" in str(info.value)
    # ... and so do the readers behind `data stats`, `benchmark` and training.
    result = cli("data", "stats", tmp_path)
    one_line_error(result, "older `hoisynth data prepare-grab`")


def test_mano_missing_is_one_line_naming_flag_and_env(tmp_path: Path) -> None:
    from hoisynth.errors import MissingAssetError

    with pytest.raises(MissingAssetError, match="--mano-dir.*HOISYNTH_MANO_DIR") as info:
        create("mano", tmp_path / "nowhere")
    assert "\n" not in str(info.value)


def test_grasp_guidance_synthesises_with_the_models_hand(
    run: Run, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--grasp-ref synth`` runs the grasp synthesiser with the model's own hand (MANO here).

    The fixture's fake MANO has its fingers on a line (no palm orientation), so the synthesiser
    itself is replaced by the grasp of a prepared GRAB sequence; that it refuses such a hand in
    one line is checked too."""
    from hoisynth.pipeline import GraspReference

    seen = []
    reference = GraspReference.from_sequence(
        HOISequence.load(next(run.data.glob("*.npz"))), sides=("right",),
        hand_model=create("mano", run.mano, flat_hand_mean=True),
    )  # fmt: skip

    def fake_synthesize(
        obj: object, sides: tuple[str, ...], hand_model: HandModel | None = None, **kwargs: object
    ) -> GraspReference:
        seen.append((hand_model.name, sides))
        return reference

    real_synthesize = GraspReference.synthesize
    monkeypatch.setattr(GraspReference, "synthesize", fake_synthesize)
    out = run.root / "guided"
    mesh = run.grab.root / "tools/object_meshes/contact_meshes/mug.ply"
    ok(cli("generate", "The person picks up the mug with their right hand.", "--object", mesh,
           "--checkpoint", run.model, "--mano-dir", run.mano, "--steps", "2",
           "--grasp-ref", "synth", "--out", out))  # fmt: skip
    assert seen == [("mano", ("right",))]
    seq = HOISequence.load(out / "sample_00.npz")
    assert seq.hand_model == "mano" and seq.metadata["grasp_guidance"] is True
    with pytest.raises(HoisynthError, match="on a line"):
        real_synthesize("mug_small", ("right",), create("mano", run.mano, flat_hand_mean=True))
