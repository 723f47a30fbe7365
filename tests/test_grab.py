"""GRAB preprocessing on a fake GRAB download with GRAB's real keys (see grab_fixture.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from annotation_fixture import GRAB_FIXTURE_ANNOTATIONS, write_fake_annotations
from grab_fixture import (
    GRAB_OFFSET,
    FakeGrab,
    save_grab_npz,
    write_fake_grab,
)
from hoisynth.data.grab import (
    GrabConfigError,
    GrabFormatError,
    detect_interaction,
    find_grab_layout,
    grab_sequence_name,
    load_grab_sequence,
    mirror_sequence,
    prepare_grab,
    read_grab_npz,
)
from hoisynth.data.grab_annotations import GrabAnnotations
from hoisynth.data.index import DatasetIndex
from hoisynth.data.sequence import HOISequence
from hoisynth.errors import HoisynthError, MissingAssetError
from hoisynth.hands.mano import MANOModel
from mano_fixture import write_fake_mano_dir

# Names that exist in DiffH2O's file_names.txt (ids 000075, 000001, 000746), plus one that does not.
SEQUENCES = [
    ("s1", "mug", "drink", 1),
    ("s1", "stapler", "lift", None),
    ("s10", "apple", "eat", 1),
    ("s2", "cube", "squeeze", 7),
]
MUG = "s1_mug_drink_1"


@pytest.fixture(scope="module")
def ann_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An annotation folder in DiffH2O's format for the fixture's sequences (written here)."""
    return write_fake_annotations(tmp_path_factory.mktemp("ann"), GRAB_FIXTURE_ANNOTATIONS)


def _one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("grab")


@pytest.fixture(scope="module")
def fake(work: Path) -> FakeGrab:
    return write_fake_grab(work / "GRAB", SEQUENCES, n_frames=240, lift_frame=100)


@pytest.fixture(scope="module")
def mano_dir(work: Path) -> Path:
    return write_fake_mano_dir(work / "mano")


@pytest.fixture(scope="module")
def mano(mano_dir: Path) -> MANOModel:
    return MANOModel.from_dir(mano_dir, flat_hand_mean=True, dtype=torch.float64)


@pytest.fixture(scope="module")
def ann(ann_dir: Path) -> GrabAnnotations:
    return GrabAnnotations.load(ann_dir)


@pytest.fixture(scope="module")
def mug(fake: FakeGrab, mano: MANOModel) -> HOISequence:
    return load_grab_sequence(fake.sequences[MUG].path, fake.root, mano)


@pytest.fixture(scope="module")
def prepared(fake: FakeGrab, mano_dir: Path, work: Path, ann: GrabAnnotations) -> Path:
    out = work / "out"
    prepare_grab(fake.root, mano_dir, ann, out, fps=30, progress=False)
    return out


def _hand_vertices(seq: HOISequence, mano: MANOModel) -> dict[str, np.ndarray]:
    return {s: o.vertices.numpy() for s, o in seq.hand_outputs(mano).items()}


# ---------------------------------------------------------------------------------- reading
def test_read_grab_npz_gives_nested_dicts(fake: FakeGrab) -> None:
    data = read_grab_npz(fake.sequences[MUG].path, fake.root)
    assert data["sbj_id"] == "s1" and data["obj_name"] == "mug" and data["gender"] == "male"
    assert float(data["framerate"]) == 120.0 and int(data["n_frames"]) == 240
    params = data["rhand"]["params"]
    assert params["hand_pose"].shape == (240, 24) and params["fullpose"].shape == (240, 45)
    assert params["transl"].dtype == np.float32
    assert data["rhand"]["vtemp"] == "tools/subject_meshes/male/s1_rhand.ply"
    assert data["object"]["object_mesh"] == "tools/object_meshes/contact_meshes/mug.ply"
    assert data["contact"]["body"].shape == (240, 10475)


_CALLED: list[str] = []


def _record_call() -> str:
    _CALLED.append("called")
    return "x"


class _Evil:
    def __reduce__(self) -> tuple:
        return (_record_call, ())


def test_read_refuses_pickled_code(tmp_path: Path) -> None:
    path = tmp_path / "s1" / "mug_drink_1.npz"
    save_grab_npz(path, {"framerate": np.float64(120), "rhand": {"params": _Evil()}})
    with pytest.raises(GrabFormatError) as exc:
        read_grab_npz(path)
    msg = _one_line(exc)
    assert "'rhand'" in msg and "refusing" in msg and "_record_call" in msg
    assert _CALLED == []


def test_read_refuses_files_outside_grab_dir(fake: FakeGrab, tmp_path: Path) -> None:
    outside = tmp_path / "s1" / "mug_drink_1.npz"
    outside.parent.mkdir()
    shutil.copy(fake.sequences[MUG].path, outside)
    with pytest.raises(GrabFormatError, match="outside the GRAB folder"):
        read_grab_npz(outside, fake.root)
    with pytest.raises(GrabFormatError, match="not an existing .npz"):
        read_grab_npz(tmp_path / "nothing.npz")


def test_names_and_layout(fake: FakeGrab) -> None:
    assert grab_sequence_name(Path("s1/mug_lift.npz")) == "s1_mug_pick_all"
    assert grab_sequence_name(Path("s3/cylinderlarge_lift_Retake.npz")) == (
        "s3_cylinderlarge_pick_all_Retake"
    )
    assert grab_sequence_name(Path("s1/doorknob_use_fun_1.npz")) == "s1_doorknob_use_fun_1"
    # --grab-dir may be the GRAB folder or its grab/ folder.
    assert find_grab_layout(fake.root).seq_dir == fake.seq_dir
    assert find_grab_layout(fake.seq_dir).seq_dir == fake.seq_dir


# ---------------------------------------------------------------------------------- loading
def test_load_shapes_fps_labels(mug: HOISequence, fake: FakeGrab) -> None:
    assert mug.fps == 120.0 and mug.num_frames == 240 and mug.hand_model == "mano"
    assert mug.present_sides == ["right", "left"]
    for track in mug.hands.values():
        assert track.hand_pose.shape == (240, 45) and track.betas.shape == (10,)
    assert mug.labels["action"] == "drink" and mug.labels["sequence"] == MUG
    assert mug.labels["subject"] == "s1" and mug.object_name == "mug"
    assert mug.metadata["source_path"] == "s1/mug_drink_1.npz"
    assert mug.metadata["framerate"] == 120.0 and mug.metadata["warnings"] == []
    truth = fake.sequences[MUG]
    np.testing.assert_allclose(mug.object_vertices, truth.object_vertices, atol=1e-7)
    np.testing.assert_array_equal(mug.object_faces, truth.object_faces)


def test_lift_is_diffh2o_pick_all(fake: FakeGrab, mano: MANOModel) -> None:
    seq = load_grab_sequence(fake.sequences["s1_stapler_pick_all"].path, fake.root, mano)
    assert seq.labels["action"] == "pick_all" and seq.labels["intent"] == "lift"


def test_load_reproduces_ground_truth_in_our_frame(
    mug: HOISequence, fake: FakeGrab, mano: MANOModel
) -> None:
    """Template fit, GRAB's transposed object rotation, yaw and table offset are all undone."""
    truth = fake.sequences[MUG]
    rot = torch.tensor(truth.object_orient)
    from hoisynth.geometry.rotations import axis_angle_to_matrix

    want_obj = (
        np.einsum("tij,vj->tvi", axis_angle_to_matrix(rot).numpy(), truth.object_vertices)
        + truth.object_transl[:, None]
    )
    np.testing.assert_allclose(mug.object_vertices_world(), want_obj, atol=1e-5)
    assert abs(mug.object_vertices_world()[0, :, 2].min()) < 1e-5  # resting on z = 0
    got = _hand_vertices(mug, mano)
    for side, h in truth.hands.items():
        np.testing.assert_allclose(mug.hands[side].betas, h["betas"], atol=1e-5)
        want = mano(
            torch.tensor(h["global_orient"]),
            torch.tensor(h["full_pose"]),
            torch.tensor(h["transl"]),
            betas=torch.tensor(h["betas"][None]),
            side=side,
        ).vertices.numpy()
        np.testing.assert_allclose(got[side], want, atol=1e-5)
    wt = mug.metadata["world_transform"]
    assert abs(abs(wt["yaw_rad"]) - np.pi) < 1e-6 and abs(wt["offset_m"][2] + GRAB_OFFSET[2]) < 1e-6


def test_pca_hand_pose_is_decoded(tmp_path: Path, mug: HOISequence, mano: MANOModel) -> None:
    pca = write_fake_grab(tmp_path, SEQUENCES[:1], n_frames=240, with_fullpose=False)
    seq = load_grab_sequence(pca.sequences[MUG].path, pca.root, mano)
    for side in ("right", "left"):
        np.testing.assert_allclose(seq.hands[side].hand_pose, mug.hands[side].hand_pose, atol=1e-6)
        assert "PCA" in seq.metadata["hand_shape"][side]["pose_source"]


def test_missing_template_falls_back_to_mean_shape(tmp_path: Path, mano: MANOModel) -> None:
    small = write_fake_grab(tmp_path, SEQUENCES[:1], n_frames=24, lift_frame=10, contact_frame=5)
    (small.root / "tools/subject_meshes/male/s1_lhand.ply").unlink()
    seq = load_grab_sequence(small.sequences[MUG].path, small.root, mano)
    assert np.all(seq.hands["left"].betas == 0) and np.any(seq.hands["right"].betas != 0)
    assert any("left hand" in w and "not found" in w for w in seq.metadata["warnings"])


def test_downsample_keeps_every_fourth_frame(mug: HOISequence) -> None:
    low = mug.downsample(30)
    assert low.fps == 30.0 and low.num_frames == 60
    np.testing.assert_array_equal(low.object_transl, mug.object_transl[::4])
    for side in ("right", "left"):
        np.testing.assert_array_equal(low.hands[side].hand_pose, mug.hands[side].hand_pose[::4])
        np.testing.assert_array_equal(low.hands[side].transl, mug.hands[side].transl[::4])


# ---------------------------------------------------------------------------------- interaction
@pytest.mark.parametrize("lift_frame", [100, 132])
def test_grasp_frame_where_object_starts_moving(
    tmp_path: Path, mano: MANOModel, lift_frame: int
) -> None:
    fk = write_fake_grab(tmp_path, SEQUENCES[:1], n_frames=200, lift_frame=lift_frame)
    seq = load_grab_sequence(fk.sequences[MUG].path, fk.root, mano).downsample(30)
    grasp, active, info = detect_interaction(seq, mano)
    assert grasp is not None and abs(grasp - lift_frame / 4) <= 1
    assert active == "right" and info["contact_fraction"]["left"] == 0.0


def test_mirror_is_exact_mirror_image(mug: HOISequence, mano: MANOModel) -> None:
    seq = mug.downsample(30)
    seq.labels["active_hands"] = "right"
    mirrored = mirror_sequence(seq, mano)
    assert mirrored.labels["active_hands"] == "left" and mirrored.labels["mirrored"] is True
    orig, mir = _hand_vertices(seq, mano), _hand_vertices(mirrored, mano)
    flip = np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(mir["left"], orig["right"] * flip, atol=1e-4)
    np.testing.assert_allclose(mir["right"], orig["left"] * flip, atol=1e-4)
    np.testing.assert_allclose(
        mirrored.object_vertices_world(), seq.object_vertices_world() * flip, atol=1e-5
    )
    mesh = mirrored.object_mesh_trimesh()
    assert mesh.is_watertight and mesh.volume > 0  # faces re-wound: still outward
    back = mirror_sequence(mirrored, mano)
    np.testing.assert_allclose(_hand_vertices(back, mano)["right"], orig["right"], atol=1e-4)


# ---------------------------------------------------------------------------------- prepare
def test_prepare_writes_ids_texts_and_labels(prepared: Path, ann: GrabAnnotations) -> None:
    names = sorted(p.name for p in prepared.glob("*.npz"))
    assert names == sorted(
        [
            "000075.npz",
            "M000075.npz",
            "000001.npz",
            "M000001.npz",
            "000746.npz",
            "M000746.npz",
            "s2_cube_squeeze_7.npz",
            "s2_cube_squeeze_7_m.npz",
        ]
    )
    seq = HOISequence.load(prepared / "000075.npz")
    rec, mrec = ann.by_id("000075"), ann.by_id("M000075")
    assert seq.fps == 30.0 and seq.num_frames == 60
    assert seq.labels["grasp_frame"] == 25 and seq.labels["active_hands"] == "right"
    assert seq.texts["simple"] == rec.simple and seq.texts["grasp"] == rec.grasp
    assert rec.csv_text in seq.texts["detailed"] and rec.detailed[0] in seq.texts["detailed"]
    mseq = HOISequence.load(prepared / "M000075.npz")
    assert mseq.texts["detailed"] == mrec.detailed and "left hand" in mseq.texts["detailed"][1]
    assert mseq.labels["active_hands"] == "left" and mseq.labels["grasp_frame"] == 25
    plain = HOISequence.load(prepared / "s2_cube_squeeze_7.npz")
    assert plain.texts == {"simple": [], "detailed": [], "grasp": []}


def test_prepare_index_and_splits(prepared: Path) -> None:
    index = DatasetIndex.read(prepared)
    assert (index.source, index.hand_model, index.fps, index.split_scheme) == (
        "grab",
        "mano",
        30.0,
        "objects",
    )
    rec = {r.file: r for r in index.sequences}["M000001.npz"]
    assert rec.to_dict() == {
        "file": "M000001.npz",
        "split": "train",
        "object": "stapler",
        "action": "pick_all",
        "active_hands": "left",
        "frames": 60,
        "grasp_frame": 25,
        "id": "M000001",
        "sequence": "s1_stapler_pick_all",
        "subject": "s1",
        "mirrored": True,
        "splits": {"objects": "train", "subjects": "train"},
    }
    assert {r.file for r in index.records("test")} == {
        "000075.npz",
        "M000075.npz",
        "000746.npz",
        "M000746.npz",
    }
    raw = json.loads((prepared / "index.json").read_text())
    assert raw["format"] == "hoisynth-dataset-index" and len(raw["sequences"]) == 8
    splits = json.loads((prepared / "splits.json").read_text())
    # mug and apple are DiffH2O's unseen test objects; subject 10 is the unseen test subject.
    assert sorted(splits["objects"]["test"]) == sorted(
        ["000075.npz", "M000075.npz", "000746.npz", "M000746.npz"]
    )
    assert "000001.npz" in splits["objects"]["train"]
    assert sorted(splits["subjects"]["test"]) == ["000746.npz", "M000746.npz"]
    assert len(splits["subjects"]["train"]) == 6


def test_rerun_skips_done_files(
    prepared: Path, fake: FakeGrab, mano_dir: Path, ann_dir: Path
) -> None:
    stamps = {p.name: p.stat().st_mtime_ns for p in prepared.glob("*.npz")}
    (prepared / "M000746.npz").unlink()
    result = prepare_grab(fake.root, mano_dir, ann_dir, prepared, progress=False)
    assert result.written == ["M000746.npz"]
    assert len(result.skipped) == 7
    for name, stamp in stamps.items():
        if name != "M000746.npz":
            assert (prepared / name).stat().st_mtime_ns == stamp
    assert not list(prepared.glob(".*.tmp"))


def test_csv_only_annotations(tmp_path: Path, mano_dir: Path) -> None:
    small = write_fake_grab(
        tmp_path / "G", SEQUENCES[:1], n_frames=24, lift_frame=10, contact_frame=5
    )
    csv_path = tmp_path / "ann" / "texts.csv"
    csv_path.parent.mkdir()
    csv_path.write_text(f'{MUG},"The person lifts the mug with their right hand."\n')
    result = prepare_grab(
        small.root,
        mano_dir,
        csv_path,
        tmp_path / "out",
        fps=20,
        progress=False,
        splits=("objects",),
    )
    assert sorted(result.written) == [f"{MUG}.npz", f"{MUG}_m.npz"]
    mirrored = HOISequence.load(tmp_path / "out" / f"{MUG}_m.npz")
    assert mirrored.fps == 20.0
    assert mirrored.texts["detailed"] == ["The person lifts the mug with their left hand."]
    assert result.splits == {"objects": {"train": [], "test": [f"{MUG}.npz", f"{MUG}_m.npz"]}}


# ---------------------------------------------------------------------------------- errors
@pytest.fixture()
def small(tmp_path: Path) -> FakeGrab:
    return write_fake_grab(
        tmp_path / "G", SEQUENCES[:1], n_frames=24, lift_frame=10, contact_frame=5
    )


def _edit(path: Path, change) -> None:  # type: ignore[no-untyped-def]
    data = read_grab_npz(path)
    change(data)
    save_grab_npz(path, data)


def test_error_grab_dir_missing_or_empty(tmp_path: Path, mano_dir: Path) -> None:
    with pytest.raises(MissingAssetError) as exc:
        prepare_grab(tmp_path / "nope", mano_dir, None, tmp_path / "out")
    assert "does not exist" in _one_line(exc) and "grab.is.tue.mpg.de" in str(exc.value)
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingAssetError) as exc:
        prepare_grab(tmp_path / "empty", mano_dir, None, tmp_path / "out")
    assert "no s<N>/ subject folders" in _one_line(exc) and "grab.is.tue.mpg.de" in str(exc.value)
    (tmp_path / "empty" / "s1").mkdir()
    with pytest.raises(MissingAssetError, match="no .npz sequences"):
        prepare_grab(tmp_path / "empty", mano_dir, None, tmp_path / "out")


def test_error_object_mesh_missing(small: FakeGrab, mano: MANOModel) -> None:
    (small.root / "tools/object_meshes/contact_meshes/mug.ply").unlink()
    with pytest.raises(MissingAssetError) as exc:
        load_grab_sequence(small.sequences[MUG].path, small.root, mano)
    msg = _one_line(exc)
    assert "object mesh tools/object_meshes/contact_meshes/mug.ply" in msg and "s1/mug" in msg


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (lambda d: d.pop("rhand"), "'rhand'"),
        (lambda d: d["lhand"]["params"].pop("transl"), "'lhand.params.transl'"),
        (lambda d: d["object"].pop("object_mesh"), "'object.object_mesh'"),
        (
            lambda d: d["rhand"]["params"].update(fullpose=np.zeros((24, 44))),
            "'rhand.params.fullpose' has shape (24, 44)",
        ),
        (lambda d: d["object"]["params"].update(transl=np.zeros((23, 3))), "'n_frames' is 24"),
    ],
)
def test_error_wrong_keys_name_the_key(small: FakeGrab, mano: MANOModel, change, key) -> None:  # type: ignore[no-untyped-def]
    path = small.sequences[MUG].path
    _edit(path, change)
    with pytest.raises(GrabFormatError) as exc:
        load_grab_sequence(path, small.root, mano)
    assert key in _one_line(exc)


def test_error_mano_missing(small: FakeGrab, tmp_path: Path) -> None:
    (tmp_path / "no_mano").mkdir()
    with pytest.raises(MissingAssetError) as exc:
        prepare_grab(small.root, tmp_path / "no_mano", None, tmp_path / "out", progress=False)
    assert "MANO_RIGHT.pkl" in _one_line(exc)


def test_error_bad_arguments(small: FakeGrab, mano_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(GrabConfigError, match="fps=0"):
        prepare_grab(small.root, mano_dir, None, tmp_path / "out", fps=0)
    with pytest.raises(GrabConfigError, match="unknown split 'actions'"):
        prepare_grab(small.root, mano_dir, None, tmp_path / "out", splits=("actions",))
    with pytest.raises(MissingAssetError, match="annotations"):
        prepare_grab(small.root, mano_dir, tmp_path / "none", tmp_path / "out")
    with pytest.raises(GrabConfigError, match="use_pca"):
        load_grab_sequence(
            small.sequences[MUG].path, small.root, MANOModel.from_dir(mano_dir, use_pca=True)
        )
    assert issubclass(GrabFormatError, HoisynthError) and issubclass(GrabConfigError, HoisynthError)


def test_load_attaches_texts_from_annotation_folder(
    small: FakeGrab, mano: MANOModel, ann: GrabAnnotations, ann_dir: Path
) -> None:
    seq = load_grab_sequence(small.sequences[MUG].path, small.root, mano, ann_dir)
    assert seq.metadata["annotation_id"] == "000075"
    assert seq.texts["simple"] == ann.by_id("000075").simple == ["the person drinks from the mug."]
    assert seq.texts["grasp"] == ann.by_id("000075").grasp
