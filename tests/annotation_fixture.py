"""Small annotation folders in the format of DiffH2O's GRAB text annotations, written by the tests.

The real files (CC BY-NC, never copied into this repository) are only needed by the named
``real_annotations`` test set; every other test reads folders written here, so a user's clone
runs them without the third-party files. The format (see :mod:`hoisynth.data.grab_annotations`):

- ``grab_annotations.csv``: ``name,"text"`` rows, no header;
- ``file_names.txt``: ``id,sequence`` lines, mirrored copies as ``M<id>,<name>_m``;
- ``text_annotations.zip``: ``texts_{simple,detailed,grasp}/<id>.txt``, HumanML3D style
  (``caption#pos tokens#start#end``); a detailed file holds a POS-tagged templated caption first,
  then the human description with an empty token field;
- ``{train,test}_{objects,subjects}_unseen.txt``: one id per line.
"""

from __future__ import annotations

import csv
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

from hoisynth.data.grab_annotations import SPLIT_FILES, UNSEEN_TEST_OBJECTS, parse_sequence_name

#: The unseen-subject test split of DiffH2O holds subject 10.
TEST_SUBJECT = 10


@dataclass(frozen=True)
class FakeAnnotation:
    """One GRAB sequence of a fake annotation folder: its id, name and human description."""

    id: str
    name: str
    description: str


def _swap_sides(text: str) -> str:
    # As DiffH2O did: plain substring swap of "left" and "right".
    return re.sub("left|right", lambda m: "right" if m.group(0) == "left" else "left", text)


def _simple(name: str) -> str:
    parsed = parse_sequence_name(name)
    verb = {"drink": "drinks from", "pick_all": "picks up", "eat": "eats"}.get(
        parsed.action, parsed.action + "s"
    )
    return f"the person {verb} the {parsed.object}."


def write_fake_annotations(root: Path, sequences: list[FakeAnnotation]) -> Path:
    """Write an annotation folder for ``sequences`` (plus mirrored copies) under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    with (root / "grab_annotations.csv").open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, quoting=csv.QUOTE_NONNUMERIC)
        for seq in sequences:
            writer.writerow([seq.name, seq.description])
    lines, splits = [], {key: [] for key in SPLIT_FILES}
    with zipfile.ZipFile(root / "text_annotations.zip", "w") as archive:
        for seq in sequences:
            parsed = parse_sequence_name(seq.name)
            for ident, name, text in (
                (seq.id, seq.name, seq.description),
                ("M" + seq.id, seq.name + "_m", _swap_sides(seq.description)),
            ):
                lines.append(f"{ident},{name}")
                simple = _simple(seq.name)
                templated = f"the human {parsed.action}s the {parsed.object}."
                archive.writestr(f"texts_simple/{ident}.txt", f"{simple}#the/DET#0.0#0.0\n")
                archive.writestr(
                    f"texts_detailed/{ident}.txt",
                    f"{templated}#the/DET human/NOUN#0.0#0.0\n{text}##0.0#0.0\n",
                )
                archive.writestr(
                    f"texts_grasp/{ident}.txt",
                    f"the person grasps the {parsed.object}.#the/DET#0.0#0.0\n",
                )
                unseen_object = parsed.object in UNSEEN_TEST_OBJECTS
                splits[("objects", "test" if unseen_object else "train")].append(ident)
                unseen_subject = parsed.subject == TEST_SUBJECT
                splits[("subjects", "test" if unseen_subject else "train")].append(ident)
    (root / "file_names.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    for key, file_name in SPLIT_FILES.items():
        (root / file_name).write_text("".join(i + "\n" for i in splits[key]), encoding="utf-8")
    return root


#: Sequences of the GRAB fixture (``tests/grab_fixture.py``) with descriptions in DiffH2O's style.
GRAB_FIXTURE_ANNOTATIONS: list[FakeAnnotation] = [
    FakeAnnotation(
        "000075",
        "s1_mug_drink_1",
        "The person picks up the mug with their right hand, drinks from it and puts it down.",
    ),
    FakeAnnotation(
        "000001",
        "s1_stapler_pick_all",
        "The person lifts the stapler with their right hand and places it back on the table.",
    ),
    FakeAnnotation(
        "000746",
        "s10_apple_eat_1",
        "The person picks up the apple with the right hand and brings it to the mouth.",
    ),
]
