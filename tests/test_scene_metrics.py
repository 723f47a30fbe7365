"""Scene metrics and collision-free carry paths on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.scene import GoalRegion, Scene, SceneBox, sample_scene
from hoisynth.scene.metrics import goal_reaching, penetration, sequence_scene_metrics, summarize
from hoisynth.scene.paths import choose_goal_point, object_clearance, plan_carry

TABLE = SceneBox("table", (0, 0.2, -0.02), (0.6, 0.6, 0.02), name="table")


def _scene() -> Scene:
    box = SceneBox("box", (0.0, 0.0, 0.05), (0.05, 0.05, 0.05), name="box_0")
    goal = GoalRegion(
        "right_of_box_0", "to the right of the box", (0.3, 0.0, 0.0), (0.02, 0.02, 0.004)
    )
    return Scene([TABLE, box], [goal])


def test_penetration_depths_and_collision_rate():
    scene = _scene()
    far = [0.4, 0.4, 0.2]
    frames = np.array(
        [
            [far, far],  # clear
            [[0.0, 0.0, 0.099], far],  # 1 mm into the box top
            [[0.0, 0.0, 0.095], far],  # 5 mm
            [[0.4, 0.3, -0.01], far],  # 1 cm into the table
        ]
    )
    pen = penetration(frames, scene, threshold=0.002)
    assert pen.max_depth_mm == pytest.approx(10.0)
    assert pen.mean_depth_mm == pytest.approx((0 + 1 + 5 + 10) / 4)
    assert pen.collision_frames == pytest.approx(0.5)
    assert pen.collision
    assert not penetration(frames[:2], scene).collision  # 1 mm is under the 2 mm threshold


def test_goal_reaching_success_distance_and_fde():
    goal = _scene().goal("right_of_box_0")
    ok = goal_reaching(np.array([0.31, 0.01, 0.0]), goal, reference=np.array([0.31, 0.05, 0.0]))
    assert ok.goal_success and ok.goal_distance_m == 0.0 and ok.fde_m == pytest.approx(0.04)
    miss = goal_reaching(np.array([0.35, 0.0, 0.0]), goal)
    assert not miss.goal_success and miss.goal_distance_m == pytest.approx(0.03)


def _cube_sequence(z: np.ndarray) -> HOISequence:
    h = 0.02
    verts = np.array([[x, y, zz] for x in (-h, h) for y in (-h, h) for zz in (0.0, 2 * h)])
    faces = np.array([[0, 1, 2]])
    t = len(z)
    return HOISequence(
        fps=10.0,
        object_name="cube",
        object_transl=np.stack([np.full(t, 0.3), np.zeros(t), z], 1),
        object_orient=np.zeros((t, 3)),
        hands={"right": HandTrack.absent(t)},
        object_vertices=verts,
        object_faces=faces,
    )


def test_sequence_metrics_on_an_object_sinking_into_the_table():
    seq = _cube_sequence(np.array([0.1, 0.05, 0.0, -0.005]))
    m = sequence_scene_metrics(seq, _scene(), goal="right_of_box_0")
    assert m["object_scene_max_depth_mm"] == pytest.approx(5.0, abs=1e-4)
    assert m["object_scene_collision"] and m["object_scene_collision_frames"] == pytest.approx(0.25)
    assert not m["goal_success"] and m["goal_distance_m"] == pytest.approx(0.001, abs=1e-6)
    clean = sequence_scene_metrics(
        _cube_sequence(np.array([0.1, 0.0])), _scene(), goal="right_of_box_0"
    )
    assert clean["goal_success"] and not clean["object_scene_collision"]
    s = summarize([m, clean])
    assert s["object_scene_collision_rate"] == 0.5 and s["goal_success_rate"] == 0.5
    assert s["object_scene_worst_depth_mm"] == pytest.approx(5.0, abs=1e-4)


def _cube(h: float = 0.02) -> np.ndarray:
    g = np.linspace(-h, h, 5)
    return np.array([[x, y, z + h] for x in g for y in g for z in g])


def test_carry_path_clears_an_obstacle_between_start_and_goal():
    wall = SceneBox("box", (0.0, 0.2, 0.1), (0.2, 0.05, 0.1), name="box_0")  # 20 cm tall
    scene = Scene([TABLE, wall])
    start, goal = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.4, 0.0])
    plan = plan_carry(start, goal, _cube(), scene, np.random.default_rng(0), margin=0.02)
    assert plan is not None and plan.height >= 0.2 + 0.02  # over the obstacle's top
    # Re-sample the waypoint polyline densely: clear by the margin away from the ends.
    way = plan.waypoints
    path = np.concatenate(
        [
            a + (b - a) * np.linspace(0, 1, 200)[:, None]
            for a, b in zip(way[:-1], way[1:], strict=True)
        ]
    )
    clear = object_clearance(_cube(), path, scene)
    d_end = np.minimum(np.linalg.norm(path - start, axis=1), np.linalg.norm(path - goal, axis=1))
    assert np.all(clear[d_end >= 0.02] >= 0.02 - 1e-3) and clear.min() >= -5e-4


def test_carry_path_is_refused_when_the_goal_is_covered():
    roof = SceneBox("shelf", (0.0, 0.4, 0.06), (0.2, 0.2, 0.01), name="roof")  # 5 cm above the goal
    scene = Scene([TABLE, roof])
    assert (
        plan_carry(np.zeros(3), np.array([0.0, 0.4, 0.0]), _cube(), scene, np.random.default_rng(0))
        is None
    )


def test_goal_points_of_sampled_scenes_hold_the_object_clear():
    rng = np.random.default_rng(0)
    cube = _cube(0.03)
    found = 0
    for seed in range(6):
        scene = sample_scene(seed)
        for goal in scene.goals:
            p = choose_goal_point(goal, cube, scene, rng)
            if p is None:
                continue
            found += 1
            assert goal.contains(p)
            assert scene.sdf(cube + p, exclude=(goal.support,)).min() >= 0.01
            assert scene.sdf(cube + p).min() >= -5e-4  # standing on the support, not in it
    assert found >= 6


def test_dataset_report_recomputes_scene_metrics_from_the_files(tmp_path):
    from hoisynth.data.index import DatasetIndex, IndexRecord
    from hoisynth.scene.metrics import dataset_scene_report

    scene = _scene()
    clean = _cube_sequence(np.array([0.1, 0.0]))  # ends in the goal
    clean.metadata = {"scene": scene.to_dict()}
    clean.labels = {"action": "move", "scene_goal": "right_of_box_0"}
    hit = _cube_sequence(np.array([0.1, 0.05]))
    hit.object_transl[:, 0] = 0.0  # inside the box: its lower corners 3 cm from the box sides
    hit.metadata = {"scene": scene.to_dict()}
    records = []
    for i, seq in enumerate([clean, hit]):
        seq.save(tmp_path / "train" / f"{i:06d}.npz")
        records.append(
            IndexRecord(f"train/{i:06d}.npz", "train", "cube", "move", None, seq.num_frames)
        )
    DatasetIndex(records, source="synthetic").write(tmp_path)
    rep = dataset_scene_report(tmp_path, progress=False)
    assert rep["sequences"] == 2 and rep["goal_success_rate"] == 1.0
    assert (
        rep["object_scene_collision_rate"] == 0.5 and rep["object_obstacle_collision_rate"] == 0.5
    )
    assert rep["object_scene_worst_depth_mm"] == pytest.approx(30.0, abs=1e-3)


def test_the_move_aware_reading_counts_top1_and_forward_over_the_known_labels():
    from hoisynth.eval.motion_text import MotionTextFeatures
    from hoisynth.scene.evaluate import evaluator_accuracy

    classes = ["lift_place", "move", "pour"]

    class Evaluator:  # the outputs of a motion-text evaluator for the motions it is given
        def __init__(self):
            self.classes = classes

        def embed(self, seqs):
            logits = np.eye(3, dtype=np.float32)[[classes.index(s[0]) for s in seqs]]
            forward = np.array([s[1] for s in seqs], np.float32)
            n = len(seqs)
            return MotionTextFeatures(np.zeros((n, 2)), np.zeros((n, 2)), logits, forward)

        def class_indices(self, actions):
            return np.array([classes.index(a) for a in actions])

    # a motion is (the class it reads as, its forward probability)
    rows = {
        "ground truth": [("move", 0.9), ("lift_place", 0.9), ("move", 0.2), ("pour", 1.0)],
        "model": [("move", 0.9), ("move", 0.9), ("lift_place", 0.9), ("move", 1.0)],
    }
    actions = ["move", "move", "move", "handover"]  # the last is no class of it: left out
    got = evaluator_accuracy(rows, actions, Evaluator())
    assert got["ground truth"] == (pytest.approx(2 / 3), pytest.approx(1 / 3))
    assert got["model"] == (pytest.approx(2 / 3), pytest.approx(2 / 3))
    nan = evaluator_accuracy({"m": [("move", 1.0)]}, ["handover"], Evaluator())["m"]
    assert all(v != v for v in nan)
