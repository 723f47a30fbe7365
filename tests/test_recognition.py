"""Action recognizer: features, brief training that must learn, save/load, errors, determinism."""

from __future__ import annotations

import copy
import json
import shutil

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from conftest_data import TINY_OBJECTS, V2_TWO_HANDS
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.data.synth.generate import SynthConfig, generate_dataset
from hoisynth.errors import CheckpointError, EvaluationError, TrainingConfigError
from hoisynth.eval.feature_metrics import fid, top1_accuracy
from hoisynth.eval.recognition import (
    ActionRecognizer,
    RecognizerConfig,
    class_indices,
    embed_sequences,
    evaluate_recognizer,
    feature_dim,
    load_recognizer,
    recognition_features,
    recognizer_paths,
    save_recognizer,
    train_recognizer,
)
from hoisynth.hands.openhand import OpenHand

#: Small and fast; 10 fps halves the frames of the 20 fps synthetic data.
SMALL = RecognizerConfig(
    hidden=32,
    layers=1,
    embed_dim=16,
    dropout=0.0,
    fps=10.0,
    epochs=40,
    lr=3e-3,
    batch_size=8,
    val_fraction=0.0,
    seed=0,
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """32 training + 8 test sequences of all 8 actions (two objects, cheap grasps)."""
    cfg = SynthConfig(
        num_train=32,
        num_test=8,
        seed=3,
        workers=1,
        objects=TINY_OBJECTS,
        grasp_steps=20,
        grasp_candidates=1,
        texts_per_level=1,
        **V2_TWO_HANDS,
    )
    return generate_dataset(tmp_path_factory.mktemp("rec") / "ds", cfg, progress=False)


@pytest.fixture(scope="module")
def hand():
    return OpenHand()


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("recognizer") / "rec.safetensors"
    return train_recognizer(dataset, out, SMALL, progress=False)


def _split(dataset, split):
    records = json.loads((dataset / "index.json").read_text())["sequences"]
    return [r for r in records if r["split"] == split]


def _load(dataset, records):
    return [HOISequence.load(dataset / r["file"]) for r in records]


# ---------------------------------------------------------------------------- features
def test_features_layout_and_invariance(dataset, hand):
    seq = HOISequence.load(dataset / _split(dataset, "train")[0]["file"])
    t = seq.num_frames
    f = recognition_features(seq, hand, "hands")
    assert f.shape == (t, 126) == (t, feature_dim("hands")) and f.dtype == np.float32
    joints = seq.hand_outputs(hand, keypoints_only=True)
    origin = seq.object_transl[0]
    for k, side in enumerate(("right", "left")):
        expected = joints[side].joints.numpy() - origin
        np.testing.assert_allclose(
            f[:, 63 * k : 63 * (k + 1)].reshape(t, 21, 3), expected, atol=1e-6
        )

    g = recognition_features(seq, hand, "hands_object")
    assert g.shape == (t, 135)
    np.testing.assert_allclose(g[:, :126], f)
    np.testing.assert_allclose(g[:, 126:129], seq.object_transl - origin, atol=1e-6)
    rel = Rotation.from_rotvec(seq.object_orient) * Rotation.from_rotvec(seq.object_orient[0]).inv()
    mats = rel.as_matrix()
    np.testing.assert_allclose(g[:, 129:132], mats[:, :, 0], atol=1e-5)
    np.testing.assert_allclose(g[:, 132:135], mats[:, :, 1], atol=1e-5)
    np.testing.assert_allclose(g[0, 129:], [1, 0, 0, 0, 1, 0], atol=1e-6)

    # Translating the whole scene on the table leaves the features unchanged.
    moved = copy.deepcopy(seq)
    shift = np.array([0.3, -0.2, 0.05], np.float32)
    moved.object_transl = moved.object_transl + shift
    for track in moved.hands.values():
        track.transl = track.transl + shift
    np.testing.assert_allclose(recognition_features(moved, hand, "hands_object"), g, atol=2e-5)

    # An absent hand is zeros.
    moved.hands["left"] = HandTrack.absent(t)
    h = recognition_features(moved, hand, "hands")
    assert np.all(h[:, 63:] == 0) and np.abs(h[:, :63]).max() > 0.01


# ---------------------------------------------------------------------------- training
def test_training_learns(trained, dataset):
    model = trained.model
    assert model.classes == sorted({r["action"] for r in _split(dataset, "train")})
    assert len(model.classes) >= 6
    seqs = _load(dataset, _split(dataset, "train"))
    labels = class_indices(model, [s.labels["action"] for s in seqs])
    _, logits = embed_sequences(model, seqs)
    acc = top1_accuracy(logits, labels)
    assert acc == pytest.approx(trained.train_accuracy)
    # An untrained network with the same normalisation is near chance (1/C).
    torch.manual_seed(1)
    untrained = ActionRecognizer(SMALL, model.classes)
    untrained.load_state_dict(
        {**untrained.state_dict(), "feat_mean": model.feat_mean, "feat_std": model.feat_std}
    )
    _, logits0 = embed_sequences(untrained, seqs)
    acc0 = top1_accuracy(logits0, labels)
    assert acc >= 0.5, acc
    assert acc >= acc0 + 0.25, (acc, acc0)
    assert trained.epoch_losses[-1] < 0.6 * trained.epoch_losses[0]


def test_determinism(dataset, tmp_path):
    cfg = RecognizerConfig(**{**SMALL.__dict__, "epochs": 2, "val_fraction": 0.2})
    a = train_recognizer(dataset, tmp_path / "a", cfg, progress=False)
    b = train_recognizer(dataset, tmp_path / "b", cfg, progress=False)
    c = train_recognizer(
        dataset, tmp_path / "c", RecognizerConfig(**{**cfg.__dict__, "seed": 1}), progress=False
    )
    sa, sb, sc = (r.model.state_dict() for r in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert recognizer_paths(tmp_path / "a")[0].read_bytes() == (
        recognizer_paths(tmp_path / "b")[0].read_bytes()
    )
    assert a.model.info["num_val"] == round(0.2 * 32) and 0.0 <= a.val_accuracy <= 1.0


# ---------------------------------------------------------------------------- save / load
def test_save_load_roundtrip(trained, dataset, tmp_path):
    seqs = _load(dataset, _split(dataset, "test"))
    emb, logits = embed_sequences(trained.model, seqs)
    loaded = load_recognizer(trained.path)
    emb2, logits2 = embed_sequences(loaded, seqs, batch_size=3)
    np.testing.assert_allclose(emb2, emb, atol=1e-6)
    # another batch size reorders float32 sums: equal to float precision, not bit for bit
    np.testing.assert_allclose(logits2, logits, rtol=1e-6, atol=1e-6)
    assert loaded.classes == trained.model.classes and loaded.config == SMALL
    assert loaded.info["train_accuracy"] == pytest.approx(trained.train_accuracy)
    assert not loaded.training
    # Folder layout.
    folder = tmp_path / "folder"
    save_recognizer(loaded, folder)
    assert (folder / "recognizer.safetensors").is_file() and (folder / "recognizer.json").is_file()
    emb3, _ = embed_sequences(load_recognizer(folder), seqs, batch_size=3)
    np.testing.assert_array_equal(emb3, emb2)  # same batching: bit-identical
    assert fid(emb, emb3) == pytest.approx(0.0, abs=1e-6)


def _one_line_error(path, match):
    with pytest.raises(CheckpointError, match=match) as info:
        load_recognizer(path)
    assert "\n" not in str(info.value)


def test_load_errors(trained, tmp_path):
    weights, sidecar = recognizer_paths(trained.path)
    _one_line_error(tmp_path / "nothing.safetensors", "missing")

    bad = tmp_path / "corrupt.safetensors"
    shutil.copy(weights, bad)
    shutil.copy(sidecar, bad.with_suffix(".json"))
    data = bytearray(bad.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    _one_line_error(bad, "corrupt or replaced")

    bad.write_bytes(weights.read_bytes())
    bad.with_suffix(".json").write_text("{not json")
    _one_line_error(bad, "not valid JSON")

    meta = json.loads(sidecar.read_text())
    meta["config"]["hidden"] = 48
    bad.with_suffix(".json").write_text(json.dumps(meta))
    _one_line_error(bad, "does not fit the recognizer config")

    meta = json.loads(sidecar.read_text())
    meta["config"]["variant"] = "body"
    bad.with_suffix(".json").write_text(json.dumps(meta))
    _one_line_error(bad, "unusable config")

    meta = json.loads(sidecar.read_text())
    meta["format"] = "other"
    bad.with_suffix(".json").write_text(json.dumps(meta))
    _one_line_error(bad, "not an action-recognizer")


# ---------------------------------------------------------------------------- evaluation
def test_evaluate_recognizer(trained, dataset):
    result = evaluate_recognizer(trained.model, dataset, "test")
    records = _split(dataset, "test")
    assert sum(result.counts.values()) == len(records) == int(result.confusion.sum())
    _, logits = embed_sequences(trained.model, _load(dataset, records))
    labels = class_indices(trained.model, [r["action"] for r in records])
    assert result.accuracy == pytest.approx(top1_accuracy(logits, labels))
    for i, name in enumerate(result.classes):
        if result.counts[name]:
            expected = np.mean(logits.argmax(1)[labels == i] == i)
            assert result.per_class[name] == pytest.approx(expected)
        else:
            assert np.isnan(result.per_class[name])


def test_bad_inputs(trained, dataset, tmp_path):
    model = trained.model
    with pytest.raises(EvaluationError, match="variant"):
        feature_dim("body")
    with pytest.raises(EvaluationError, match=r"\(B, T, 126\)"):
        model(torch.zeros(2, 5, 135), torch.tensor([5, 5]))
    with pytest.raises(EvaluationError, match="lengths"):
        model(torch.zeros(2, 5, 126), torch.tensor([6, 5]))
    with pytest.raises(EvaluationError, match="not a recognizer class"):
        class_indices(model, ["juggle"])
    with pytest.raises(EvaluationError, match="no index.json"):
        evaluate_recognizer(model, tmp_path)
    with pytest.raises(EvaluationError, match="no sequences in split"):
        evaluate_recognizer(model, dataset, "val")
    with pytest.raises(TrainingConfigError, match="crop_min"):
        RecognizerConfig(crop_min=0.0).validate()
    with pytest.raises(TrainingConfigError, match="epochs"):
        train_recognizer(dataset, tmp_path / "x", RecognizerConfig(epochs=0), progress=False)
    slow = copy.deepcopy(HOISequence.load(dataset / _split(dataset, "test")[0]["file"]))
    slow.fps = 5.0
    with pytest.raises(EvaluationError, match="below the recognizer"):
        embed_sequences(model, [slow])
