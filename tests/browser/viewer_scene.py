"""Small hand-object scenes for the viewer tests (built in the test, no data files).

:func:`reach_sequence` makes a T-frame sequence: the right hand (OpenHand) reaches toward a
built-in object from the person's side (-y), its palm stops ``gap`` metres short of the surface
for the last quarter of the frames (so those frames have contacts when ``gap < 5 mm``), and the
object and hand lift together at the end. The left hand rests open on the table, far away.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch

from hoisynth.data.objects import builtin_object
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.openhand import OpenHand, openhand_pose


@lru_cache(maxsize=1)
def hand_model() -> OpenHand:
    return OpenHand(flat_hand_mean=True)


def _forward(orient: np.ndarray, pose: np.ndarray, transl: np.ndarray, side: str) -> np.ndarray:
    f = torch.float32
    with torch.no_grad():
        out = hand_model()(
            torch.as_tensor(orient, dtype=f)[None],
            torch.as_tensor(pose, dtype=f)[None],
            torch.as_tensor(transl, dtype=f)[None],
            side=side,
        )
    return out.vertices[0].double().numpy()


def _touch_offset(
    verts: np.ndarray, mesh: ObjectMesh, direction: np.ndarray, gap: float
) -> np.ndarray:
    """Translation along ``direction`` that brings ``verts`` to ``gap`` metres of ``mesh``."""
    lo = 0.0
    for _ in range(200):  # sphere tracing: the closest distance is 1-Lipschitz in the offset
        d = mesh.signed_distance(verts + lo * direction).min()
        if d - gap < 1e-5:
            break
        lo += d - gap
    return lo * direction


def reach_sequence(
    num_frames: int = 24,
    object_name: str = "cylinder_medium",
    gap: float = 0.0015,
    pose: str = "relaxed",
    lateral: float = 0.0,
    fps: float = 30.0,
    text: str = "reach for the cylinder with the right hand",
) -> HOISequence:
    """See the module docstring; ``lateral`` shifts the approach path along x (metres)."""
    obj = builtin_object(object_name)
    mesh = obj.to_object_mesh()
    height = float(mesh.bounds[1, 2])
    t = num_frames
    contact_start = int(round(0.75 * t)) - 2
    lift_start = t - max(2, t // 8)

    # Right hand: canonical OpenHand frame has fingers +x, palm +y, thumb +z: palm faces the
    # object from the person's side with no wrist rotation.
    r_orient = np.zeros(3)
    r_pose = openhand_pose(pose, "right")
    rest = _forward(r_orient, r_pose, np.zeros(3), "right")
    centre = 0.5 * (rest.min(0) + rest.max(0))
    start = np.array([lateral - centre[0], -0.16 - centre[1], 0.55 * height - centre[2]])
    touch = start + _touch_offset(rest + start, mesh, np.array([0.0, 1.0, 0.0]), gap)

    s = np.clip(np.arange(t) / max(contact_start, 1), 0.0, 1.0)
    s = s * s * (3 - 2 * s)  # smoothstep: eases in and out like a reach
    r_transl = start[None] * (1 - s[:, None]) + touch[None] * s[:, None]
    lift = np.clip((np.arange(t) - lift_start) / max(t - 1 - lift_start, 1), 0, 1) * 0.03
    r_transl[:, 2] += lift
    obj_transl = np.zeros((t, 3))
    obj_transl[:, 2] = lift

    l_pose = openhand_pose("flat", "left")
    # Left hand: palm down (rotate the +y palm normal to -z), resting on the table at +x.
    l_orient = np.array([-np.pi / 2, 0.0, 0.0])
    l_rest = _forward(l_orient, l_pose, np.zeros(3), "left")
    l_transl = np.array([0.22 - l_rest[:, 0].mean(), -0.12 - l_rest[:, 1].mean(), 0.004])
    l_transl[2] -= l_rest[:, 2].min()

    return HOISequence(
        fps=fps,
        object_name=object_name,
        object_transl=obj_transl,
        object_orient=np.zeros((t, 3)),
        hands={
            "right": HandTrack(
                global_orient=np.tile(r_orient, (t, 1)),
                hand_pose=np.tile(r_pose, (t, 1)),
                transl=r_transl,
            ),
            "left": HandTrack(
                global_orient=np.tile(l_orient, (t, 1)),
                hand_pose=np.tile(l_pose, (t, 1)),
                transl=np.tile(l_transl, (t, 1)),
            ),
        },
        object_vertices=np.asarray(obj.mesh.vertices),
        object_faces=np.asarray(obj.mesh.faces),
        texts={"simple": [text], "detailed": [], "grasp": []},
        labels={"action": "reach", "active_hands": "right", "object_family": obj.family},
    )


def contact_frames(seq: HOISequence, threshold: float = 0.005) -> np.ndarray:
    """(T,) int: hand vertices within ``threshold`` of the object per frame (exact mesh)."""
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh())
    outs = seq.hand_outputs(hand_model())
    rot = seq.object_rotations()
    counts = np.zeros(seq.num_frames, dtype=np.int64)
    for out in outs.values():
        v = out.vertices.detach().double().numpy() - seq.object_transl[:, None, :]
        local = np.einsum("tji,tvj->tvi", rot, v)
        counts += (mesh.signed_distance(local) < threshold).sum(axis=1)
    return counts
