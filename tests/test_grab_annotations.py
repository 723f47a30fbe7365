"""DiffH2O's GRAB text annotations, read from the real (third-party, never copied) files."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from annotation_fixture import GRAB_FIXTURE_ANNOTATIONS, FakeAnnotation, write_fake_annotations
from hoisynth.data.grab_annotations import (
    ENV_VAR,
    LEVELS,
    SPLIT_FILES,
    UNSEEN_TEST_OBJECTS,
    GrabAnnotations,
    object_display_name,
    parse_sequence_name,
)
from hoisynth.errors import AnnotationError, HoisynthError, MissingAssetError
from real_annotations import REAL, real_annotation_dir

# Reader tests run on a small folder in the same format that the tests write; the checks of
# DiffH2O's real files (third-party, CC BY-NC, never copied here) are the named set
# ``real_annotations``, run when $HOISYNTH_GRAB_ANNOTATIONS names their folder (see conftest.py).
FAKE = [
    *GRAB_FIXTURE_ANNOTATIONS,
    FakeAnnotation("000000", "s1_camera_offhand_1", "The person uses their left hand to pass it."),
    FakeAnnotation(
        "000012", "s9_wineglass_toast_1_Retake", "The person toasts with the left hand."
    ),
    FakeAnnotation("000500", "s2_cylindermedium_lift", "The person lifts the medium cylinder."),
]


@pytest.fixture(scope="module", params=["fake", pytest.param("real", marks=REAL)])
def folder(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    if request.param == "real":
        return real_annotation_dir()
    return write_fake_annotations(tmp_path_factory.mktemp("ann"), FAKE)


@pytest.fixture(scope="module")
def ann(folder: Path) -> GrabAnnotations:
    return GrabAnnotations.load(folder)


@pytest.fixture(scope="module")
def real_folder() -> Path:
    return real_annotation_dir()


@pytest.fixture(scope="module")
def real(real_folder: Path) -> GrabAnnotations:
    return GrabAnnotations.load(real_folder)


def swap_sides(text: str) -> str:
    # DiffH2O mirrored the texts by swapping the substrings (so "upright" -> "upleft").
    return re.sub("left|right", lambda m: "right" if m.group(0) == "left" else "left", text)


@REAL
def test_counts(real: GrabAnnotations, real_folder: Path) -> None:
    with (real_folder / "grab_annotations.csv").open(newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    # The README says 1,332 rows: the file has 1,333 (its last line has no newline).
    assert len(rows) == 1333
    assert len(real.csv_texts) == 1333
    assert len(real) == 2670
    plain = [r for r in real if not r.mirrored]
    assert len(plain) == 1335
    assert sum(r.mirrored for r in real) == 1335
    sizes = {key: len(real.split(*key)) for key in SPLIT_FILES}
    assert sizes == {
        ("objects", "train"): 2252,
        ("objects", "test"): 418,
        ("subjects", "train"): 2380,
        ("subjects", "test"): 290,
    }
    names = {r.sequence_name for r in plain}
    assert set(real.csv_texts) <= names
    assert names - set(real.csv_texts) == {"s8_doorknob_use_1", "s10_doorknob_use_1"}
    numbers = {int(r.id) for r in plain}
    assert set(range(1339)) - numbers == {1292, 1299, 1302, 1323}
    orphans = {"001292", "001299", "001302", "001323"}
    assert set(real.orphan_text_ids) == orphans | {"M" + i for i in orphans}


@pytest.mark.parametrize("name", ["objects", "subjects"])
def test_splits_disjoint_and_complete(ann: GrabAnnotations, name: str) -> None:
    train, test = set(ann.split(name, "train")), set(ann.split(name, "test"))
    assert not train & test
    assert train | test == set(ann.ids)
    for ident in train:  # a sequence and its mirrored copy stay in the same part
        partner = ident[1:] if ident.startswith("M") else "M" + ident
        assert partner in train


@REAL
def test_unseen_object_and_subject_splits(real: GrabAnnotations) -> None:
    test_objects = {real.by_id(i).object for i in real.split("objects", "test")}
    train_objects = {real.by_id(i).object for i in real.split("objects", "train")}
    expected = {
        "apple",
        "mug",
        "train",
        "elephant",
        "alarmclock",
        "pyramidsmall",
        "cylindermedium",
        "toruslarge",
    }
    assert test_objects == expected == UNSEEN_TEST_OBJECTS
    assert not train_objects & test_objects
    assert len(train_objects) == 43
    assert {real.by_id(i).subject for i in real.split("subjects", "test")} == {10}
    assert {real.by_id(i).subject for i in real.split("subjects", "train")} == set(range(1, 10))


def test_mirrored_ids_map_to_the_same_sequence(ann: GrabAnnotations) -> None:
    mirrored = [r for r in ann if r.mirrored]
    for record in mirrored:
        original = ann.by_id(record.id[1:])
        assert not original.mirrored
        assert record.sequence_name == original.sequence_name
        assert record.file_name == original.file_name + "_m"
        assert ann.by_sequence(record.file_name) is record
        assert ann.by_sequence(record.sequence_name, mirrored=True) is record
        assert ann.by_sequence(record.sequence_name) is original
        assert record.simple == original.simple and record.grasp == original.grasp
        assert record.detailed == [swap_sides(t) for t in original.detailed]
        assert record.csv_text is None
    assert ann.by_sequence("s1_camera_offhand_1").id == "000000"
    assert ann.by_id("M000000").description.startswith("The person uses their right hand")


@REAL
def test_every_id_has_three_levels(real: GrabAnnotations) -> None:
    for record in real:
        for level in LEVELS:
            texts = record.texts(level)
            assert texts, (record.id, level)
            assert all(re.search("[a-z]", t) and not t.endswith(" .") for t in texts)
        assert len(record.simple) == 1 and len(record.grasp) == 1
    # Templated caption + human description, except the doorknob sequences the csv lacks.
    assert sum(len(r.detailed) for r in real) == 2 * 2670 - 4
    missing = real.missing_texts()
    assert set(missing) == {"000741", "M000741", "000987", "M000987"}
    assert all(levels == ["description"] for levels in missing.values())
    assert {real.by_id(i).file_name for i in ("000741", "000987")} == {
        "s10_doorknob_use_1",
        "s8_doorknob_use_1",
    }


@REAL
def test_text_formats(real: GrabAnnotations, real_folder: Path) -> None:
    simple = re.compile(r"^the person [a-z]+s (?:[a-z]+ )*the [a-z ]+\.$")
    grasp = re.compile(r"^the (?:person|human|man|woman|individual) (?:takes|grabs|grips|grasps) ")
    for record in real:
        assert simple.match(record.simple[0]), record.simple
        assert grasp.match(record.grasp[0]), record.grasp
        if record.description is not None:
            assert record.detailed[-1] == record.description
    described = [r.description for r in real if r.description is not None]
    starts = sum(d.startswith("The person ") for d in described)
    assert 0.99 * len(described) < starts < len(described)  # a few typos ("he person")
    # Size variants read "the medium cylinder" in DiffH2O's own captions.
    for record in real:
        if re.fullmatch(r"(cube|cylinder|pyramid|sphere|torus)(small|medium|large)", record.object):
            assert f"the {object_display_name(record.object)}." in record.grasp[0]
    # The csv texts agree with an independent read of the file (modulo spacing).
    with (real_folder / "grab_annotations.csv").open(newline="", encoding="utf-8") as handle:
        raw = dict(csv.reader(handle))
    for name, text in raw.items():
        assert real.by_sequence(name).csv_text == " ".join(
            re.sub(r"\s+([.,;])", r"\1", text).split()
        )
    norm = lambda s: re.sub("[^a-z]+", " ", s.lower()).strip()  # noqa: E731
    revised = [r for r in real if r.csv_text and norm(r.csv_text) != norm(r.description or "")]
    assert len(revised) == 22


def test_parse_sequence_name() -> None:
    lift = parse_sequence_name("s1_stapler_pick_all")
    assert (lift.subject, lift.object, lift.action, lift.take) == (1, "stapler", "pick_all", None)
    assert lift.grab_action == "lift" and lift.grab_stem == "s1/stapler_lift"
    retake = parse_sequence_name("s9_wineglass_toast_1_Retake_m")
    assert retake.retake and retake.mirrored and retake.take == 1
    assert retake.name == "s9_wineglass_toast_1_Retake"
    fun = parse_sequence_name("s1_doorknob_use_fun_1")
    assert (fun.action, fun.take) == ("use_fun", 1)
    assert parse_sequence_name("s6_piggybank_pick_all_Retake").grab_stem == (
        "s6/piggybank_lift_Retake"
    )
    for bad in ("stapler_pick_all", "s1_Stapler_lift", "s1_", ""):
        with pytest.raises(AnnotationError):
            parse_sequence_name(bad)


def test_every_file_name_round_trips(ann: GrabAnnotations) -> None:
    for record in ann:
        parsed = parse_sequence_name(record.file_name)
        assert parsed.name == record.sequence_name
        assert parsed.mirrored == record.mirrored == record.id.startswith("M")
        assert (parsed.subject, parsed.object, parsed.action, parsed.take) == (
            record.subject,
            record.object,
            record.action,
            record.take,
        )


def test_display_names() -> None:
    assert object_display_name("cylindermedium") == "medium cylinder"
    assert object_display_name("pyramidsmall") == "small pyramid"
    assert object_display_name("alarmclock") == "alarm clock"
    assert object_display_name("mug") == "mug"


def test_lookup_errors(ann: GrabAnnotations) -> None:
    with pytest.raises(AnnotationError, match="unknown annotation id"):
        ann.by_id("999999")
    with pytest.raises(AnnotationError, match="unknown sequence"):
        ann.by_sequence("s1_mug_juggle_1")
    with pytest.raises(AnnotationError, match="unknown split"):
        ann.split("actions", "train")
    with pytest.raises(AnnotationError, match="unknown text level"):
        ann.by_id("000000").texts("medium")


def _linked_copy(folder: Path, target: Path, skip: str = "") -> Path:
    """Symlink the real files into ``target`` (nothing is copied), leaving out ``skip``."""
    target.mkdir()
    for path in folder.iterdir():
        if path.name != skip:
            (target / path.name).symlink_to(path)
    return target


def test_missing_folder_and_files(tmp_path: Path, folder: Path) -> None:
    with pytest.raises(MissingAssetError, match="does not exist"):
        GrabAnnotations.load(tmp_path / "nowhere")
    for name in ("grab_annotations.csv", "text_annotations.zip", "test_objects_unseen.txt"):
        partial = _linked_copy(folder, tmp_path / f"without_{name}", skip=name)
        with pytest.raises(MissingAssetError) as info:
            GrabAnnotations.load(partial)
        message = str(info.value)
        assert name in message and "\n" not in message


def test_environment_variable(
    monkeypatch: pytest.MonkeyPatch, folder: Path, ann: GrabAnnotations
) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    with pytest.raises(MissingAssetError, match=ENV_VAR):
        GrabAnnotations.load()
    monkeypatch.setenv(ENV_VAR, str(folder))
    assert len(GrabAnnotations.load()) == len(ann) > 0


def test_malformed_files(tmp_path: Path, folder: Path) -> None:
    broken = _linked_copy(folder, tmp_path / "badcsv", skip="grab_annotations.csv")
    (broken / "grab_annotations.csv").write_text('s1_mug_pass_1,"text",extra\n', encoding="utf-8")
    with pytest.raises(AnnotationError, match="row 1"):
        GrabAnnotations.load(broken)
    broken = _linked_copy(folder, tmp_path / "badzip", skip="text_annotations.zip")
    (broken / "text_annotations.zip").write_bytes(b"not a zip")
    with pytest.raises(HoisynthError, match="zip"):
        GrabAnnotations.load(broken)
    broken = _linked_copy(folder, tmp_path / "badsplit", skip="test_subjects_unseen.txt")
    (broken / "test_subjects_unseen.txt").write_text("000000\n777777\n", encoding="utf-8")
    with pytest.raises(AnnotationError, match="777777"):
        GrabAnnotations.load(broken)
