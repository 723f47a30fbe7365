"""Scene point sets: from synthetic scenes, mesh / point-cloud files and 3D Gaussian splats.

A :class:`ScenePoints` is what every scene encoder reads: N points (metres, world frame) with
optional normals, colours, opacities and a label per point (an index into ``label_names``).

Sources:

- :func:`points_from_scene`: area-weighted samples of a :class:`~hoisynth.scene.format.Scene`'s
  visible surface (faces buried in another part are dropped), with exact normals and labels;
- :func:`read_point_file`: ``.ply`` / ``.obj`` / ``.npz`` via trimesh (meshes are sampled on
  their surface with face normals; point clouds keep their points and colours) or hoisynth
  scene files (``.json`` or ``.npz`` written by :meth:`Scene.save`);
- :func:`read_gaussian_ply`: a 3D Gaussian splatting ``.ply`` (the layout the reference 3DGS
  code writes: ``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3``, binary
  little endian) read with numpy: centroids, opacity ``sigmoid(opacity)``, colour
  ``0.5 + C0 * f_dc`` (C0 = 0.28209479, the degree-0 spherical harmonic), scales ``exp(scale)``.
  Splats below ``min_opacity`` are dropped. No rasteriser is needed.

:func:`farthest_point_sample` is FPS (Eldar et al.) with one vectorised distance update per chosen
point (numpy, float32, coordinates as rows), O(N k): 20k -> 2,048 points
in ~0.3 s on a busy 2-core machine; :func:`sample_scene_points` caches its result by the points'
hash, so a scene is subsampled once. :func:`estimate_normals` gives point clouds without normals
PCA normals of their 16 nearest neighbours.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hoisynth.scene.format import Scene, SceneError, load_scene

SH_C0 = 0.28209479177387814
#: The label points from files without labels get (its text gives their semantic feature).
UNLABELLED = "scene surface"


@dataclass
class ScenePoints:
    """A scene as points.

    Attributes:
        xyz: (N, 3) float32 positions, metres.
        label: (N,) int64 index into ``label_names``.
        label_names: the label texts (e.g. ["table", "wall", "red box"]).
        normals: (N, 3) float32 unit normals or None.
        colors: (N, 3) float32 RGB in [0, 1] or None.
        opacity: (N,) float32 in [0, 1] or None.
    """

    xyz: np.ndarray
    label: np.ndarray
    label_names: list[str] = field(default_factory=lambda: [UNLABELLED])
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    opacity: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz, np.float32).reshape(-1, 3)
        n = len(self.xyz)
        if n == 0:
            raise SceneError("the scene has no points; give a scene with at least one surface")
        if not np.all(np.isfinite(self.xyz)):
            raise SceneError("the scene points contain NaN or inf; clean the file")
        self.label = np.asarray(self.label, np.int64).reshape(-1)
        if (
            self.label.shape != (n,)
            or self.label.min() < 0
            or self.label.max() >= len(self.label_names)
        ):
            raise SceneError("scene point labels must be one index into label_names per point")
        for name in ("normals", "colors"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, np.asarray(v, np.float32).reshape(n, 3))
        if self.opacity is not None:
            self.opacity = np.asarray(self.opacity, np.float32).reshape(n)

    def __len__(self) -> int:
        return len(self.xyz)

    def take(self, idx: np.ndarray) -> ScenePoints:
        return replace(
            self,
            xyz=self.xyz[idx],
            label=self.label[idx],
            normals=None if self.normals is None else self.normals[idx],
            colors=None if self.colors is None else self.colors[idx],
            opacity=None if self.opacity is None else self.opacity[idx],
        )

    def fingerprint(self) -> str:
        h = hashlib.sha1(np.ascontiguousarray(self.xyz).tobytes())
        h.update(self.label.tobytes())
        h.update("\x00".join(self.label_names).encode())
        return h.hexdigest()


# ---------------------------------------------------------------------------- synthetic scenes
def points_from_scene(scene: Scene, n: int = 20000, seed: int = 0) -> ScenePoints:
    """About ``n`` area-weighted surface samples of the scene's visible faces."""
    rng = np.random.default_rng(seed)
    faces = []  # (part index, axis, sign, area)
    for i, part in enumerate(scene.parts):
        h = part.half_size
        for ax in range(3):
            a, b = [k for k in range(3) if k != ax]
            for sign in (-1.0, 1.0):
                faces.append((i, ax, sign, 4.0 * h[a] * h[b]))
    area = np.array([f[3] for f in faces])
    # Oversample so that dropping buried faces (e.g. the table's underside stays) keeps ~n.
    pick = rng.choice(len(faces), size=int(n * 1.3), p=area / area.sum())
    part_i = np.array([f[0] for f in faces])[pick]
    ax = np.array([f[1] for f in faces])[pick]
    sign = np.array([f[2] for f in faces])[pick]
    half = np.stack([p.half_size for p in scene.parts])[part_i]
    local = rng.uniform(-1.0, 1.0, (len(pick), 3))
    local[np.arange(len(pick)), ax] = sign
    local *= half
    normal_l = np.zeros_like(local)
    normal_l[np.arange(len(pick)), ax] = sign
    yaw = np.array([p.yaw for p in scene.parts])[part_i]
    c, s = np.cos(yaw), np.sin(yaw)
    world = np.stack(
        [c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1
    )
    world += np.stack([p.center for p in scene.parts])[part_i]
    normal = np.stack(
        [
            c * normal_l[:, 0] - s * normal_l[:, 1],
            s * normal_l[:, 0] + c * normal_l[:, 1],
            normal_l[:, 2],
        ],
        1,
    )
    # Visible: not inside another part (a tiny step along the normal stays outside everything).
    keep = scene.sdf(world + 1e-4 * normal) > 0
    keep &= world[:, 2] > -1e-6  # the world below the table top is never seen
    idx = np.flatnonzero(keep)[:n]
    names = sorted({p.label for p in scene.parts})
    label_of_part = np.array([names.index(p.label) for p in scene.parts])
    return ScenePoints(world[idx], label_of_part[part_i[idx]], names, normals=normal[idx])


# ---------------------------------------------------------------------------- files
def read_gaussian_ply(path: str | Path, min_opacity: float = 0.05) -> ScenePoints:
    """Centroids, opacity and colour of a 3D Gaussian splatting .ply (see the module docstring)."""
    path = Path(path)
    props, count, fmt, offset = _ply_header(path)
    if fmt != "binary_little_endian":
        raise SceneError(f"{path.name} is a {fmt} .ply; 3DGS files are binary_little_endian")
    types = {
        "float": "<f4",
        "float32": "<f4",
        "double": "<f8",
        "uchar": "u1",
        "uint8": "u1",
        "int": "<i4",
        "int32": "<i4",
        "uint": "<u4",
        "short": "<i2",
        "ushort": "<u2",
    }
    try:
        dtype = np.dtype([(name, types[t]) for name, t in props])
    except KeyError as exc:
        raise SceneError(f"{path.name} has a vertex property of unknown type {exc}") from exc
    data = np.fromfile(path, dtype=dtype, count=count, offset=offset)
    if len(data) < count:
        raise SceneError(
            f"{path.name} holds {len(data)} of its {count} splats; the file is truncated"
        )
    names = {n for n, _ in props}
    need = {"x", "y", "z", "opacity", "f_dc_0", "f_dc_1", "f_dc_2"}
    if not need <= names:
        raise SceneError(
            f"{path.name} is not a 3D Gaussian splatting .ply (no {sorted(need - names)}); "
            "read plain point clouds or meshes with read_point_file"
        )
    xyz = np.stack([data["x"], data["y"], data["z"]], 1).astype(np.float32)
    opacity = 1.0 / (1.0 + np.exp(-data["opacity"].astype(np.float64)))
    colors = np.clip(0.5 + SH_C0 * np.stack([data[f"f_dc_{i}"] for i in range(3)], 1), 0.0, 1.0)
    keep = (opacity >= min_opacity) & np.all(np.isfinite(xyz), axis=1)
    if not keep.any():
        raise SceneError(f"{path.name}: no splat has opacity >= {min_opacity}; lower min_opacity")
    pts = ScenePoints(
        xyz[keep],
        np.zeros(int(keep.sum())),
        [UNLABELLED],
        colors=colors[keep],
        opacity=opacity[keep],
    )
    pts.normals = estimate_normals(pts.xyz)
    return pts


def write_gaussian_ply(
    path: str | Path,
    xyz: np.ndarray,
    colors: np.ndarray,
    opacity: np.ndarray,
    scales: np.ndarray | None = None,
) -> Path:
    """Write a minimal 3DGS .ply (degree-0 colours, unit quaternions) atomically."""
    from hoisynth._io import atomic_write_bytes

    xyz = np.asarray(xyz, np.float32).reshape(-1, 3)
    n = len(xyz)
    scales = (
        np.full((n, 3), 0.005, np.float32) if scales is None else np.asarray(scales, np.float32)
    )
    fields = [
        "x",
        "y",
        "z",
        "nx",
        "ny",
        "nz",
        "f_dc_0",
        "f_dc_1",
        "f_dc_2",
        "opacity",
        "scale_0",
        "scale_1",
        "scale_2",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
    ]
    arr = np.zeros(n, dtype=[(f, "<f4") for f in fields])
    for i, k in enumerate("xyz"):
        arr[k] = xyz[:, i]
    f_dc = (np.asarray(colors, np.float64).reshape(n, 3) - 0.5) / SH_C0
    op = np.clip(np.asarray(opacity, np.float64).reshape(n), 1e-6, 1 - 1e-6)
    for i in range(3):
        arr[f"f_dc_{i}"] = f_dc[:, i]
        arr[f"scale_{i}"] = np.log(scales[:, i])
    arr["opacity"] = np.log(op / (1 - op))
    arr["rot_0"] = 1.0
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
    header += "".join(f"property float {f}\n" for f in fields) + "end_header\n"
    atomic_write_bytes(path, header.encode("ascii") + arr.tobytes())
    return Path(path)


def _ply_header(path: Path) -> tuple[list[tuple[str, str]], int, str, int]:
    with open(path, "rb") as handle:
        head = handle.read(65536)
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply") or end < 0:
        raise SceneError(f"{path.name} is not a .ply file (no ply header); export it again")
    lines = head[:end].decode("ascii", "replace").splitlines()
    props: list[tuple[str, str]] = []
    count, fmt, element = 0, "", None
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            element = parts[1]
            if element == "vertex":
                count = int(parts[2])
        elif parts[0] == "property" and element == "vertex" and parts[1] != "list":
            props.append((parts[2], parts[1]))
    return props, count, fmt, end + len(b"end_header\n")


def is_gaussian_ply(path: str | Path) -> bool:
    path = Path(path)
    if path.suffix.lower() != ".ply":
        return False
    props, _, _, _ = _ply_header(path)
    names = {n for n, _ in props}
    return {"f_dc_0", "opacity"} <= names


def read_point_file(path: str | Path, n_surface: int = 20000, seed: int = 0) -> ScenePoints:
    """Scene points from a file: 3DGS .ply, hoisynth scene .json/.npz, or a mesh / point cloud
    (.ply, .obj, .npz with ``points`` (N, 3) and optional ``normals``, ``colors``, ``labels``
    + ``label_names``)."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene file {path} does not exist; give a .json, .npz, .ply or .obj path")
    suffix = path.suffix.lower()
    if suffix == ".json":
        return points_from_scene(load_scene(path), n_surface, seed)
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            keys = set(data.files)
            if "format" in keys:
                return points_from_scene(load_scene(path), n_surface, seed)
            if "points" not in keys:
                raise SceneError(
                    f"{path.name} has neither a hoisynth scene nor a 'points' (N, 3) array; "
                    "save points=..., or write the scene with Scene.save"
                )
            names = [str(s) for s in data["label_names"]] if "label_names" in keys else [UNLABELLED]
            label = data["labels"] if "labels" in keys else np.zeros(len(data["points"]))
            pts = ScenePoints(
                data["points"],
                label,
                names,
                normals=data["normals"] if "normals" in keys else None,
                colors=data["colors"] if "colors" in keys else None,
            )
        if pts.normals is None:
            pts.normals = estimate_normals(pts.xyz)
        return pts
    if suffix == ".ply" and is_gaussian_ply(path):
        return read_gaussian_ply(path)
    if suffix not in (".ply", ".obj", ".stl", ".off", ".glb", ".gltf"):
        raise SceneError(
            f"{path.name}: scene files are .json, .npz, .ply (mesh, points or 3DGS) or .obj"
        )
    import trimesh

    try:
        geom = trimesh.load(str(path), force=None, process=False)
    except Exception as exc:  # trimesh raises many kinds
        raise SceneError(
            f"trimesh cannot read {path.name} ({exc}); export it as .ply or .obj"
        ) from exc
    if isinstance(geom, trimesh.Scene):
        geom = geom.to_geometry() if hasattr(geom, "to_geometry") else geom.dump(concatenate=True)
    if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
        pts, face = trimesh.sample.sample_surface(geom, n_surface, seed=seed)
        return ScenePoints(pts, np.zeros(len(pts)), [UNLABELLED], normals=geom.face_normals[face])
    if isinstance(geom, (trimesh.PointCloud, trimesh.Trimesh)):
        xyz = np.asarray(geom.vertices)
        colors = None
        vc = getattr(getattr(geom, "visual", None), "vertex_colors", None)
        if vc is None and hasattr(geom, "colors") and len(geom.colors):
            vc = geom.colors
        if vc is not None and len(vc) == len(xyz):
            colors = np.asarray(vc, np.float32)[:, :3] / 255.0
        return ScenePoints(
            xyz, np.zeros(len(xyz)), [UNLABELLED], normals=estimate_normals(xyz), colors=colors
        )
    raise SceneError(f"{path.name} holds no mesh or points trimesh understands; export it as .ply")


def estimate_normals(xyz: np.ndarray, k: int = 16) -> np.ndarray:
    """(N, 3) unit normals: the smallest principal axis of each point's k nearest neighbours,
    oriented upward (+z) where ambiguous, as a camera above the table would see them."""
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz, np.float64)
    k = int(min(k, len(xyz)))
    if k < 3:
        return np.tile(np.array([0.0, 0.0, 1.0], np.float32), (len(xyz), 1))
    _, nb = cKDTree(xyz).query(xyz, k=k)
    local = xyz[nb] - xyz[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", local, local)
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, :, 0]
    normal *= np.where(normal[:, 2:3] < 0, -1.0, 1.0)
    return normal.astype(np.float32)


# ---------------------------------------------------------------------------- FPS
def farthest_point_sample(xyz: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    """Indices (k,) of a farthest point sample of xyz (N, 3), starting at index ``start``.

    Each step keeps every point's squared distance to the chosen set and picks the farthest:
    one vectorised update over N points per chosen point. k >= N returns every index.
    """
    x = np.ascontiguousarray(np.asarray(xyz, dtype=np.float32).reshape(-1, 3).T)  # (3, N)
    n = x.shape[1]
    if k >= n:
        return np.arange(n)
    idx = np.empty(k, dtype=np.int64)
    idx[0] = start
    dist = np.full(n, np.inf, dtype=np.float32)
    d = np.empty(n, dtype=np.float32)
    tmp = np.empty(n, dtype=np.float32)
    x0, x1, x2 = x
    # Coordinates as rows and preallocated buffers: ~4x faster than (N, 3) broadcasting.
    for i in range(1, k):
        j = idx[i - 1]
        np.subtract(x0, x0[j], out=tmp)
        np.multiply(tmp, tmp, out=d)
        np.subtract(x1, x1[j], out=tmp)
        tmp *= tmp
        d += tmp
        np.subtract(x2, x2[j], out=tmp)
        tmp *= tmp
        d += tmp
        np.minimum(dist, d, out=dist)
        idx[i] = int(dist.argmax())
    return idx


_FPS_CACHE: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()


def sample_scene_points(points: ScenePoints, k: int = 2048) -> ScenePoints:
    """FPS to k points, cached in memory by the points' fingerprint (64 entries)."""
    key = (points.fingerprint(), int(k))
    idx = _FPS_CACHE.get(key)
    if idx is None:
        idx = farthest_point_sample(points.xyz, k)
        _FPS_CACHE[key] = idx
        while len(_FPS_CACHE) > 64:
            _FPS_CACHE.popitem(last=False)
    else:
        _FPS_CACHE.move_to_end(key)
    return points.take(idx)
