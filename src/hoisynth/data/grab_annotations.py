"""DiffH2O's public text annotations and splits for GRAB, read in place.

The files come from the DiffH2O release (folder ``dataset/`` of its code, CC BY-NC 4.0): they are
read from the user's copy and never copied into this project. The folder holds

- ``grab_annotations.csv``: ``s<subject>_<object>_<action>[_<n>],"text"``, one human-written
  detailed description per GRAB sequence (no header);
- ``file_names.txt``: ``id,sequence`` lines; an id with a leading ``M`` is the left/right mirrored
  copy of the same sequence, whose name carries an extra ``_m``;
- ``text_annotations.zip``: ``texts_simple/``, ``texts_detailed/``, ``texts_grasp/`` with one
  ``<id>.txt`` per id, HumanML3D style: ``caption#pos-tagged tokens#start#end`` per line;
- ``{train,test}_{objects,subjects}_unseen.txt``: one id per line.

Quirks found by reading the files (the tests pin them):

- Action names are DiffH2O's, not GRAB's: ``pick_all`` is GRAB's ``lift`` (it has no take number).
  GRAB's ``pass`` means handing the object to *someone else*; passing it from hand to hand is
  ``offhand``. Some names carry ``_Retake``; ``use_fun_1`` is the action ``use_fun``.
- The csv has 1,333 rows (its last line has no newline, so ``wc -l`` says 1,332). It lacks two
  sequences of ``file_names.txt`` (``s8_doorknob_use_1``, ``s10_doorknob_use_1``), whose
  detailed files hold only the templated caption.
- ``file_names.txt`` has 1,335 sequences, ids ``000000``-``001338`` with four numbers unused
  (1292, 1299, 1302, 1323); the zip still has texts for those eight ids (plain and ``M``), which
  belong to no sequence and are kept apart in :attr:`GrabAnnotations.orphan_text_ids`.
- A detailed file holds a templated caption first (``"the human offhands the camera."``, with POS
  tokens), then the human description (empty token field). Some files end with a stray ``"."``
  line, and some captions end in ``" ."``; both are cleaned here.
- Mirrored texts swap ``left`` and ``right`` as plain substrings, so "upright" becomes "upleft"
  in two descriptions. Simple and grasp texts are identical for both copies.
- Simple texts are ``"the person <verb>s the <object>."`` from the action label; grasp texts are
  ``"the <person|human|man|woman|individual> <takes|grabs|grips|grasps> the <object>."`` and
  name no hand. Size-variant objects read ``"the small cube"``; other compound names are joined
  (``"the wineglass"``), while the csv writes them apart (``"wine glass"``).
- In the zip, 9 descriptions of the toy-hand object (``hand``) read "their right toy hand to
  pick up a hand", an edit of the wrong "hand" (the csv has it right); two descriptions list
  hands as "alternating hands: right, both, right".
- The csv holds a revised version of the descriptions: 22 differ from the zip's in more than
  spacing and punctuation (the toy-hand fix, hands named where the zip names none, a few
  rewrites), so both are kept (:attr:`SequenceTexts.csv_text`).
- The unseen-object test split holds every sequence of apple, mug, train, elephant, alarmclock,
  pyramidsmall, cylindermedium and toruslarge; the unseen-subject test split is subject 10.
"""

from __future__ import annotations

import csv
import os
import re
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from hoisynth.errors import AnnotationError, MissingAssetError

#: Environment variable naming the annotation folder when no path is given.
ENV_VAR = "HOISYNTH_GRAB_ANNOTATIONS"

#: Text levels of ``text_annotations.zip``.
LEVELS: tuple[str, ...] = ("simple", "detailed", "grasp")

#: The objects of DiffH2O's unseen-object test split, spelled as in the sequence names.
UNSEEN_TEST_OBJECTS: frozenset[str] = frozenset(
    {
        "apple",
        "mug",
        "train",
        "elephant",
        "alarmclock",
        "pyramidsmall",
        "cylindermedium",
        "toruslarge",
    }
)

#: DiffH2O action names that differ from GRAB's file names.
GRAB_ACTION_NAMES: dict[str, str] = {"pick_all": "lift"}

CSV_FILE = "grab_annotations.csv"
FILE_NAMES_FILE = "file_names.txt"
ZIP_FILE = "text_annotations.zip"
SPLIT_FILES: dict[tuple[str, str], str] = {
    ("objects", "train"): "train_objects_unseen.txt",
    ("objects", "test"): "test_objects_unseen.txt",
    ("subjects", "train"): "train_subjects_unseen.txt",
    ("subjects", "test"): "test_subjects_unseen.txt",
}

_SIZES = ("small", "medium", "large")
_SHAPES = ("cube", "cylinder", "pyramid", "sphere", "torus")
#: How the csv's human descriptions name GRAB objects whose id is a compound word.
_DISPLAY_NAMES: dict[str, str] = {
    "alarmclock": "alarm clock",
    "fryingpan": "frying pan",
    "gamecontroller": "game controller",
    "hand": "toy hand",
    "lightbulb": "light bulb",
    "piggybank": "piggy bank",
    "stanfordbunny": "stanford bunny",
    "waterbottle": "water bottle",
    "wineglass": "wine glass",
}

_NAME_RE = re.compile(
    r"^s(?P<subject>\d+)_(?P<object>[a-z0-9]+)_(?P<action>[a-z]+(?:_[a-z]+)*?)"
    r"(?:_(?P<take>\d+))?(?P<retake>_Retake)?(?P<mirrored>_m)?$"
)
_ID_RE = re.compile(r"^M?\d+$")
_TEXT_NAME_RE = re.compile(r"^texts_(simple|detailed|grasp)/(M?\d+)\.txt$")


@dataclass(frozen=True)
class SequenceName:
    """A parsed DiffH2O sequence name such as ``s1_camera_takepicture_3_Retake``.

    ``action`` is DiffH2O's name (``pick_all``); :attr:`grab_action` is GRAB's (``lift``).
    """

    subject: int
    object: str
    action: str
    take: int | None
    retake: bool
    mirrored: bool

    @property
    def name(self) -> str:
        """The name without the mirror suffix, as in ``grab_annotations.csv``."""
        parts = [f"s{self.subject}", self.object, self.action]
        if self.take is not None:
            parts.append(str(self.take))
        if self.retake:
            parts.append("Retake")
        return "_".join(parts)

    @property
    def grab_action(self) -> str:
        return GRAB_ACTION_NAMES.get(self.action, self.action)

    @property
    def grab_stem(self) -> str:
        """``s<subject>/<object>_<grab action>[_<n>][_Retake]``, GRAB's file layout."""
        stem = f"{self.object}_{self.grab_action}"
        if self.take is not None:
            stem += f"_{self.take}"
        if self.retake:
            stem += "_Retake"
        return f"s{self.subject}/{stem}"


def parse_sequence_name(name: str) -> SequenceName:
    """Parse ``s<subject>_<object>_<action>[_<n>][_Retake][_m]`` (a trailing ``_m`` = mirrored)."""
    match = _NAME_RE.match(name.strip())
    if match is None:
        raise AnnotationError(
            f"sequence name {name!r} is not s<subject>_<object>_<action>[_<n>]; "
            "use a name from file_names.txt such as s1_stapler_pick_all"
        )
    take = match.group("take")
    return SequenceName(
        subject=int(match.group("subject")),
        object=match.group("object"),
        action=match.group("action"),
        take=int(take) if take is not None else None,
        retake=match.group("retake") is not None,
        mirrored=match.group("mirrored") is not None,
    )


def object_display_name(grab_object: str) -> str:
    """How people name a GRAB object: ``cylindermedium`` -> ``medium cylinder``."""
    for shape in _SHAPES:
        for size in _SIZES:
            if grab_object == shape + size:
                return f"{size} {shape}"
    return _DISPLAY_NAMES.get(grab_object, grab_object)


@dataclass(frozen=True)
class SequenceTexts:
    """The texts of one id (a GRAB sequence or its mirrored copy).

    ``simple``, ``detailed`` and ``grasp`` are the captions of the zip's three levels in file
    order (``detailed`` starts with the templated caption, then the human description).
    ``description`` is the human-written detailed caption (None where there is none) and
    ``csv_text`` the csv's revised description (None for mirrored copies, whose hands the csv
    does not swap, and for sequences the csv lacks).
    """

    id: str
    sequence_name: str
    subject: int
    object: str
    action: str
    take: int | None
    retake: bool
    mirrored: bool
    simple: list[str]
    detailed: list[str]
    grasp: list[str]
    description: str | None
    csv_text: str | None

    @property
    def file_name(self) -> str:
        """The name as in ``file_names.txt`` (``_m`` appended for mirrored copies)."""
        return self.sequence_name + ("_m" if self.mirrored else "")

    @property
    def grab_action(self) -> str:
        return GRAB_ACTION_NAMES.get(self.action, self.action)

    def texts(self, level: str) -> list[str]:
        """Captions of one level (``"simple"``, ``"detailed"`` or ``"grasp"``)."""
        if level not in LEVELS:
            raise AnnotationError(f"unknown text level {level!r}; use one of {', '.join(LEVELS)}")
        return list(getattr(self, level))


def resolve_annotation_dir(directory: str | os.PathLike[str] | None = None) -> Path:
    """The annotation folder: ``directory`` if given, else ``$HOISYNTH_GRAB_ANNOTATIONS``."""
    if directory is None:
        env = os.environ.get(ENV_VAR)
        if not env:
            raise MissingAssetError(
                "no GRAB annotation folder given; pass the path of DiffH2O's dataset/ folder "
                f"or set {ENV_VAR}"
            )
        directory = env
    path = Path(directory).expanduser()
    if not path.is_dir():
        raise MissingAssetError(
            f"GRAB annotation folder {str(path)!r} does not exist; give the folder holding "
            f"{CSV_FILE}, {FILE_NAMES_FILE} and {ZIP_FILE} (DiffH2O's dataset/)"
        )
    return path


def _require(path: Path) -> Path:
    if not path.is_file():
        raise MissingAssetError(
            f"{path.name} is missing from {str(path.parent)!r}; copy it from DiffH2O's dataset/ "
            "folder next to the other annotation files"
        )
    return path


def _clean_caption(text: str) -> str:
    # Fix annotation-tool artefacts: doubled spaces and "... hand ." endings.
    text = " ".join(text.split())
    text = re.sub(r"\s+([.,;])", r"\1", text)
    return re.sub(r"\.{2,}$", ".", text)


def _parse_text_file(raw: bytes, member: str) -> tuple[list[str], list[bool]]:
    """Captions of one HumanML3D-style file and, per caption, whether it had POS tokens."""
    try:
        content = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise AnnotationError(
            f"{ZIP_FILE}:{member} is not UTF-8 ({exc.reason}); re-download the zip"
        ) from exc
    captions: list[str] = []
    tagged: list[bool] = []
    for line in content.splitlines():
        fields = line.split("#")
        caption = _clean_caption(fields[0])
        if not re.search(r"[A-Za-z]", caption):
            continue  # stray "." lines
        captions.append(caption)
        tagged.append(len(fields) > 1 and fields[1].strip() != "")
    return captions, tagged


def _read_file_names(path: Path) -> dict[str, str]:
    names: dict[str, str] = {}
    with path.open(encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            line = line.strip()
            if not line:
                continue
            parts = line.split(",")
            if len(parts) != 2 or not _ID_RE.match(parts[0]):
                raise AnnotationError(
                    f"{path.name} line {number} is {line!r}, not 'id,sequence'; "
                    "re-download the file"
                )
            if parts[0] in names:
                raise AnnotationError(f"{path.name} line {number} repeats id {parts[0]}")
            names[parts[0]] = parts[1]
    return names


def read_csv_texts(path: Path) -> dict[str, str]:
    """``grab_annotations.csv`` (``name,"text"`` rows, no header) as name -> cleaned text."""
    texts: dict[str, str] = {}
    with path.open(encoding="utf-8", newline="") as handle:
        for number, row in enumerate(csv.reader(handle), start=1):
            if not row:
                continue
            if len(row) != 2:
                raise AnnotationError(
                    f"{path.name} row {number} has {len(row)} fields, not 2 (name,text); "
                    "re-download the file"
                )
            parse_sequence_name(row[0])
            texts[row[0]] = _clean_caption(row[1])
    return texts


def _read_ids(path: Path) -> list[str]:
    with path.open(encoding="utf-8") as handle:
        return [line.strip() for line in handle if line.strip()]


class GrabAnnotations:
    """All ids of DiffH2O's GRAB annotations with their texts and splits.

    Build with :meth:`load`. Iterating yields :class:`SequenceTexts` in ``file_names.txt`` order.
    """

    def __init__(
        self,
        records: dict[str, SequenceTexts],
        splits: dict[tuple[str, str], list[str]],
        csv_texts: dict[str, str],
        orphan_text_ids: tuple[str, ...],
    ) -> None:
        self._records = records
        self._splits = splits
        self.csv_texts = csv_texts
        self.orphan_text_ids = orphan_text_ids
        self._by_name = {(r.sequence_name, r.mirrored): r for r in records.values()}

    @classmethod
    def load(cls, directory: str | os.PathLike[str] | None = None) -> GrabAnnotations:
        """Read the folder (``None``: ``$HOISYNTH_GRAB_ANNOTATIONS``); the zip is not extracted."""
        root = resolve_annotation_dir(directory)
        csv_path = _require(root / CSV_FILE)
        names_path = _require(root / FILE_NAMES_FILE)
        zip_path = _require(root / ZIP_FILE)
        split_paths = {key: _require(root / name) for key, name in SPLIT_FILES.items()}

        file_names = _read_file_names(names_path)
        csv_texts = read_csv_texts(csv_path)
        levels: dict[str, dict[str, tuple[list[str], list[bool]]]] = {lv: {} for lv in LEVELS}
        try:
            with zipfile.ZipFile(zip_path) as archive:
                for member in archive.namelist():
                    match = _TEXT_NAME_RE.match(member)
                    if match is None:
                        continue  # folder entries
                    levels[match.group(1)][match.group(2)] = _parse_text_file(
                        archive.read(member), member
                    )
        except zipfile.BadZipFile as exc:
            raise AnnotationError(f"{zip_path.name} is not a readable zip; re-download it") from exc
        for level, files in levels.items():
            if not files:
                raise AnnotationError(
                    f"{zip_path.name} has no texts_{level}/ files; re-download the zip"
                )

        records: dict[str, SequenceTexts] = {}
        for ident, file_name in file_names.items():
            parsed = parse_sequence_name(file_name)
            mirrored = ident.startswith("M")
            if parsed.mirrored != mirrored:
                raise AnnotationError(
                    f"{names_path.name}: id {ident} and name {file_name} disagree on mirroring"
                )
            per_level = {lv: levels[lv].get(ident, ([], [])) for lv in LEVELS}
            detailed, tagged = per_level["detailed"]
            human = [c for c, t in zip(detailed, tagged, strict=True) if not t]
            records[ident] = SequenceTexts(
                id=ident,
                sequence_name=parsed.name,
                subject=parsed.subject,
                object=parsed.object,
                action=parsed.action,
                take=parsed.take,
                retake=parsed.retake,
                mirrored=mirrored,
                simple=per_level["simple"][0],
                detailed=detailed,
                grasp=per_level["grasp"][0],
                description=human[0] if human else None,
                csv_text=None if mirrored else csv_texts.get(parsed.name),
            )

        splits: dict[tuple[str, str], list[str]] = {}
        for key, path in split_paths.items():
            ids = _read_ids(path)
            unknown = [i for i in ids if i not in records]
            if unknown:
                raise AnnotationError(
                    f"{path.name} lists {len(unknown)} ids not in {FILE_NAMES_FILE} "
                    f"(first {unknown[0]}); use the files of one DiffH2O release"
                )
            splits[key] = ids
        text_ids = set().union(*(set(files) for files in levels.values()))
        orphans = tuple(sorted(text_ids - set(records)))
        return cls(records, splits, csv_texts, orphans)

    def __len__(self) -> int:
        return len(self._records)

    def __iter__(self) -> Iterator[SequenceTexts]:
        return iter(self._records.values())

    def __contains__(self, ident: object) -> bool:
        return ident in self._records

    @property
    def ids(self) -> list[str]:
        return list(self._records)

    def by_id(self, ident: str) -> SequenceTexts:
        """The record of an id such as ``"000001"`` or ``"M000001"``."""
        try:
            return self._records[ident]
        except KeyError:
            raise AnnotationError(
                f"unknown annotation id {ident!r}; ids are listed in {FILE_NAMES_FILE}"
            ) from None

    def by_sequence(self, name: str, mirrored: bool | None = None) -> SequenceTexts:
        """The record of a sequence name; ``name`` may end in ``_m`` or ``mirrored`` be given."""
        parsed = parse_sequence_name(name)
        if mirrored is not None and parsed.mirrored and not mirrored:
            raise AnnotationError(f"{name!r} names a mirrored copy but mirrored=False was asked")
        want = parsed.mirrored if mirrored is None else mirrored
        record = self._by_name.get((parsed.name, want))
        if record is None:
            raise AnnotationError(
                f"unknown sequence {name!r}; names are listed in {FILE_NAMES_FILE}"
            )
        return record

    def split(self, name: str = "objects", part: str = "train") -> list[str]:
        """Ids of a split: ``name`` "objects" or "subjects" (unseen), ``part`` "train"/"test"."""
        key = (name, part)
        if key not in self._splits:
            raise AnnotationError(
                f"unknown split {name!r}/{part!r}; use name 'objects' or 'subjects' and part "
                "'train' or 'test'"
            )
        return list(self._splits[key])

    def missing_texts(self) -> dict[str, list[str]]:
        """Per id, the levels without a caption; ``"description"`` where no human one exists."""
        missing: dict[str, list[str]] = {}
        for record in self:
            lacks = [lv for lv in LEVELS if not getattr(record, lv)]
            if record.description is None:
                lacks.append("description")
            if lacks:
                missing[record.id] = lacks
        return missing
