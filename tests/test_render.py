import numpy as np
import pytest
import trimesh

from hoisynth.errors import HoisynthError
from hoisynth.viz.render import image_grid, render_meshes, save_png


def _bg_mask(img, bg=(255, 255, 255)):
    return np.all(img == np.array(bg, dtype=np.uint8), axis=-1)


def test_sphere_is_disc_of_predicted_area():
    r, dist, w, h, fov = 0.5, 4.0, 400, 300, 30.0
    s = trimesh.creation.icosphere(subdivisions=4, radius=r)
    img = render_meshes(
        [(s.vertices, s.faces, (0.2, 0.4, 0.8))],
        width=w,
        height=h,
        fov_deg=fov,
        camera_distance=dist,
    )
    covered = (~_bg_mask(img)).sum()
    focal = 0.5 * min(w, h) / np.tan(np.deg2rad(fov) / 2)
    # silhouette of a sphere seen from distance d: a circle of radius f r / sqrt(d^2 - r^2)
    expected = np.pi * (focal * r / np.sqrt(dist**2 - r**2)) ** 2
    assert abs(covered - expected) / expected < 0.05
    # centred disc: the covered pixels' centroid is the image centre
    ys, xs = np.nonzero(~_bg_mask(img))
    assert abs(xs.mean() + 0.5 - w / 2) < 1.0 and abs(ys.mean() + 0.5 - h / 2) < 1.0


def test_blank_when_nothing_in_view():
    box = trimesh.creation.box(extents=(1, 1, 1))
    far = box.vertices + np.array([100.0, 0.0, 0.0])
    frame = np.array([[-1, -1, -1], [1, 1, 1.0]])
    img = render_meshes(
        [(far, box.faces, (1, 0, 0))], width=64, height=48, bounds=frame, background=(0, 0, 0)
    )
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    assert not img.any()
    assert (render_meshes([], width=8, height=8) == 255).all()


def test_near_box_occludes_far_box_in_any_order():
    box = trimesh.creation.box(extents=(1, 1, 1))
    near = box.vertices + [0, 0, 1.0]  # the front camera looks from +z
    far = box.vertices * [3, 3, 1] + [0, 0, -2.0]
    for meshes in (
        [(near, box.faces, (1, 0, 0)), (far, box.faces, (0, 1, 0))],
        [(far, box.faces, (0, 1, 0)), (near, box.faces, (1, 0, 0))],
    ):
        img = render_meshes(meshes, width=120, height=120, view="front").astype(int)
        c = img[60, 60]
        assert c[0] > 100 and c[1] < 40 and c[2] < 40  # red near box in the middle
        e = img[60, 38]
        assert e[1] > 100 and e[0] < 40 and e[2] < 40  # the far green box shows around it


def test_hand_sized_mesh_renders_and_png_roundtrip(tmp_path):
    import imageio.v3 as iio

    s = trimesh.creation.icosphere(subdivisions=4)  # 5120 faces
    img = render_meshes(
        [(s.vertices, s.faces, (0.8, 0.6, 0.5))], width=640, height=480, view=(30.0, 20.0)
    )
    assert img.shape == (480, 640, 3) and (img != img[0, 0]).any()  # the sphere is drawn
    path = tmp_path / "out" / "x.png"
    save_png(img, path)
    assert np.array_equal(iio.imread(path), img)
    grid = image_grid([img, img, img], cols=2, pad=2)
    assert grid.shape == (2 * 480 + 6, 2 * 640 + 6, 3)


def test_bad_inputs_raise_hoisynth_errors():
    s = trimesh.creation.box()
    with pytest.raises(HoisynthError):
        render_meshes([(s.vertices, s.faces, (1, 0, 0))], view="diagonal")
    with pytest.raises(HoisynthError):
        render_meshes([(s.vertices[:, :2], s.faces, (1, 0, 0))])
    with pytest.raises(HoisynthError):
        render_meshes([(s.vertices, s.faces + 100, (1, 0, 0))])
