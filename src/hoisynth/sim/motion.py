"""What the robot side needs from a ``HOISequence``: keypoints, wrist frames, object track, mesh.

:func:`human_motion` poses the sequence's hands with its own hand model (``hoisynth.hands.create``)
and picks the hands to simulate: every present hand that comes within ``near`` (3 cm) of the object
surface at some frame (handovers name one hand but use both). A sequence with no such hand is
still returned (``sides`` empty); it fails every trial.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoisynth.data.sequence import HOISequence
from hoisynth.errors import HoisynthError

__all__ = ["HumanMotion", "human_motion", "load_sequence"]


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

    if seq.object_vertices is None:
        seq.embed_object_mesh()
    if not seq.present_sides:
        raise HoisynthError("the sequence has no hand; simulate a sequence with at least one hand")
    hand = create(seq.hand_model, mano_dir)
    outs = seq.hand_outputs(hand, keypoints_only=True)
    keypoints, wrist = {}, {}
    for side, out in outs.items():
        keypoints[side] = out.joints.detach().double().numpy()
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
    )
    if sides is not None:
        motion.sides = [s for s in sides if s in keypoints]
        return motion
    mesh = trimesh.Trimesh(verts, faces, process=False)
    frames = np.arange(0, motion.num_frames, 2)
    for side, kp in keypoints.items():
        local = motion.object_points_local(kp)[frames].reshape(-1, 3)
        _, dist, _ = trimesh.proximity.closest_point(mesh, local)
        if float(dist.min()) < near:
            motion.sides.append(side)
    return motion
