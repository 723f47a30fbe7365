"""Scenes: format, exact SDF, sampler, point readers (mesh, point cloud, 3DGS), FPS, features."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hoisynth.errors import HoisynthError
from hoisynth.scene import GoalRegion, Scene, SceneBox, load_scene, sample_scene
from hoisynth.scene.features import (
    WORKSPACE,
    collate_scene_inputs,
    label_embeddings,
    load_scene_input,
    prepare_scene_input,
    save_scene_input,
    voxelize,
)
from hoisynth.scene.points import (
    farthest_point_sample,
    is_gaussian_ply,
    points_from_scene,
    read_gaussian_ply,
    read_point_file,
    write_gaussian_ply,
)


def _one_box_scene() -> Scene:
    table = SceneBox("table", (0, 0, -0.02), (0.5, 0.5, 0.02), name="table")
    box = SceneBox("red box", (0.2, 0.1, 0.05), (0.05, 0.04, 0.05), name="box_0")
    goal = GoalRegion(
        "left_of_box_0", "to the left of the red box", (0.0, 0.1, 0.0), (0.02, 0.02, 0.004)
    )
    return Scene([table, box], [goal], name="one box")


# ---------------------------------------------------------------------------- SDF
def test_box_sdf_is_exact_on_closed_form_cases():
    box = SceneBox("box", (1.0, 2.0, 3.0), (0.1, 0.2, 0.3))
    pts = np.array(
        [
            [1.0, 2.0, 3.0],  # centre: -(smallest half size)
            [1.5, 2.0, 3.0],  # 0.4 beyond the +x face
            [1.0 + 0.1 + 0.3, 2.0 + 0.2 + 0.4, 3.0],  # beyond an edge: 3-4-5 triangle
            [1.0 + 0.1 + 0.1, 2.0 + 0.2 + 0.2, 3.0 + 0.3 + 0.2],  # beyond a corner
            [1.08, 2.0, 3.0],  # inside, 2 cm from the +x face
        ]
    )
    want = np.array([-0.1, 0.4, 0.5, np.sqrt(0.01 + 0.04 + 0.04), -0.02])
    np.testing.assert_allclose(box.sdf(pts), want, atol=1e-12)
    torch_d = box.sdf(torch.tensor(pts, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(torch_d, want, atol=1e-12)


def test_yawed_box_sdf_equals_the_turned_box():
    turned = SceneBox("box", (0.3, -0.1, 0.2), (0.1, 0.05, 0.2), yaw=np.pi / 2)
    swapped = SceneBox("box", (0.3, -0.1, 0.2), (0.05, 0.1, 0.2))
    pts = np.random.default_rng(0).uniform(-0.5, 0.8, (500, 3))
    np.testing.assert_allclose(turned.sdf(pts), swapped.sdf(pts), atol=1e-12)


def test_scene_sdf_is_the_distance_to_the_nearest_part():
    scene = _one_box_scene()
    # 10 cm above the table, far from the box: distance to the table top.
    assert scene.sdf(np.array([-0.3, -0.3, 0.1])) == pytest.approx(0.1)
    # Just left of the box at 2 cm above the table: 1 cm from the box, 2 cm from the table.
    assert scene.sdf(np.array([0.14, 0.1, 0.02])) == pytest.approx(0.01)
    d, idx = scene.nearest_part(np.array([[0.14, 0.1, 0.02]]))
    assert scene.parts[int(idx[0])].name == "box_0"


# ---------------------------------------------------------------------------- files
@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_scene_round_trip(tmp_path, suffix):
    scene = sample_scene(3)
    path = scene.save(tmp_path / f"scene{suffix}")
    back = load_scene(path)
    assert back.to_dict() == scene.to_dict()
    pts = np.random.default_rng(1).uniform(-0.6, 0.8, (200, 3))
    np.testing.assert_allclose(back.sdf(pts), scene.sdf(pts), atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == [f"scene{suffix}"]  # no temp file left


def test_bad_scene_files_give_one_line_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"format": "hoisynth.scene", "version": 1, "parts": [{"label": "box"}]})
    )
    with pytest.raises(HoisynthError) as err:
        load_scene(bad)
    assert "\n" not in str(err.value) and "center" in str(err.value)
    other = tmp_path / "other.json"
    other.write_text("{}")
    with pytest.raises(HoisynthError, match="not a hoisynth scene"):
        load_scene(other)
    with pytest.raises(HoisynthError, match="half_size"):
        SceneBox("box", (0, 0, 0), (0.1, 0.0, 0.1))
    with pytest.raises(HoisynthError, match="not a part"):
        Scene(
            [SceneBox("table", (0, 0, -0.02), (0.5, 0.5, 0.02))],
            [GoalRegion("g", "there", (0, 0, 0), (0.1, 0.1, 0.0), support="shelf")],
        )
    with pytest.raises(HoisynthError, match=r"\.json or \.npz"):
        _one_box_scene().save(tmp_path / "scene.txt")


# ---------------------------------------------------------------------------- sampler
def test_sampler_is_seeded_parts_only_touch_and_goals_are_free():
    assert sample_scene(7).to_dict() == sample_scene(7).to_dict()
    assert sample_scene(7).to_dict() != sample_scene(8).to_dict()
    rng = np.random.default_rng(0)
    n_goals = 0
    for seed in range(12):
        scene = sample_scene(seed)
        assert scene.part("table").top == pytest.approx(0.0)
        # No point lies strictly inside two parts: the union SDF is exact.
        lo, hi = scene.bounds()
        pts = rng.uniform(lo, hi, (20000, 3))
        inside = np.stack([p.sdf(pts) < -1e-6 for p in scene.parts])
        assert inside.sum(axis=0).max() <= 1
        for goal in scene.goals:
            n_goals += 1
            support = scene.part(goal.support)
            assert goal.center[2] == pytest.approx(support.top)
            # Above the goal's centre, 2 to 10 cm up, nothing stands.
            probe = goal.center + np.array([[0, 0, 0.02], [0, 0, 0.06], [0, 0, 0.1]])
            assert scene.sdf(probe).min() > 0.0
    assert n_goals >= 12  # most scenes have a shelf or a box with a free side


# ---------------------------------------------------------------------------- points
def test_scene_points_lie_on_visible_surfaces_with_their_labels():
    scene = sample_scene(2)
    pts = points_from_scene(scene, 5000, seed=0)
    assert 4000 <= len(pts) <= 5000
    d = scene.sdf(pts.xyz.astype(np.float64))
    assert np.abs(d).max() < 1e-6
    assert np.all(scene.sdf(pts.xyz.astype(np.float64) + 1e-3 * pts.normals) > 0)
    _, nearest = scene.nearest_part(pts.xyz.astype(np.float64) - 1e-4 * pts.normals)
    labels = np.array([scene.parts[i].label for i in nearest])
    assert np.all(labels == np.array(pts.label_names)[pts.label])


def _naive_fps(x: np.ndarray, k: int) -> list[int]:
    chosen = [0]
    for _ in range(1, k):
        d = np.min(((x[:, None] - x[chosen][None]) ** 2).sum(-1), axis=1)
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_the_definition_and_covers_better_than_random():
    x = np.random.default_rng(0).uniform(-1, 1, (800, 3)).astype(np.float32)
    idx = farthest_point_sample(x, 64)
    assert idx.tolist() == _naive_fps(x.astype(np.float64), 64)

    def coverage(sel: np.ndarray) -> float:  # largest distance of a point to the sample
        return float(np.sqrt(((x[:, None] - x[sel][None]) ** 2).sum(-1).min(1).max()))

    rand = np.random.default_rng(1).choice(len(x), 64, replace=False)
    assert coverage(idx) < coverage(rand)
    assert farthest_point_sample(x[:10], 64).tolist() == list(range(10))


def test_gaussian_splat_ply_is_read_with_numpy(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-0.3, 0.3, (50, 3))
    colors = rng.uniform(0.05, 0.95, (50, 3))
    opacity = np.where(np.arange(50) < 40, 0.9, 0.01)  # the last 10 are nearly transparent
    path = write_gaussian_ply(tmp_path / "splats.ply", xyz, colors, opacity)
    assert is_gaussian_ply(path)
    pts = read_gaussian_ply(path)
    assert len(pts) == 40
    np.testing.assert_allclose(pts.xyz, xyz[:40], atol=1e-6)
    np.testing.assert_allclose(pts.colors, colors[:40], atol=1e-5)
    np.testing.assert_allclose(pts.opacity, 0.9, atol=1e-5)
    assert read_point_file(path).opacity is not None  # dispatched to the 3DGS reader
    broken = tmp_path / "broken.ply"
    raw = path.read_bytes()
    broken.write_bytes(raw[: raw.find(b"end_header\n") + 11 + 100])  # header + 100 bytes
    with pytest.raises(HoisynthError, match="truncated"):
        read_gaussian_ply(broken)


def test_mesh_and_point_cloud_files_are_read(tmp_path):
    import trimesh

    mesh = trimesh.creation.box(extents=(0.4, 0.2, 0.1))
    mesh.export(tmp_path / "box.obj")
    box = SceneBox("box", (0, 0, 0), (0.2, 0.1, 0.05))
    pts = read_point_file(tmp_path / "box.obj", n_surface=2000)
    assert np.abs(box.sdf(pts.xyz.astype(np.float64))).max() < 1e-5
    # Face normals point outward: a step along them leaves the box.
    assert np.all(box.sdf(pts.xyz.astype(np.float64) + 1e-3 * pts.normals) > 0)
    cloud = np.random.default_rng(0).uniform(-1, 1, (300, 3))
    cloud[:, 2] = 0.0  # a flat patch: PCA normals are vertical
    np.savez(tmp_path / "cloud.npz", points=cloud)
    p2 = read_point_file(tmp_path / "cloud.npz")
    np.testing.assert_allclose(np.abs(p2.normals[:, 2]), 1.0, atol=1e-5)
    trimesh.PointCloud(cloud).export(tmp_path / "cloud.ply")
    assert len(read_point_file(tmp_path / "cloud.ply")) == 300
    with pytest.raises(HoisynthError, match="points"):
        np.savez(tmp_path / "nothing.npz", other=cloud)
        read_point_file(tmp_path / "nothing.npz")


def test_voxels_mark_the_cells_of_the_points():
    lo = np.array(WORKSPACE[0])
    cell = (np.array(WORKSPACE[1]) - lo) / np.array([48, 48, 24])
    p = lo + cell * np.array([3.5, 10.5, 20.5])
    grid = voxelize(np.array([p, [5.0, 5.0, 5.0]]))  # the second is outside the workspace
    assert grid.sum() == 1 and grid[3, 10, 20]


def test_semantic_features_come_from_the_text_encoder(tmp_path):
    from hoisynth.text import get_text_encoder

    enc = get_text_encoder("minilm")
    table = label_embeddings(["table", "red box"], enc)
    np.testing.assert_allclose(table, enc.encode(["table", "red box"]).pooled.numpy(), atol=1e-6)
    scene_in = prepare_scene_input(
        sample_scene(0), num_points=256, text_encoder=enc, n_surface=3000
    )
    sem = scene_in.semantic
    names = np.array(scene_in.label_names)[scene_in.label]
    tab = names == "table"
    assert tab.any() and (~tab).any()
    assert np.allclose(sem[tab], sem[tab][0]) and not np.allclose(sem[~tab][0], sem[tab][0])
    back = load_scene_input(save_scene_input(tmp_path / "cache.npz", scene_in))
    np.testing.assert_array_equal(back.voxels, scene_in.voxels)
    np.testing.assert_array_equal(back.semantic, scene_in.semantic)
    batch = collate_scene_inputs([scene_in, back])
    assert batch.semantic.shape == (2, 256, enc.dim) and batch.mask.all()


def test_scene_picture_is_written(tmp_path):
    from hoisynth.scene.plot import plot_scene

    path = plot_scene(
        sample_scene(4), tmp_path / "scene.png", [np.array([[0, 0, 0], [0, 0.3, 0.3]])]
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_scene_inputs_are_cached_by_content(tmp_path):
    from hoisynth.scene.features import cached_scene_input
    from hoisynth.text import get_text_encoder

    enc = get_text_encoder("minilm")
    a = cached_scene_input(sample_scene(5), tmp_path, num_points=128, text_encoder=enc)
    files = list(tmp_path.iterdir())
    assert len(files) == 1
    b = cached_scene_input(
        Scene.from_dict(sample_scene(5).to_dict()), tmp_path, 128, enc
    )  # same content
    assert list(tmp_path.iterdir()) == files
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.voxels, b.voxels)
    cached_scene_input(sample_scene(6), tmp_path, 128, enc)
    assert len(list(tmp_path.iterdir())) == 2
