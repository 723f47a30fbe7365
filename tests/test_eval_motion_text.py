"""Motion-text evaluator: features, brief training that must learn, save/load, determinism."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

from hoisynth.data.index import DatasetIndex, IndexRecord
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import CheckpointError, EvaluationError, TrainingConfigError
from hoisynth.eval.motion_text import (
    MotionTextConfig,
    build_features,
    contact_targets,
    load_evaluator,
    motion_raw,
    object_targets,
    reverse_sequence,
    train_evaluator,
)
from hoisynth.eval.retrieval import direction_aware_accuracy, r_precision
from hoisynth.hands.openhand import OpenHand
from hoisynth.text import TextEmbedding, TextEncoder

SMALL = MotionTextConfig(
    hidden=48, layers=1, embed_dim=24, latent_dim=24, text_hidden=64, dropout=0.0, epochs=25,
    lr=5e-3, batch_size=8, val_fraction=0.0, seed=0,
)  # fmt: skip
T = 40  # frames at 10 fps
ACTIONS = {"lift": "lifts", "slide": "slides", "spin": "spins"}


class WordHash(TextEncoder):
    """A cheap deterministic bag-of-words encoder (32-D), so the test need not load MiniLM."""

    dim = 32

    def encode(self, texts):
        pooled = torch.zeros(len(texts), self.dim)
        for i, text in enumerate(texts):
            for word in text.lower().replace(".", "").split():
                g = torch.Generator().manual_seed(int.from_bytes(word.encode()[:7], "little"))
                pooled[i] += torch.randn(self.dim, generator=g)
        return TextEmbedding(pooled[:, None], torch.ones(len(texts), 1, dtype=torch.bool), pooled)


def _box() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32) * 0.03
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
         [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]  # fmt: skip
    return v, np.array(f, np.int64)


def _sequence(action: str, side: str, variant: int) -> HOISequence:
    """A hand reaches the box (frames 0-9), moves it (10-29: up, along x or about z) and holds."""
    rng = np.random.default_rng(hash((action, side, variant)) % 2**32)
    amp = 1.0 + 0.2 * rng.uniform(-1, 1)
    p0 = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 0.03])
    s = np.clip((np.arange(T) - 10) / 20.0, 0, 1)
    s = s * s * (3 - 2 * s)  # smooth step
    transl = np.repeat(p0[None], T, 0)
    orient = np.zeros((T, 3))
    if action == "lift":
        transl[:, 2] += 0.2 * amp * s
    elif action == "slide":
        transl[:, 0] += 0.25 * amp * s
    else:
        orient[:, 2] = np.pi * 0.8 * amp * s
    sign = -1.0 if side == "right" else 1.0
    grip = transl + np.array([0.07 * sign, 0.0, 0.02])
    rest = p0 + np.array([0.3 * sign, -0.1, 0.2])
    reach = np.clip(np.arange(T) / 10.0, 0, 1)[:, None]
    wrist = np.where(np.arange(T)[:, None] < 10, rest + (grip[10] - rest) * reach, grip)
    idle = np.repeat((p0 + np.array([-0.3 * sign, -0.1, 0.2]))[None], T, 0)
    tracks = {}
    for hand in ("right", "left"):
        tracks[hand] = HandTrack(np.zeros((T, 3)), np.zeros((T, 45)),
                                 wrist if hand == side else idle)  # fmt: skip
    verts, faces = _box()
    verb = ACTIONS[action]
    return HOISequence(
        fps=10.0, object_name="box", object_transl=transl, object_orient=orient, hands=tracks,
        object_vertices=verts, object_faces=faces,
        texts={"detailed": [f"A person {verb} the box with the {side} hand.",
                            f"The {side} hand {verb} the cube."],
               "simple": [f"{action} box {side}"]},
        labels={"action": action, "active_hands": side, "grasp_frame": 10},
    )  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """24 training sequences: 3 directed actions x 2 hands x 4 variants (no synthesiser)."""
    root = tmp_path_factory.mktemp("mt") / "ds"
    records = []
    for action in ACTIONS:
        for side in ("right", "left"):
            for k in range(4):
                name = f"train/{action}_{side}_{k}.npz"
                (root / "train").mkdir(parents=True, exist_ok=True)
                _sequence(action, side, k).save(root / name)
                records.append(IndexRecord(name, "train", "box", action, side, T, 10))
    DatasetIndex(records, "synthetic", fps=10.0).write(root)
    return root


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluator") / "ev.safetensors"
    return train_evaluator(dataset, out, SMALL, progress=False, text_encoder=WordHash())


def _train_seqs(dataset):
    records = json.loads((dataset / "index.json").read_text())["sequences"]
    return [HOISequence.load(dataset / r["file"]) for r in records], [r["action"] for r in records]


def test_features_reverse_exactly_and_ignore_table_position(dataset):
    hand = OpenHand()
    seq = _train_seqs(dataset)[0][0]
    raw = motion_raw(seq, hand)
    f = build_features(raw)
    assert f.shape == (raw.num_frames, 303) and np.isfinite(f).all()
    # reversing the raw arrays == featurising the reversed sequence
    rev = build_features(raw.window(0, raw.num_frames, reverse=True))
    assert np.allclose(rev, build_features(motion_raw(reverse_sequence(seq), hand)), atol=1e-5)
    assert not np.allclose(rev, f)
    # the whole scene moved on the table: same features
    moved = copy.deepcopy(seq)
    moved.object_transl = moved.object_transl + np.array([0.3, -0.2, 0.0], np.float32)
    for track in moved.hands.values():
        track.transl = track.transl + np.array([0.3, -0.2, 0.0], np.float32)
    assert np.allclose(build_features(motion_raw(moved, hand)), f, atol=2e-4)
    # targets: the reversed motion's object displacement is the negated forward one
    fwd_t, rev_t = object_targets(raw), object_targets(raw.window(0, raw.num_frames, True))
    assert np.allclose(rev_t[:3], -fwd_t[:3], atol=1e-5)
    c = contact_targets(raw)
    assert c.shape == (10,) and (0 <= c).all() and (c <= 1).all()
    assert np.allclose(contact_targets(raw.window(0, raw.num_frames, True)).reshape(2, 5),
                       c.reshape(2, 5)[:, ::-1], atol=0.5)  # fmt: skip


def test_training_learns_text_action_and_direction(trained, dataset):
    model = trained.model
    seqs, actions = _train_seqs(dataset)
    fwd = model.embed(seqs)
    rev = model.embed([reverse_sequence(s) for s in seqs])
    labels = model.class_indices(actions)
    # action and direction: far above chance (1 / classes, 0.5)
    assert np.mean(fwd.action_logits.argmax(1) == labels) > 0.9
    assert np.mean(fwd.forward_prob > 0.5) > 0.9 and np.mean(rev.forward_prob < 0.5) > 0.9
    assert direction_aware_accuracy(rev.action_logits, rev.forward_prob, labels) < 0.2
    # retrieval: top-1 among the 32 texts, chance 1/32
    texts = [s.texts["detailed"][0] for s in seqs]
    top = r_precision(fwd.latent, model.encode_texts(texts, WordHash()), texts, batch_size=24)
    # 6 distinct (action, hand) texts among 24: chance top-1 is about 1/6
    assert top[0] > 0.6 and top[2] > 0.9
    assert np.allclose(np.linalg.norm(fwd.latent, axis=1), 1.0, atol=1e-5)
    assert trained.epoch_losses[-1] < 0.5 * trained.epoch_losses[0]


def test_save_load_and_determinism(trained, dataset, tmp_path):
    seqs, _ = _train_seqs(dataset)
    back = load_evaluator(trained.path)
    a, b = trained.model.embed(seqs[:4]), back.embed(seqs[:4])
    assert np.array_equal(a.embedding, b.embedding) and back.classes == trained.model.classes
    short = MotionTextConfig(**{**SMALL.__dict__, "epochs": 1})
    one = train_evaluator(
        dataset, tmp_path / "a.safetensors", short, progress=False, text_encoder=WordHash()
    )
    two = train_evaluator(
        dataset, tmp_path / "b.safetensors", short, progress=False, text_encoder=WordHash()
    )
    for (k, v), w in zip(one.model.state_dict().items(), two.model.state_dict().values(),
                         strict=True):  # fmt: skip
        assert torch.equal(v, w), k
    assert torch.get_num_threads() >= 1


def test_errors(trained, dataset, tmp_path):
    with pytest.raises(CheckpointError, match="missing"):
        load_evaluator(tmp_path / "none.safetensors")
    weights = tmp_path / "x.safetensors"
    weights.write_bytes(trained.path.read_bytes()[:-8] + b"corrupt!")
    weights.with_suffix(".json").write_text(trained.path.with_suffix(".json").read_text())
    with pytest.raises(CheckpointError, match="does not match"):
        load_evaluator(weights)
    with pytest.raises(TrainingConfigError, match="temperature"):
        MotionTextConfig(temperature=0).validate()
    with pytest.raises(EvaluationError, match="not an evaluator class"):
        trained.model.class_indices(["juggle"])
    seq = _train_seqs(dataset)[0][0]
    with pytest.raises(EvaluationError, match="below the evaluator"):
        motion_raw(seq.downsample(5.0), OpenHand())


# ---------------------------------------------------------------------------- the shipped one
def test_shipped_evaluator_in_the_benchmark_and_eval(tiny_dataset):
    from hoisynth.data.texts import ACTION_CLASSES
    from hoisynth.eval.benchmark import REVERSED_GT, BenchmarkConfig, run_benchmark
    from hoisynth.eval.motion_text import DEFAULT_EVALUATOR
    from hoisynth.eval.physical import PhysicalConfig
    from hoisynth.eval.report import EvalConfig, EvalReport, add_evaluator_columns

    assert DEFAULT_EVALUATOR.stat().st_size < 5 * 2**20
    model = load_evaluator("default")
    assert model.classes == sorted(ACTION_CLASSES)
    cfg = BenchmarkConfig(split="train", max_items=4, reference_items=6, bootstrap=20,
                          eval=EvalConfig(physical=PhysicalConfig(frame_stride=10)),
                          feature_repetitions=2, reversed_ground_truth=True)  # fmt: skip
    report = run_benchmark(tiny_dataset, [], cfg, progress=False)
    gt = report.rows["ground truth"]
    assert 0.5 <= gt["ar_dir"].mean <= 1.0 and gt["forward"].mean >= 0.75
    # the time-reversed ground truth: embedding columns only, read backwards, not credited
    assert list(report.rows) == ["ground truth", REVERSED_GT]
    back = report.rows[REVERSED_GT]
    assert back["forward"].mean <= 0.25 and back["ar_dir"].mean < gt["ar_dir"].mean
    assert "ar" in back and "dfid_mt" in back and "iv_cm3" not in back
    assert 0 <= gt["r_top1"].mean <= gt["r_top3"].mean <= 1 and 0 <= gt["match"].mean <= 2
    assert gt["eff_dim"].mean >= 1 and report.metadata["evaluator"] == "default"
    # the eval command's columns: a reference row and a generated row (here: the motions reversed)
    records = json.loads((tiny_dataset / "index.json").read_text())["sequences"]
    seqs = [HOISequence.load(tiny_dataset / r["file"]) for r in records]
    rev = [reverse_sequence(s) for s in seqs]
    table = EvalReport(rows={"reference": {}, "generated": {}})
    add_evaluator_columns(table, "default", rev, seqs, bootstrap=20)
    ref_row, gen_row = table.rows["reference"], table.rows["generated"]
    assert ref_row["ar_dir"].mean > gen_row["ar_dir"].mean
    assert ref_row["forward"].mean > 0.7 > 0.3 > gen_row["forward"].mean
    assert np.isfinite(gen_row["fid_mt_unmatched"].mean) and "fid_mt_unmatched" not in ref_row


def test_benchmark_recognizer_columns_skip_unknown_actions(tiny_dataset):
    from hoisynth.eval.benchmark import DEFAULT_RECOGNIZER, BenchmarkConfig, _feature_summary
    from hoisynth.eval.recognition import embed_sequences, load_recognizer

    rec = load_recognizer(DEFAULT_RECOGNIZER)
    records = json.loads((tiny_dataset / "index.json").read_text())["sequences"][:4]
    seqs = [HOISequence.load(tiny_dataset / r["file"]) for r in records]
    ref, _ = embed_sequences(rec, seqs)
    actions = [r["action"] for r in records]
    cfg = BenchmarkConfig(feature_repetitions=1)
    known, pred, _ = _feature_summary(rec, seqs, actions, ref, cfg, None)
    # the same motions, two of them labelled with an action the recognizer does not know
    mixed, _, labels = _feature_summary(rec, seqs, actions[:2] + ["turn_over"] * 2, ref, cfg, None)
    ok = labels < len(rec.classes)  # the tiny data may hold v2's new actions too
    assert not ok[2:].any() and labels[2] == labels[3] >= len(rec.classes)
    expected = np.mean(pred[ok] == labels[ok]) if ok.any() else np.nan
    assert mixed["ar"] == pytest.approx(expected, nan_ok=True)
    assert known["fid"] == pytest.approx(mixed["fid"])


def test_evaluator_eval_cli_with_fid_noise(tiny_dataset):
    from typer.testing import CliRunner

    from hoisynth.cli import app

    runner = CliRunner()
    args = [
        "evaluator",
        "eval",
        "--data",
        str(tiny_dataset),
        "--split",
        "train",
        "--bootstrap",
        "5",
    ]
    res = runner.invoke(app, [*args, "--reference-items", "6", "--fid-noise", "4"])
    assert res.exit_code == 0, res.output
    assert "| all | 6 |" in res.output and "effective dimension" in res.output
    line = next(x for x in res.output.splitlines() if "random subsets of 4 items" in x)
    lo, hi = (float(v) for v in line.split("): ")[1].split(" ")[0].split("-"))
    assert 0 <= lo <= hi
    bad = runner.invoke(app, [*args, "--fid-noise", "30,eighty"])
    assert bad.exit_code != 0 and "--fid-noise must be comma-separated integers" in bad.output
    assert len(bad.output.strip().splitlines()) == 1
