"""Offscreen rendering of sequences: GIF/MP4/PNG outputs, fixed camera, contacts, time coding."""

import os
import sys

import imageio.v3 as iio
import numpy as np
import pytest
import trimesh
from PIL import Image

from hoisynth.data.objects import builtin_object
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import HoisynthError, SequenceFormatError
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.openhand import OpenHand, openhand_pose, palm_frame
from hoisynth.viz import video
from hoisynth.viz.scene import build_scene, frame_meshes, hand_contacts, to_render_coords

W, H, T, FPS = 96, 72, 8, 10.0
# right hand beside the mug: fingers toward +y, palm toward -x (the mug), thumb up
WRIST_R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _sequence(shift=(0.10, 0.0, 0.05), frames=T) -> HOISequence:
    """The mug moving linearly by ``shift`` (metres) with a right hand holding its side."""
    obj = builtin_object("mug_medium")
    verts, faces = np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces)
    path = np.linspace(0.0, 1.0, frames)[:, None] * np.asarray(shift)[None]
    palm = np.array([verts[:, 0].max() + 0.012, 0.0, 0.05])
    transl = palm - WRIST_R @ palm_frame("right").center
    hand = HandTrack(
        global_orient=np.tile([0.0, 0.0, np.pi / 2], (frames, 1)),
        hand_pose=np.tile(openhand_pose("power_60mm", "right"), (frames, 1)),
        transl=transl[None] + path,
    )
    return HOISequence(
        fps=FPS,
        object_name="mug_medium",
        object_transl=path,
        object_orient=np.zeros((frames, 3)),
        hands={"right": hand},
        object_vertices=verts,
        object_faces=faces,
        labels={"grasp_frame": 3},
        texts={"simple": ["lift the mug"]},
    )


@pytest.fixture(scope="module")
def hand():
    return OpenHand(flat_hand_mean=True)


@pytest.fixture(scope="module")
def moving():
    return _sequence()


def _blue_mask(img):
    i = img.astype(int)
    return (i[..., 2] - i[..., 0] > 15) & (i[..., 2] > i[..., 1])


def test_gif_has_every_frame_at_the_sequence_rate(tmp_path, hand, moving):
    out = video.render_sequence(
        moving, tmp_path / "m.gif", hand_model=hand, width=W, height=H, progress=False
    )
    frames = iio.imread(out)
    assert frames.shape == (T, H, W, 3)
    with Image.open(out) as im:
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
    assert durations == [100] * T  # 10 fps
    # 30 fps: 33.3 ms is not a whole centisecond; the running sum must stay on time
    d = video.gif_durations_ms(30, 30.0)
    assert set(d) <= {30, 40} and sum(d) == 1000
    # stride 2 at real time: half the frames, twice as long each
    out2 = video.render_sequence(
        moving, tmp_path / "s.gif", hand_model=hand, width=W, height=H, stride=2, progress=False
    )
    assert iio.imread(out2).shape[0] == T // 2
    with Image.open(out2) as im:
        assert im.info["duration"] == 200
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_frames_change_only_when_something_moves(hand, moving):
    scene = build_scene(moving, hand)
    still = build_scene(_sequence(shift=(0.0, 0.0, 0.0)), hand)
    first, last = (video.render_frame(scene, t, width=W, height=H) for t in (0, T - 1))
    assert first.shape == (H, W, 3)
    assert (np.abs(first.astype(int) - last.astype(int)).sum(-1) > 30).mean() > 0.02
    ref = video.render_frame(still, 0, width=W, height=H)
    for t in range(1, T):
        assert np.array_equal(video.render_frame(still, t, width=W, height=H), ref)
    # the camera is fixed: the left image border only shows the table and the sky
    tiles = [video.render_frame(scene, t, width=W, height=H) for t in range(T)]
    for tile in tiles[1:]:
        assert np.array_equal(tile[:, :3], tiles[0][:, :3])


def test_world_up_is_image_up_and_front_right_is_world_x(hand):
    # object lifted straight up: its pixels move up in the front view
    lift = build_scene(_sequence(shift=(0.0, 0.0, 0.12)), hand)
    rows = [
        np.nonzero(_blue_mask(video.render_frame(lift, t, width=W, height=H)))[0].mean()
        for t in (0, T - 1)
    ]
    assert rows[1] < rows[0] - 5
    # object moved toward +x: right in the front view; toward +y: up in the top view
    side = build_scene(_sequence(shift=(0.12, 0.0, 0.0)), hand)
    cols = [
        np.nonzero(_blue_mask(video.render_frame(side, t, width=W, height=H)))[1].mean()
        for t in (0, T - 1)
    ]
    assert cols[1] > cols[0] + 5
    away = build_scene(_sequence(shift=(0.0, 0.12, 0.0)), hand)
    rows = [
        np.nonzero(_blue_mask(video.render_frame(away, t, ["top"], width=W, height=H)))[0].mean()
        for t in (0, T - 1)
    ]
    assert rows[1] < rows[0] - 5
    assert np.allclose(to_render_coords([[1.0, 2.0, 3.0]]), [[1.0, 3.0, -2.0]])


def test_png_strip_tiles_key_frames_by_view(tmp_path, hand, moving):
    out = video.render_sequence(
        moving,
        tmp_path / "k.png",
        hand_model=hand,
        views="front,top",
        width=W,
        height=H,
        progress=False,
    )
    strip = iio.imread(out)
    pad = video.TILE_PAD
    assert strip.shape == (2 * H + 3 * pad, 6 * W + 7 * pad, 3)
    idx = video.key_frame_indices(T, 6, grasp_frame=3)
    assert 3 in idx and idx[0] == 0 and idx[-1] == T - 1 and len(idx) == 6
    scene = build_scene(moving, hand)
    for r, view in enumerate(("front", "top")):
        for c, t in enumerate(idx):
            tile = strip[pad + r * (H + pad) :, pad + c * (W + pad) :][:H, :W]
            expect = video.render_frame(scene, t, [view], width=W, height=H)
            expect = video.label_image(expect, video._time_label(scene, t))
            assert np.array_equal(tile, expect)
    # padding between tiles is white
    assert (strip[:, pad + W : 2 * pad + W] == 255).all()


def test_key_frame_indices():
    assert video.key_frame_indices(100, 6).tolist() == [0, 20, 40, 59, 79, 99]
    g = video.key_frame_indices(100, 6, grasp_frame=50)
    assert len(g) == 6 and 50 in g and g[0] == 0 and g[-1] == 99 and (np.diff(g) > 0).all()
    assert video.key_frame_indices(3, 6).tolist() == [0, 1, 2]
    assert video.key_frame_indices(1, 6, grasp_frame=0).tolist() == [0]


def test_time_coding_is_lighter_early_and_saturated_late(tmp_path, hand):
    seq = _sequence(shift=(0.16, 0.0, 0.0))
    kw = {"num_key_frames": 5, "width": 2 * W, "height": 2 * H, "progress": False}
    out = video.render_sequence(seq, tmp_path / "tc.png", hand_model=hand, time_coding=True, **kw)
    img = iio.imread(out).astype(float)
    assert img.shape == (2 * H, 2 * W, 3)
    ys, xs = np.nonzero(_blue_mask(img.astype(np.uint8)))
    px = img[ys, xs]
    sat = (px.max(1) - px.min(1)) / np.maximum(px.max(1), 1)
    left, right = xs < np.percentile(xs, 20), xs > np.percentile(xs, 80)
    assert sat[left].mean() + 0.15 < sat[right].mean()  # the earliest mug (left) is faded
    assert px[left].mean() > px[right].mean() + 20  # and brighter
    with pytest.raises(HoisynthError, match="png"):
        video.render_sequence(seq, tmp_path / "tc.gif", hand_model=hand, time_coding=True)


def test_contacts_are_found_and_drawn_red(hand, moving):
    scene = build_scene(moving, hand)
    touching = scene.contacts("right", 3)
    assert 0 < touching.sum() < touching.size // 2
    # every flagged vertex really is within 5 mm of (or inside) the posed mug
    mesh = trimesh.Trimesh(moving.object_vertices_world()[3], moving.object_faces)
    d = trimesh.proximity.signed_distance(mesh, scene.hand_vertices["right"][3][touching])
    assert (d > -0.005).all()  # trimesh: positive inside

    def red(img):
        i = img.astype(int)
        return ((i[..., 0] - i[..., 1] > 80) & (i[..., 0] - i[..., 2] > 80)).sum()

    views = [(30.0, 40.0)]
    on = video.render_frame(scene, 3, views, width=4 * W, height=4 * H)
    off = video.render_frame(scene, 3, views, width=4 * W, height=4 * H, highlight_contacts=False)
    assert red(on) > 0 and red(off) == 0


def test_hand_contacts_against_a_sphere():
    r = 0.05
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=r)
    mesh = ObjectMesh(sphere.vertices, sphere.faces)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(2, 400, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    radii = rng.uniform(0.0, 0.08, size=(2, 400, 1))
    radii[np.abs(radii - (r + 0.005)) < 5e-4] += 1e-3  # keep off the threshold (tessellation)
    rot = np.stack([np.eye(3), trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]])
    transl = np.array([[0.0, 0.0, 0.0], [0.3, -0.1, 0.2]])
    pts = np.einsum("tij,tvj->tvi", rot, dirs * radii) + transl[:, None]
    got = hand_contacts(pts, mesh, rot, transl, threshold=0.005)
    assert np.array_equal(got, radii[..., 0] < r + 0.005)


def test_mp4_without_ffmpeg_suggests_gif(tmp_path, monkeypatch, hand, moving):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import now fails
    with pytest.raises(HoisynthError, match=r"imageio-ffmpeg.*\.gif"):
        video.render_sequence(moving, tmp_path / "m.mp4", hand_model=hand, progress=False)
    assert not os.listdir(tmp_path)


def test_bad_requests_fail_clearly(tmp_path, hand, moving):
    def run(path, **kw):
        kw = {"width": W, "height": H, **kw}
        return video.render_sequence(moving, path, hand_model=hand, progress=False, **kw)

    with pytest.raises(HoisynthError, match="extension"):
        run(tmp_path / "out.avi")
    with pytest.raises(HoisynthError, match="extension"):
        run(tmp_path / "out")
    (tmp_path / "d.gif").mkdir()
    with pytest.raises(HoisynthError, match="folder"):
        run(tmp_path / "d.gif")
    with pytest.raises(HoisynthError, match="unknown view"):
        run(tmp_path / "a.gif", views="front,diagonal")
    with pytest.raises(HoisynthError, match="stride"):
        run(tmp_path / "a.gif", stride=0)
    with pytest.raises(HoisynthError, match="--stride 2"):
        run(tmp_path / "a.gif", fps=60)
    with pytest.raises(HoisynthError, match="size"):
        run(tmp_path / "a.gif", width=4)
    with pytest.raises(SequenceFormatError, match="does not exist"):
        video.render_file(tmp_path / "missing.npz", tmp_path / "a.gif")
    with pytest.raises(HoisynthError, match="extension"):
        video.render_file(tmp_path / "missing.npz", tmp_path / "a.jpg")
    mano = _sequence()
    mano.hand_model = "mano"
    with pytest.raises(HoisynthError, match="HOISYNTH_MANO_DIR"):  # no MANO files given
        video.render_sequence(mano, tmp_path / "a.gif", progress=False)
    assert sorted(os.listdir(tmp_path)) == ["d.gif"]


def test_render_file_reads_a_saved_sequence(tmp_path, moving):
    moving.save(tmp_path / "seq.npz")
    out = video.render_file(
        tmp_path / "seq.npz",
        tmp_path / "o" / "s.png",
        views="side",
        width=W,
        height=H,
        progress=False,
    )
    assert iio.imread(out).shape == (H + 2 * video.TILE_PAD, 6 * W + 7 * video.TILE_PAD, 3)


def test_frame_meshes_layout(hand, moving):
    scene = build_scene(moving, hand, frames=[0, 5])
    assert scene.num_frames == 2 and scene.frame_ids.tolist() == [0, 5]
    meshes = frame_meshes(scene, 1, shadows=False, highlight_contacts=False)
    # table (2 checker meshes), object, hand; object placed at frame 5 in y-up coordinates
    assert len(meshes) == 4
    expect = to_render_coords(moving.object_vertices_world()[5])
    assert np.allclose(meshes[2][0], expect, atol=1e-6)
    table_y = meshes[0][0][:, 1]
    assert np.allclose(table_y, table_y[0]) and -0.002 < table_y[0] < 0.0
    with pytest.raises(HoisynthError, match="frame"):
        frame_meshes(scene, 2)
