"""hoisynth.sim: convex parts, human finger contacts, and the physics columns of hoisynth eval."""

from __future__ import annotations

import json

import numpy as np
import trimesh
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.data.builtin_meshes import load_builtin_mesh
from hoisynth.sim.controls import offset_hands
from hoisynth.sim.decompose import collision_parts
from hoisynth.sim.motion import human_motion, load_sequence


def _lift_place(tiny_dataset):
    index = json.loads((tiny_dataset / "index.json").read_text())
    for r in index["sequences"]:
        if r["action"] == "lift_place" and r["active_hands"] != "both":
            return load_sequence(tiny_dataset / r["file"]), r
    raise AssertionError("tiny dataset has no one-hand lift_place sequence")


def test_shipped_convex_parts_leave_the_mug_handle_hole_open():
    mesh = load_builtin_mesh("mug_medium")
    parts = collision_parts("mug_medium", mesh.vertices, mesh.faces)
    assert parts is not None and len(parts) > 4
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    # points inside the convex hull but clearly outside the mug (cavity, handle hole, ...)
    rng = np.random.default_rng(0)
    lo, hi = tm.bounds
    pts = rng.uniform(lo, hi, (3000, 3))
    pts = pts[tm.convex_hull.contains(pts) & ~tm.contains(pts)]
    _, gap, _ = trimesh.proximity.closest_point(tm, pts)
    outside = pts[gap > 0.004]
    assert len(outside) > 100
    in_part = np.zeros(len(outside), bool)
    for p in parts:
        in_part |= trimesh.Trimesh(p).convex_hull.contains(outside)
    assert in_part.mean() < 0.1  # the hull fills all of them; the parts leave them empty
    # a mesh that is not the shipped one (moved by 1 mm) falls back to the hull
    assert collision_parts("mug_medium", mesh.vertices + 0.001, mesh.faces) is None
    assert collision_parts("user_mesh", mesh.vertices, mesh.faces) is None


def test_finger_contacts_see_the_grasp_and_not_a_moved_hand(tiny_dataset):
    seq, rec = _lift_place(tiny_dataset)
    side = rec["active_hands"]
    t = int(seq.labels["hold_frames"][side][0]) + 5
    near = human_motion(seq).contacts[side]
    # the synthetic grasp puts its contact fingers' pads on the surface (< 5 mm)
    assert (np.abs(near.distance[t]) < 0.005).sum() >= 2
    far = human_motion(offset_hands(seq, (0.0, 0.0, 0.10)), sides=[side]).contacts[side]
    assert far.distance[t].min() > 0.05


def test_eval_physics_columns(tiny_dataset, tmp_path):
    """GT grasp of the lift_place item holds (SR 1); the same motion 10 cm up never does."""
    seq, _rec = _lift_place(tiny_dataset)
    start = int(seq.labels["grasp_frame"]) - 8
    short = seq.slice(start, start + 40)
    ref_dir, gen_dir = tmp_path / "ref", tmp_path / "gen"
    ref_dir.mkdir()
    gen_dir.mkdir()
    short.save(ref_dir / "item.npz")
    offset_hands(short, (0.0, 0.0, 0.10)).save(gen_dir / "item.npz")
    out = tmp_path / "report.md"
    args = ["eval", "--generated", str(gen_dir), "--reference", str(ref_dir), "-o", str(out),
            "--physics", "allegro", "--physics-trials", "1"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "SR Allegro" in out.read_text()
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert rows["reference"]["sr_allegro"]["mean"] == 1.0
    assert rows["generated"]["sr_allegro"]["mean"] == 0.0
    assert rows["generated"]["ht_share_allegro"]["mean"] < 0.1
    bad = CliRunner().invoke(app, [*args[:-4], "--physics", "nao"])
    assert bad.exit_code == 2 and "unknown robot 'nao' in --physics" in bad.output


def test_benchmark_report_prints_the_physics_table(tmp_path):
    from hoisynth.eval.benchmark import save_benchmark
    from hoisynth.eval.report import EvalReport, summarize

    rows = {
        "ground truth": {"ar": summarize([0.9]), "sr_allegro": summarize([1.0, 0.0])},
        "model": {"ar": summarize([0.5]), "sr_allegro": summarize([0.0, 0.0])},
    }
    meta = dict(items=2, split="test", repetitions=1, samples_per_item=1, reference_items=2,
                reference_split="train", frame_stride=1, pitch_m=0.005, protocols=["hoisynth"],
                per_action_ar={"ground truth": {"drink": 1.0}, "model": {"drink": 0.0}},
                physics={"robots": ["allegro"], "trials": 1})  # fmt: skip
    report = EvalReport(rows=rows, per_sequence={}, metadata=meta)
    text = save_benchmark(report, tmp_path / "bench.md")[0].read_text()
    physics = text[text.index("Physics (") :]
    assert (
        "SR Allegro" in physics
        and "| ground truth | 0.5" in physics
        and "| model | 0 ± 0 |" in physics
    )
