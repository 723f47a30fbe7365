"""A small offscreen software rasteriser for meshes (numpy only: no GPU, no display).

:func:`render_meshes` draws triangle meshes with a perspective camera aimed at their joint
bounding box, a z-buffer, smooth (per-pixel interpolated vertex normal) Lambert shading from a
head light and a key light, plus ambient light. All (triangle, pixel) candidate pairs are
generated and depth-resolved with vectorised numpy, so a 4k-face hand at 640x480 renders in a
small fraction of a second.

World convention for named views: +y is up. ``"front"`` looks from +z toward -z, ``"side"``
from +x, ``"top"`` from +y down, and ``(azimuth, elevation)`` in degrees rotates the front
camera by ``azimuth`` about +y (toward +x) and raises it by ``elevation``.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence

import numpy as np

from hoisynth._io import atomic_write_bytes
from hoisynth.errors import HoisynthError

MeshSpec = tuple[np.ndarray, np.ndarray, Sequence[float]]

_NAMED_VIEWS: dict[str, tuple[float, float]] = {
    "front": (0.0, 0.0),
    "side": (90.0, 0.0),
    "top": (0.0, 89.999),
    "back": (180.0, 0.0),
    "bottom": (0.0, -89.999),
}


class RenderError(HoisynthError):
    """Bad arguments to the renderer (shapes, views, sizes)."""


def _view_direction(view: str | tuple[float, float]) -> np.ndarray:
    """Unit vector from the scene centre toward the camera."""
    if isinstance(view, str):
        if view not in _NAMED_VIEWS:
            raise RenderError(
                f"unknown view {view!r}; use one of {sorted(_NAMED_VIEWS)} or (azimuth, elevation)"
            )
        az, el = _NAMED_VIEWS[view]
    else:
        az, el = (float(view[0]), float(view[1]))
    a, e = np.deg2rad(az), np.deg2rad(el)
    return np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])


def _camera(eye_dir: np.ndarray) -> np.ndarray:
    """Rows: camera right, up and backward (toward the viewer) unit axes in world coordinates."""
    back = eye_dir / np.linalg.norm(eye_dir)
    up = np.array([0.0, 1.0, 0.0])
    if abs(back.dot(up)) > 0.999:
        up = np.array([0.0, 0.0, -1.0]) if back[1] > 0 else np.array([0.0, 0.0, 1.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(back, right), back])


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area weighted
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(n > 0, n, 1.0)


def _check(meshes: Sequence[MeshSpec]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    out = []
    for i, item in enumerate(meshes):
        if len(item) != 3:
            raise RenderError(f"mesh {i} must be (vertices, faces, rgb); got {len(item)} items")
        v = np.asarray(item[0], dtype=np.float64)
        f = np.asarray(item[1], dtype=np.int64)
        c = np.asarray(item[2], dtype=np.float64).reshape(-1)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise RenderError(
                f"mesh {i} needs vertices (V,3) and faces (F,3); got {v.shape}, {f.shape}"
            )
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise RenderError(f"mesh {i} has face indices outside 0..{len(v) - 1}; fix the faces")
        if c.shape != (3,):
            raise RenderError(f"mesh {i} colour must be 3 values in [0, 1]; got shape {c.shape}")
        if not np.isfinite(v).all():
            raise RenderError(f"mesh {i} has non-finite vertices; remove NaN/inf first")
        if c.max() > 1.0:
            c = c / 255.0
        out.append((v, f, np.clip(c, 0.0, 1.0)))
    return out


def render_meshes(
    meshes: Sequence[MeshSpec],
    *,
    width: int = 640,
    height: int = 480,
    view: str | tuple[float, float] = "front",
    background: Sequence[float] = (1.0, 1.0, 1.0),
    fov_deg: float = 30.0,
    fill: float = 0.85,
    bounds: np.ndarray | None = None,
    camera_distance: float | None = None,
) -> np.ndarray:
    """Render triangle meshes to an RGB image.

    Args:
        meshes: list of ``(vertices (V, 3), faces (F, 3), rgb)``; rgb in [0, 1] (or 0..255).
            Faces may be wound either way (shading uses the normal facing the camera).
        width, height: image size in pixels.
        view: a named view (see module docstring) or ``(azimuth, elevation)`` in degrees.
        background: rgb in [0, 1] for pixels that no triangle covers.
        fov_deg: vertical field of view of the perspective camera.
        fill: fraction of the smaller image side that the bounding sphere of the scene spans.
        bounds: optional (2, 3) world box to frame instead of the meshes' own bounding box
            (keeps the camera fixed across the frames of a sequence).
        camera_distance: optional distance from the framed box's centre to the eye (world
            units) instead of the automatic fit. The focal length in pixels is always
            ``0.5 * min(width, height) / tan(fov_deg / 2)``.

    Returns:
        (height, width, 3) uint8 image.
    """
    if width < 1 or height < 1:
        raise RenderError(f"image size must be positive; got {width}x{height}")
    items = _check(meshes)
    bg = np.asarray(background, dtype=np.float64)
    image = np.empty((height, width, 3))
    image[:] = bg
    items = [it for it in items if len(it[0]) and len(it[1])]
    if not items:
        return _to_uint8(image)
    if bounds is None:
        pts = np.concatenate([v for v, _, _ in items])
    else:
        lo, hi = np.asarray(bounds, dtype=np.float64)
        pts = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
    center = 0.5 * (pts.min(0) + pts.max(0))
    rot = _camera(_view_direction(view))
    tan_half = np.tan(np.deg2rad(fov_deg) / 2)
    focal = 0.5 * min(width, height) / tan_half  # pixels
    # back the camera off until the projected extent fits ``fill`` of the image
    pc_all = (pts - center) @ rot.T
    half_w = max(float(np.abs(pc_all[:, 0]).max()), 1e-9)
    half_h = max(float(np.abs(pc_all[:, 1]).max()), 1e-9)
    front = float(pc_all[:, 2].max())
    dist = front + max(
        focal * half_w / (fill * 0.5 * width), focal * half_h / (fill * 0.5 * height)
    )
    if camera_distance is not None:
        if not camera_distance > 0:
            raise RenderError(f"camera_distance must be positive; got {camera_distance}")
        dist = float(camera_distance)
    light_key = rot.T @ np.array([-0.35, 0.55, 0.76])
    light_key /= np.linalg.norm(light_key)

    # camera coordinates: x right, y up, z toward viewer; eye at z = dist
    depth_buf = np.full(height * width, np.inf)
    color_buf = image.reshape(-1, 3)
    for v, f, rgb in items:
        pc = (v - center) @ rot.T
        z = dist - pc[:, 2]  # positive depth in front of the camera
        near = 1e-3 * dist
        zs = np.maximum(z, near)
        sx = 0.5 * width + focal * pc[:, 0] / zs
        sy = 0.5 * height - focal * pc[:, 1] / zs
        vn = _vertex_normals(v, f)
        keep = (z[f] > near).all(1)
        _raster(f[keep], sx, sy, z, vn, rgb, rot, light_key, width, height, depth_buf, color_buf)
    return _to_uint8(color_buf.reshape(height, width, 3))


def render_with_camera(
    meshes: Sequence[MeshSpec],
    intrinsics: np.ndarray,
    world_to_camera: np.ndarray,
    *,
    width: int,
    height: int,
    background: Sequence[float] | np.ndarray = (1.0, 1.0, 1.0),
) -> np.ndarray:
    """Render meshes seen by a pinhole camera with explicit intrinsics and extrinsics.

    The camera follows OpenCV's convention: a world point ``p`` has camera coordinates
    ``q = R p + t`` (``world_to_camera`` = [[R, t], [0, 1]]; x right, y down, z forward) and
    lands on pixel ``(fx q_x / q_z + cx, fy q_y / q_z + cy)``, with pixel ``(i, j)`` covering
    ``[i, i + 1) x [j, j + 1)`` (its centre at ``i + 0.5``; the image centre is ``(W/2, H/2)``).
    Shading as :func:`render_meshes` (a head light and a key light above the camera).

    Args:
        meshes: list of ``(vertices (V, 3), faces (F, 3), rgb)`` in world coordinates.
        intrinsics: (3, 3) ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` in pixels.
        world_to_camera: (4, 4) rigid transform (or (3, 4)).
        width, height: image size in pixels.
        background: rgb in [0, 1], or an (height, width, 3) uint8 image drawn behind all meshes
            (e.g. a static table rendered once for all frames of a fixed camera).

    Returns:
        (height, width, 3) uint8 image.
    """
    if width < 1 or height < 1:
        raise RenderError(f"image size must be positive; got {width}x{height}")
    k = np.asarray(intrinsics, dtype=np.float64)
    ext = np.asarray(world_to_camera, dtype=np.float64)
    if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise RenderError(f"intrinsics must be a finite (3, 3) matrix with fx, fy > 0; got {k}")
    if ext.shape not in ((4, 4), (3, 4)) or not np.isfinite(ext).all():
        raise RenderError(f"world_to_camera must be a finite (4, 4) matrix; got shape {ext.shape}")
    r, t = ext[:3, :3], ext[:3, 3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise RenderError("world_to_camera's 3x3 block must be a rotation; fix the extrinsics")
    items = [it for it in _check(meshes) if len(it[0]) and len(it[1])]
    bg = np.asarray(background)
    if bg.ndim == 3:
        if bg.shape != (height, width, 3):
            raise RenderError(f"background image is {bg.shape}; give ({height}, {width}, 3)")
        image = bg.astype(np.float64) / 255.0
    else:
        image = np.empty((height, width, 3))
        image[:] = bg.astype(np.float64)
    # _raster's camera frame: rows right, up, backward (toward the viewer) in world coordinates
    rot = np.stack([r[0], -r[1], -r[2]])
    light_key = rot.T @ np.array([-0.35, 0.55, 0.76])
    light_key /= np.linalg.norm(light_key)
    depth_buf = np.full(height * width, np.inf)
    color_buf = image.reshape(-1, 3)
    near = 1e-3
    for v, f, rgb in items:
        q = v @ r.T + t
        z = q[:, 2]
        zs = np.maximum(z, near)
        sx = k[0, 0] * q[:, 0] / zs + k[0, 1] * q[:, 1] / zs + k[0, 2]
        sy = k[1, 1] * q[:, 1] / zs + k[1, 2]
        keep = (z[f] > near).all(1)
        vn = _vertex_normals(v, f)
        _raster(f[keep], sx, sy, z, vn, rgb, rot, light_key, width, height, depth_buf, color_buf)
    return _to_uint8(color_buf.reshape(height, width, 3))


def _raster(f, sx, sy, z, vn, rgb, rot, light_key, width, height, depth_buf, color_buf) -> None:
    x0, x1, x2 = sx[f[:, 0]], sx[f[:, 1]], sx[f[:, 2]]
    y0, y1, y2 = sy[f[:, 0]], sy[f[:, 1]], sy[f[:, 2]]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    # pixel centres at integer + 0.5; bbox of each triangle clipped to the image
    xmin = np.clip(np.ceil(np.minimum(np.minimum(x0, x1), x2) - 0.5), 0, width).astype(np.int64)
    xmax = np.clip(np.floor(np.maximum(np.maximum(x0, x1), x2) - 0.5), -1, width - 1).astype(
        np.int64
    )
    ymin = np.clip(np.ceil(np.minimum(np.minimum(y0, y1), y2) - 0.5), 0, height).astype(np.int64)
    ymax = np.clip(np.floor(np.maximum(np.maximum(y0, y1), y2) - 0.5), -1, height - 1).astype(
        np.int64
    )
    bw = np.clip(xmax - xmin + 1, 0, None)
    bh = np.clip(ymax - ymin + 1, 0, None)
    ok = (bw > 0) & (bh > 0) & (np.abs(area) > 1e-12)
    idx = np.nonzero(ok)[0]
    counts = bw[idx] * bh[idx]
    # process in chunks of candidate pixels so memory stays bounded for huge triangles
    budget = 4_000_000
    start = 0
    while start < len(idx):
        csum = np.cumsum(counts[start:])
        stop = start + max(1, int(np.searchsorted(csum, budget, side="right")))
        sel = idx[start:stop]
        cnt = counts[start:stop]
        start = stop
        tri = np.repeat(sel, cnt)
        first = np.repeat(np.cumsum(cnt) - cnt, cnt)
        local = np.arange(tri.size) - first
        px = xmin[tri] + local % bw[tri]
        py = ymin[tri] + local // bw[tri]
        cx, cy = px + 0.5, py + 0.5
        a = area[tri]
        w0 = ((x1[tri] - cx) * (y2[tri] - cy) - (x2[tri] - cx) * (y1[tri] - cy)) / a
        w1 = ((x2[tri] - cx) * (y0[tri] - cy) - (x0[tri] - cx) * (y2[tri] - cy)) / a
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        tri, px, py, w0, w1, w2 = (
            tri[inside],
            px[inside],
            py[inside],
            w0[inside],
            w1[inside],
            w2[inside],
        )
        ft = f[tri]
        # perspective-correct interpolation of depth (1/z is linear in screen space)
        iz = w0 / z[ft[:, 0]] + w1 / z[ft[:, 1]] + w2 / z[ft[:, 2]]
        depth = 1.0 / iz
        pix = py * width + px
        order = np.lexsort((depth, pix))
        pix_s = pix[order]
        firsts = np.ones(pix_s.size, dtype=bool)
        firsts[1:] = pix_s[1:] != pix_s[:-1]
        win = order[firsts]
        pix_w, depth_w = pix[win], depth[win]
        closer = depth_w < depth_buf[pix_w]
        win, pix_w, depth_w = win[closer], pix_w[closer], depth_w[closer]
        if not win.size:
            continue
        ftw = ft[win]
        pw = np.stack([w0[win] / z[ftw[:, 0]], w1[win] / z[ftw[:, 1]], w2[win] / z[ftw[:, 2]]], 1)
        pw /= pw.sum(1, keepdims=True)
        n = (vn[ftw] * pw[:, :, None]).sum(1)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        view_n = n @ rot[2]
        n = np.where(view_n[:, None] < 0, -n, n)  # two-sided lighting
        head = np.abs(view_n)
        key = np.clip(n @ light_key, 0.0, None)
        shade = 0.28 + 0.42 * head + 0.38 * key
        # a little specular sheen from the key light (Blinn)
        half = light_key + rot[2]
        half /= np.linalg.norm(half)
        spec = 0.10 * np.clip(n @ half, 0.0, None) ** 24
        depth_buf[pix_w] = depth_w
        color_buf[pix_w] = np.clip(shade[:, None] * rgb[None, :] + spec[:, None], 0.0, 1.0)


def _to_uint8(img: np.ndarray) -> np.ndarray:
    return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def save_png(image: np.ndarray, path: str | os.PathLike[str]) -> None:
    """Write an (H, W, 3) or (H, W, 4) uint8 image to ``path`` as PNG, atomically."""
    import imageio.v3 as iio

    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise RenderError(f"image must be (H, W, 3|4); got shape {img.shape}")
    if img.dtype != np.uint8:
        img = _to_uint8(img.astype(np.float64) / (255.0 if img.max() > 1.0 else 1.0))
    buf = io.BytesIO()
    iio.imwrite(buf, img, extension=".png")
    atomic_write_bytes(path, buf.getvalue())


def image_grid(
    images: Sequence[np.ndarray], cols: int, pad: int = 4, background: int = 255
) -> np.ndarray:
    """Tile equally sized (H, W, 3) uint8 images into a grid with ``cols`` columns."""
    if not images:
        raise RenderError("image_grid needs at least one image")
    h, w, c = images[0].shape
    rows = (len(images) + cols - 1) // cols
    out = np.full(
        (rows * h + (rows + 1) * pad, cols * w + (cols + 1) * pad, c), background, np.uint8
    )
    for i, im in enumerate(images):
        r, k = divmod(i, cols)
        y, x = pad + r * (h + pad), pad + k * (w + pad)
        out[y : y + h, x : x + w] = im
    return out


# ----------------------------------------------------------------------------- hand gallery
#: Hand canonical frame -> render world for showing the BACK of a right hand, fingers up:
#: world y (up) = hand +x (distal), world z (toward the camera in "front") = hand -y (dorsal).
HAND_TO_WORLD_DORSAL = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
SKIN_RGB = (0.88, 0.70, 0.60)

_GALLERY_VIEWS: dict[str, tuple[str, tuple[float, float]]] = {
    # file stem -> (library pose, view of the dorsal-up world)
    "rest": ("flat", (180.0, 0.0)),
    "fist": ("fist", (210.0, 15.0)),
    "pinch": ("pinch", (-60.0, 15.0)),
}
_GRID_POSES: tuple[tuple[str, tuple[float, float]], ...] = (
    ("relaxed", (200.0, 10.0)),
    ("power_45mm", (230.0, 10.0)),
    ("tripod", (-60.0, 15.0)),
    ("lateral_pinch", (-60.0, 15.0)),
    ("point", (210.0, 10.0)),
    ("ok", (-60.0, 15.0)),
)


def render_openhand_gallery(
    out_dir: str | os.PathLike[str], width: int = 640, height: int = 480
) -> list[str]:
    """Render OpenHand (right hand) in library poses to ``out_dir``.

    Writes ``openhand_rest.png`` (palm side, flat hand; the thumb is on the image's right),
    ``openhand_fist.png``, ``openhand_pinch.png`` and ``openhand_grid.png`` (3x2 more poses).
    Returns the paths.
    """
    import torch

    from hoisynth.hands import create

    hand = create("openhand", flat_hand_mean=True)
    faces = hand.faces("right").numpy()
    out = []

    def draw(pose_name: str, view: tuple[float, float], w: int, h: int) -> np.ndarray:
        pose = hand.library_pose(pose_name)
        with torch.no_grad():
            res = hand(torch.zeros(1, 3), pose)
        verts = res.vertices[0].double().numpy() @ HAND_TO_WORLD_DORSAL.T
        return render_meshes([(verts, faces, SKIN_RGB)], width=w, height=h, view=view)

    for stem, (pose_name, view) in _GALLERY_VIEWS.items():
        path = os.path.join(os.fspath(out_dir), f"openhand_{stem}.png")
        save_png(draw(pose_name, view, width, height), path)
        out.append(path)
    tiles = [draw(n, v, width // 2, height // 2) for n, v in _GRID_POSES]
    path = os.path.join(os.fspath(out_dir), "openhand_grid.png")
    save_png(image_grid(tiles, cols=3), path)
    out.append(path)
    return out
