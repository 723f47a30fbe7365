"""What the robot side needs from a ``HOISequence``: keypoints, wrist frames, object track, mesh.

:func:`human_motion` poses the sequence's hands with its own hand model (``hoisynth.hands.create``)
and picks the hands to simulate: every present hand that comes within ``near`` (3 cm) of the object
surface at some frame (handovers name one hand but use both). A sequence with no such hand is
still returned (``sides`` empty); it fails every trial.

It also measures the human contacts the retargeting copies (:class:`FingerContacts`): per frame
and finger, the skin of the finger's distal segment (mesh vertices skinned mostly to the distal
joint) closest to the object surface, the surface point it is closest to and the surface normal
there. Keypoints alone do not say where a finger touches: a fingertip keypoint sits inside the
finger, 1 to 1.5 cm from the pad, and the closest surface point to it can be on another face
(a thumb on a cylinder's side whose tip keypoint is nearer the top face).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hoisynth.data.sequence import HOISequence
from hoisynth.errors import HoisynthError

if TYPE_CHECKING:
    import trimesh

__all__ = ["FingerContacts", "HumanMotion", "human_motion", "load_sequence"]

#: Finger order of :class:`FingerContacts` (the fingertip keypoints are 4, 8, 12, 16, 20).
FINGER_ORDER: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")


@dataclass
class FingerContacts:
    """Where one hand's distal finger segments are closest to the object (T frames, 5 fingers).

    Attributes:
        distance: (T, 5) skin-to-surface distance (metres; negative inside; inf when far).
        point: (T, 5, 3) closest surface point, object frame.
        normal: (T, 5, 3) outward surface normal there, object frame.
    """

    distance: np.ndarray
    point: np.ndarray
    normal: np.ndarray

    def scaled(self, scale: float) -> FingerContacts:
        return FingerContacts(self.distance * scale, self.point * scale, self.normal)


@dataclass
class HumanMotion:
    """A sequence's hands and object as float64 arrays, in world metres (z-up, table at z=0).

    Attributes:
        fps: frames per second.
        keypoints: side -> (T, 21, 3) hand keypoints (OpenHand/MANO order).
        wrist_rot: side -> (T, 3, 3) wrist frames (hand frame to world).
        object_pos: (T, 3) object translation; object_rot: (T, 3, 3) object rotation.
        vertices: (V, 3) object mesh in the object frame; faces: (F, 3).
        sides: the hands to simulate (see the module docstring).
        action: the sequence's action label (or "").
        contacts: side -> :class:`FingerContacts` of every present hand (None: not measured).
        object_name: the sequence's object name.
        parts: convex collision parts of the object (object frame), or None for its hull
            (:func:`hoisynth.sim.decompose.collision_parts`).
        finger_bend: side -> (T, 5) per finger (:data:`FINGER_ORDER`), the summed rotation angle
            of its three joints away from the flat hand (radians; 0 for an opened hand), or None.
    """

    fps: float
    keypoints: dict[str, np.ndarray]
    wrist_rot: dict[str, np.ndarray]
    object_pos: np.ndarray
    object_rot: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    sides: list[str]
    action: str = ""
    contacts: dict[str, FingerContacts] | None = None
    object_name: str = ""
    parts: list[np.ndarray] | None = None
    finger_bend: dict[str, np.ndarray] | None = None

    @property
    def num_frames(self) -> int:
        return int(self.object_pos.shape[0])

    def scaled(self, scale: float) -> HumanMotion:
        """The same motion with every length times ``scale`` about the world origin."""
        return HumanMotion(
            fps=self.fps,
            keypoints={s: k * scale for s, k in self.keypoints.items()},
            wrist_rot=self.wrist_rot,
            object_pos=self.object_pos * scale,
            object_rot=self.object_rot,
            vertices=self.vertices * scale,
            faces=self.faces,
            sides=list(self.sides),
            action=self.action,
            contacts=None
            if self.contacts is None
            else {k: c.scaled(scale) for k, c in self.contacts.items()},
            object_name=self.object_name,
            parts=None if self.parts is None else [p * scale for p in self.parts],
            finger_bend=self.finger_bend,
        )

    def object_points_local(self, points: np.ndarray) -> np.ndarray:
        """(T, ..., 3) world points to the object frame of their frame."""
        rel = points - self.object_pos.reshape((-1,) + (1,) * (points.ndim - 2) + (3,))
        return np.einsum("tji,t...j->t...i", self.object_rot, rel)


def load_sequence(path: str | Path) -> HOISequence:
    """Load a ``HOISequence`` file, refusing a missing path in one line."""
    p = Path(path)
    if not p.is_file():
        raise HoisynthError(f"{p}: no such sequence file; pass a HOISequence .npz")
    return HOISequence.load(p)


def human_motion(
    seq: HOISequence,
    near: float = 0.03,
    mano_dir: str | None = None,
    sides: list[str] | None = None,
) -> HumanMotion:
    """Keypoints, wrist frames and the object of ``seq`` (see :class:`HumanMotion`).

    ``sides`` fixes the simulated hands instead of choosing them by distance (negative controls
    keep the hands of the unmodified motion).
    """
    import torch
    import trimesh

    from hoisynth.geometry import rotations
    from hoisynth.hands import create
    from hoisynth.sim.decompose import collision_parts

    if seq.object_vertices is None:
        seq.embed_object_mesh()
    if not seq.present_sides:
        raise HoisynthError("the sequence has no hand; simulate a sequence with at least one hand")
    hand = create(seq.hand_model, mano_dir)
    outs = seq.hand_outputs(hand)
    keypoints, wrist, skin = {}, {}, {}
    for side, out in outs.items():
        keypoints[side] = out.joints.detach().double().numpy()
        skin[side] = out.vertices.detach().double().numpy()
        aa = torch.from_numpy(np.asarray(seq.hands[side].global_orient, np.float64))
        wrist[side] = rotations.axis_angle_to_matrix(aa).numpy()
    verts = np.asarray(seq.object_vertices, np.float64)
    faces = np.asarray(seq.object_faces, np.int64)
    motion = HumanMotion(
        fps=float(seq.fps),
        keypoints=keypoints,
        wrist_rot=wrist,
        object_pos=np.asarray(seq.object_transl, np.float64),
        object_rot=seq.object_rotations(),
        vertices=verts,
        faces=faces,
        sides=[],
        action=str(seq.labels.get("action", "")),
        object_name=str(seq.object_name or ""),
        parts=collision_parts(str(seq.object_name or ""), verts, faces),
        finger_bend={side: _finger_bend(seq.hands[side].hand_pose) for side in outs},
    )
    mesh = trimesh.Trimesh(verts, faces, process=False)
    motion.contacts = {
        side: _finger_contacts(motion, mesh, skin[side], hand.model_data(side).skin_weights)
        for side in skin
    }
    if sides is not None:
        motion.sides = [s for s in sides if s in keypoints]
        return motion
    frames = np.arange(0, motion.num_frames, 2)
    for side, kp in keypoints.items():
        local = motion.object_points_local(kp)[frames].reshape(-1, 3)
        _, dist, _ = trimesh.proximity.closest_point(mesh, local)
        if float(dist.min()) < near:
            motion.sides.append(side)
    return motion


def _finger_bend(hand_pose: np.ndarray) -> np.ndarray:
    """(T, 5) summed joint rotation angle per finger of a (T, 45) pose relative to the flat hand."""
    from hoisynth.hands.openhand.skeleton import FINGER_JOINTS

    pose = np.asarray(hand_pose, np.float64).reshape(-1, 15, 3)
    angle = np.linalg.norm(pose, axis=2)  # (T, 15): skeleton joints 1..15
    return np.stack([angle[:, [j - 1 for j in FINGER_JOINTS[f]]].sum(1) for f in FINGER_ORDER], 1)


def _finger_contacts(
    motion: HumanMotion,
    mesh: trimesh.Trimesh,
    vertices: np.ndarray,
    weights: np.ndarray,
    reach: float = 0.03,
    per_finger: int = 16,
) -> FingerContacts:
    """:class:`FingerContacts` of one hand from its skinned mesh ``vertices`` (T, V, 3)."""
    from hoisynth.hands.openhand.skeleton import FINGER_JOINTS

    T = vertices.shape[0]
    ids = []
    for finger in FINGER_ORDER:
        w = np.asarray(weights)[:, FINGER_JOINTS[finger][2]]
        sel = np.nonzero(w > 0.5)[0]
        if sel.size < 5:
            sel = np.argsort(-w)[:20]
        ids.append(sel[np.linspace(0, sel.size - 1, min(per_finger, sel.size)).astype(int)])
    counts = [len(i) for i in ids]
    pts = motion.object_points_local(vertices[:, np.concatenate(ids)])  # (T, N, 3)
    flat = pts.reshape(-1, 3)
    center = mesh.bounding_sphere.primitive.center
    radius = float(mesh.bounding_sphere.primitive.radius) + reach
    cand = np.linalg.norm(flat - center, axis=1) < radius
    dist = np.full(flat.shape[0], np.inf)
    point = np.zeros_like(flat)
    normal = np.zeros_like(flat)
    if cand.any():  # libigl's AABB tree: ~20x faster than trimesh's closest_point here
        import igl

        sd, tri, cp = igl.signed_distance(
            np.ascontiguousarray(flat[cand]), np.asarray(mesh.vertices, np.float64),
            np.asarray(mesh.faces, np.int64),
        )[:3]  # fmt: skip
        dist[cand], point[cand], normal[cand] = sd, cp, mesh.face_normals[tri]
    dist, point, normal = (a.reshape((T, -1) + a.shape[1:]) for a in (dist, point, normal))
    out_d = np.zeros((T, 5))
    out_p = np.zeros((T, 5, 3))
    out_n = np.zeros((T, 5, 3))
    start = 0
    t = np.arange(T)
    for k, n in enumerate(counts):
        block = dist[:, start : start + n]
        best = start + block.argmin(axis=1)
        out_d[:, k] = dist[t, best]
        out_p[:, k] = point[t, best]
        out_n[:, k] = normal[t, best]
        start += n
    return FingerContacts(out_d, out_p, out_n)
