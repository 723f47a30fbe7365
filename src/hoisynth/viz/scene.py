"""Turn a :class:`~hoisynth.data.sequence.HOISequence` into per-frame meshes for the renderer.

The sequence world is z-up (metres, table top at z = 0, the person at negative y facing +y);
:func:`hoisynth.viz.render.render_meshes` is y-up. :func:`to_render_coords` maps
``(x, y, z) -> (x, z, -y)``, so the renderer's ``"front"`` camera (on its +z axis) sits on the
person's side of the table looking toward +y, ``"side"`` looks from +x and ``"top"`` from above.

:func:`build_scene` poses the hands for all frames in one batched call, places the object and
measures the union bounding box of everything over all frames, which the video code uses to
keep the camera fixed. Hand vertices within ``contact_threshold`` of the object surface
(penetrating ones included) are found per drawn frame. :func:`frame_meshes` then gives the
render list of one frame: a checkered table quad (and, for a sequence made in a scene, the
scene's parts: wall, shelves, boxes), optional drop shadows, the object and the hands, with the
contact faces in their own colour.

The renderer colours whole meshes, not vertices, so contact highlighting splits each hand
mesh into its contact faces (any vertex in contact) and the rest, drawn as two meshes in the
same z-buffer; shadows are the meshes flattened onto the table (light straight from above).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hoisynth.errors import HoisynthError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.base import HandModel
from hoisynth.viz.render import SKIN_RGB, MeshSpec

if TYPE_CHECKING:  # not imported at run time: viz must not pull the data stack early
    from hoisynth.data.sequence import HOISequence

#: Renderer coordinates from z-up world coordinates: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

OBJECT_RGB = (0.30, 0.52, 0.85)
HAND_RGB = tuple(SKIN_RGB)
CONTACT_RGB = (0.90, 0.22, 0.20)
# the renderer's Lambert shading darkens a table seen at a grazing angle; start near white
TABLE_RGB = (0.99, 0.99, 0.99)
TABLE_ALT_RGB = (0.91, 0.91, 0.92)
SHADOW_RGB = (0.62, 0.62, 0.64)
#: A scene's parts (wall, shelves, boxes; ``metadata["scene"]``).
SCENE_RGB = (0.80, 0.77, 0.72)

#: Table top drawn slightly below z = 0 so object bases resting on it do not z-fight with it.
TABLE_Z = -0.0008
SHADOW_Z = -0.0004
TABLE_TILE_M = 0.05


class SceneError(HoisynthError):
    """A sequence cannot be turned into render meshes (hand model, empty mesh, frames)."""


def to_render_coords(points: np.ndarray) -> np.ndarray:
    """Map (..., 3) z-up world points (metres) to the renderer's y-up frame (same units)."""
    return np.asarray(points, dtype=np.float64) @ Z_UP_TO_Y_UP.T


@dataclass
class SceneFrames:
    """Everything needed to draw any frame of a sequence, in z-up world coordinates.

    Attributes:
        object_vertices: (T, V, 3) object vertices per frame (metres).
        object_faces: (F, 3) object faces.
        object_local: (V, 3) object vertices in the object frame.
        object_rotations: (T, 3, 3) object-to-world rotations; object_transl: (T, 3).
        hand_vertices: side -> (T, Vh, 3) posed hand vertices (present hands only).
        hand_faces: side -> (Fh, 3) hand faces.
        bounds: (2, 3) min/max corner of the union box of object and hands over all frames.
        fps: frames per second of the sequence.
        frame_ids: (T,) frame numbers in the source sequence.
        contact_threshold: hand-object distance (metres) that counts as contact.
        grasp_frame: ``labels["grasp_frame"]`` of the sequence (source numbering), or None.
        text: a description of the motion (first ``simple`` text), or "".
    """

    object_vertices: np.ndarray
    object_faces: np.ndarray
    object_local: np.ndarray
    object_rotations: np.ndarray
    object_transl: np.ndarray
    hand_vertices: dict[str, np.ndarray]
    hand_faces: dict[str, np.ndarray]
    bounds: np.ndarray
    fps: float
    frame_ids: np.ndarray
    contact_threshold: float = CONTACT_DISTANCE_M
    grasp_frame: int | None = None
    text: str = ""
    _table: list[MeshSpec] = field(default_factory=list, repr=False)
    #: the scene's parts but the table (world frame), from ``metadata["scene"]``; None: none
    scene_parts: tuple[np.ndarray, np.ndarray] | None = None
    _contacts: dict[tuple[str, int], np.ndarray] = field(default_factory=dict, repr=False)
    _mesh: ObjectMesh | None = field(default=None, repr=False)

    @property
    def num_frames(self) -> int:
        return int(self.object_vertices.shape[0])

    def render_bounds(self) -> np.ndarray:
        """(2, 3) union box in renderer coordinates (for ``render_meshes(bounds=...)``)."""
        corners = to_render_coords(self.bounds)
        return np.stack([corners.min(0), corners.max(0)])

    def table(self) -> list[MeshSpec]:
        """The table meshes under this scene (renderer coordinates; built once)."""
        if not self._table:
            self._table = table_meshes(self.bounds)
        return self._table

    def contacts(self, side: str, t: int) -> np.ndarray:
        """(Vh,) bool contact flags of hand ``side`` at frame ``t`` (computed once, cached)."""
        key = (side, int(t))
        if key not in self._contacts:
            if self._mesh is None:  # one search tree for all frames
                self._mesh = ObjectMesh(self.object_local, self.object_faces, name="render")
            self._contacts[key] = hand_contacts(
                self.hand_vertices[side][t : t + 1],
                self._mesh,
                self.object_rotations[t : t + 1],
                self.object_transl[t : t + 1],
                self.contact_threshold,
            )[0]
        return self._contacts[key]


def _default_hand_model(seq_model: str) -> HandModel:
    """The sequence's own hand model (MANO from ``$HOISYNTH_MANO_DIR``)."""
    from hoisynth import hands

    return hands.create(seq_model, flat_hand_mean=True)


def hand_contacts(
    hand_vertices: np.ndarray,
    mesh: ObjectMesh,
    object_rotations: np.ndarray,
    object_transl: np.ndarray,
    threshold: float = CONTACT_DISTANCE_M,
) -> np.ndarray:
    """(T, Vh) bool: hand vertices within ``threshold`` metres of the object, or inside it.

    Args:
        hand_vertices: (T, Vh, 3) world positions.
        mesh: the object in its own frame (any closed mesh; not re-validated).
        object_rotations: (T, 3, 3) object-to-world rotations; object_transl: (T, 3).
        threshold: contact distance in metres.
    """
    # Query in the object frame, where the mesh (and its search tree) stays fixed.
    local = np.einsum(
        "tji,tvj->tvi", object_rotations, hand_vertices - object_transl[:, None, :]
    ).reshape(-1, 3)
    out = np.zeros(local.shape[0], dtype=bool)
    lo = np.asarray(mesh.vertices).min(0) - threshold
    hi = np.asarray(mesh.vertices).max(0) + threshold
    near = np.all((local >= lo) & (local <= hi), axis=1)  # cheap box test before the exact one
    if near.any():
        out[near] = mesh.signed_distance(local[near]) < threshold
    return out.reshape(hand_vertices.shape[:2])


def build_scene(
    seq: HOISequence,
    hand_model: HandModel | None = None,
    *,
    contact_threshold: float = CONTACT_DISTANCE_M,
    frames: Sequence[int] | np.ndarray | None = None,
) -> SceneFrames:
    """Pose the hands and place the object for frames of ``seq``.

    Args:
        seq: a validated :class:`~hoisynth.data.sequence.HOISequence`.
        hand_model: the hand model of the sequence (default: OpenHand for ``"openhand"``
            sequences).
        contact_threshold: hand-object distance (metres) below which a hand vertex is in contact.
        frames: frame indices to keep (default all).

    Returns:
        A :class:`SceneFrames` with the selected frames (``grasp_frame`` stays in the original
        numbering).
    """
    import torch

    if hand_model is None:
        hand_model = _default_hand_model(seq.hand_model)
    index = np.arange(seq.num_frames) if frames is None else np.asarray(frames, dtype=np.int64)
    if index.ndim != 1 or index.size == 0:
        raise SceneError("frames must be a non-empty 1-D list of frame indices; pick some frames")
    if index.min() < 0 or index.max() >= seq.num_frames:
        raise SceneError(
            f"frame indices must be in [0, {seq.num_frames}); got {index.min()}..{index.max()}"
        )
    mesh = seq.object_mesh_trimesh()
    obj_v = np.asarray(mesh.vertices, dtype=np.float64)
    obj_f = np.asarray(mesh.faces, dtype=np.int64)
    if len(obj_v) == 0 or len(obj_f) == 0:
        raise SceneError("the sequence's object mesh has no triangles; embed a triangle mesh")
    rots = seq.object_rotations()[index]
    transl = np.asarray(seq.object_transl, dtype=np.float64)[index]
    obj_world = np.einsum("tij,vj->tvi", rots, obj_v) + transl[:, None, :]

    with torch.no_grad():
        outputs = seq.hand_outputs(hand_model, frames=index)
    hand_v: dict[str, np.ndarray] = {}
    hand_f: dict[str, np.ndarray] = {}
    for side, out in outputs.items():
        hand_v[side] = out.vertices.detach().cpu().double().numpy()
        hand_f[side] = np.asarray(out.faces.detach().cpu().numpy(), dtype=np.int64)

    pts = [obj_world.reshape(-1, 3)] + [v.reshape(-1, 3) for v in hand_v.values()]
    allp = np.concatenate(pts)
    bounds = np.stack([allp.min(0), allp.max(0)])
    bounds[0, 2] = min(bounds[0, 2], 0.0)  # always show where the table is
    grasp = seq.labels.get("grasp_frame") if isinstance(seq.labels, dict) else None
    simple = seq.texts.get("simple") if isinstance(seq.texts, dict) else None
    parts = scene_box_mesh((seq.metadata or {}).get("scene"))
    return SceneFrames(
        object_vertices=obj_world,
        object_faces=obj_f,
        object_local=obj_v,
        object_rotations=rots,
        object_transl=transl,
        hand_vertices=hand_v,
        hand_faces=hand_f,
        bounds=bounds,
        fps=float(seq.fps),
        frame_ids=index,
        contact_threshold=float(contact_threshold),
        grasp_frame=int(grasp) if isinstance(grasp, int) else None,
        text=simple[0] if simple else "",
        scene_parts=None if parts is None else (parts[0].astype(np.float64), parts[1]),
    )


#: The 6 outward quads of a box whose corner (i, j, k) in {0, 1}^3 (- / + half size along
#: x, y, z) is number 4 i + 2 j + k.
_BOX_QUADS = ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3))


def scene_box_mesh(scene: Any) -> tuple[np.ndarray, np.ndarray, list[str]] | None:
    """(vertices (36 P, 3), faces (12 P, 3), labels) of a scene dict's parts (``Scene.to_dict``:
    ``center``, ``half_size``, ``yaw`` about z) other than the table, every triangle with its own
    three vertices; None when there is no such part."""
    if not isinstance(scene, dict):
        return None
    parts = [p for p in scene.get("parts", []) if str(p.get("label")) != "table"]
    if not parts:
        return None
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    verts = []
    for part in parts:
        yaw = float(part.get("yaw", 0.0))
        c, sn = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        corners = (signs * np.asarray(part["half_size"], float)) @ rot.T + part["center"]
        for a, b, cc, d in _BOX_QUADS:
            verts.extend(corners[[a, b, cc, a, cc, d]])
    v = np.asarray(verts, np.float32)
    faces = np.arange(len(v), dtype=np.int64).reshape(-1, 3)
    return v, faces, [str(p.get("label")) for p in parts]


def table_meshes(bounds: np.ndarray, margin: float | None = None) -> list[MeshSpec]:
    """A checkered table quad at z = 0 under ``bounds`` (world (2, 3) box), in render coords.

    The quad is tessellated into tiles of :data:`TABLE_TILE_M` (the renderer drops a triangle
    whose vertex is behind the camera, so big triangles could vanish whole), alternating two
    greys for a sense of depth. ``margin`` (metres, default: the larger horizontal extent,
    at least 0.15 m) extends it past the box.
    """
    lo, hi = np.asarray(bounds, dtype=np.float64)
    ext = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    pad = max(ext, 0.15) if margin is None else float(margin)
    tile = TABLE_TILE_M
    # align tiles to a world grid so the checker does not crawl when bounds change
    x0, x1 = np.floor((lo[0] - pad) / tile) * tile, np.ceil((hi[0] + pad) / tile) * tile
    y0, y1 = np.floor((lo[1] - pad) / tile) * tile, np.ceil((hi[1] + pad) / tile) * tile
    nx, ny = max(1, round((x1 - x0) / tile)), max(1, round((y1 - y0) / tile))
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    verts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, TABLE_Z)], axis=1)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a = i * (ny + 1) + j
    b, c, d = a + (ny + 1), a + (ny + 1) + 1, a + 1
    quads = np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1)  # (cells, 2, 3)
    even = (i + j) % 2 == 0
    rv = to_render_coords(verts)
    return [
        (rv, quads[even].reshape(-1, 3), TABLE_RGB),
        (rv, quads[~even].reshape(-1, 3), TABLE_ALT_RGB),
    ]


def _shadow(verts: np.ndarray) -> np.ndarray:
    flat = verts.copy()
    flat[:, 2] = SHADOW_Z
    return flat


def faded(rgb: Sequence[float], amount: float) -> tuple[float, float, float]:
    """``rgb`` mixed with white: ``amount`` 1 keeps the colour, 0 gives white."""
    c = np.asarray(rgb, dtype=np.float64)
    a = float(np.clip(amount, 0.0, 1.0))
    mixed = a * c + (1.0 - a) * 1.0
    return (float(mixed[0]), float(mixed[1]), float(mixed[2]))


def frame_meshes(
    scene: SceneFrames,
    t: int,
    *,
    highlight_contacts: bool = True,
    shadows: bool = True,
    table: bool = True,
    tint: float = 1.0,
) -> list[MeshSpec]:
    """The render list of frame ``t`` (index into ``scene``), in renderer (y-up) coordinates.

    Args:
        scene: from :func:`build_scene`.
        t: frame index in ``0..scene.num_frames - 1``.
        highlight_contacts: draw hand faces touching the object in :data:`CONTACT_RGB`.
        shadows: add flattened dark copies of object and hands on the table.
        table: include the table quad.
        tint: colour saturation in [0, 1] (1 = full colour, lower = mixed toward white); used for
            time colour-coding.

    Returns:
        list of ``(vertices (V, 3), faces (F, 3), rgb)`` for :func:`render_meshes`.
    """
    if not 0 <= t < scene.num_frames:
        raise SceneError(f"frame {t} is outside 0..{scene.num_frames - 1}; pick a valid frame")
    meshes: list[MeshSpec] = []
    if table:
        meshes.extend(scene.table())
        if scene.scene_parts is not None:  # drawn with the table: what stands on it
            v, f = scene.scene_parts
            meshes.append((to_render_coords(v), f, faded(SCENE_RGB, tint)))
    obj = scene.object_vertices[t]
    if shadows:
        meshes.append((to_render_coords(_shadow(obj)), scene.object_faces, SHADOW_RGB))
        for side, verts in scene.hand_vertices.items():
            flat = to_render_coords(_shadow(verts[t]))
            meshes.append((flat, scene.hand_faces[side], SHADOW_RGB))
    meshes.append((to_render_coords(obj), scene.object_faces, faded(OBJECT_RGB, tint)))
    for side, verts in scene.hand_vertices.items():
        v = to_render_coords(verts[t])
        faces = scene.hand_faces[side]
        if highlight_contacts:
            touching = scene.contacts(side, t)[faces].any(axis=1)
            if touching.any():
                meshes.append((v, faces[touching], faded(CONTACT_RGB, tint)))
            faces = faces[~touching]
        meshes.append((v, faces, faded(HAND_RGB, tint)))
    return meshes
