"""Contact-aware fingertip targets for retargeting.

Human fingertip keypoints sit 1 to 1.5 cm off the surface in a pad grasp (the keypoint is inside
the finger), and the robot's pads differ in size. Where a human finger's distal segment touches
the object (its skin within ``near`` of the surface, from :class:`~hoisynth.sim.motion.
FingerContacts`), the robot pad's target is the surface point the skin is closest to, pushed
``grip`` inward along the surface normal there, so that position control presses on the object
where the person did. Elsewhere the target is the human fingertip keypoint.

Without measured skin contacts (a motion built by hand) the distal keypoint segment (DIP to tip)
stands in for the skin, with ``near`` grown by half (the keypoints run inside the finger).
"""

from __future__ import annotations

import numpy as np

from hoisynth.sim.motion import HumanMotion

__all__ = ["contact_targets"]


def contact_targets(
    motion: HumanMotion,
    side: str,
    tip_keypoints: list[int],
    grip: float,
    near: float,
    samples: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """Fingertip targets for one hand.

    Args:
        motion: the (possibly world-scaled) motion.
        side: which hand.
        tip_keypoints: K fingertip keypoint indices (the DIP is the keypoint before each).
        grip: inward push of a snapped target (metres, same world as ``motion``).
        near: distance under which a finger counts as touching (metres).
        samples: points sampled along each distal segment.

    Returns:
        targets (T, K, 3) world positions and touching (T, K) bool.
    """
    import trimesh

    kp = motion.keypoints[side]
    tips = kp[:, tip_keypoints]
    if motion.contacts is not None and side in motion.contacts:
        c = motion.contacts[side]
        finger = [(4, 8, 12, 16, 20).index(k) for k in tip_keypoints]
        touching = c.distance[:, finger] < near
        local = c.point[:, finger] - grip * c.normal[:, finger]
        world = np.einsum("tij,tkj->tki", motion.object_rot, local) + motion.object_pos[:, None]
        return np.where(touching[..., None], world, tips), touching
    near = 1.5 * near  # keypoints run along the finger's axis, not its skin
    dips = kp[:, [i - 1 for i in tip_keypoints]]
    s = np.linspace(0.0, 1.0, samples)[None, None, :, None]
    seg = dips[:, :, None] + s * (tips - dips)[:, :, None]  # (T, K, S, 3)
    local = motion.object_points_local(seg)
    T, K = tips.shape[:2]
    mesh = trimesh.Trimesh(motion.vertices, motion.faces, process=False)
    # Only query points that can be near: inside the mesh's bounding sphere grown by `near`.
    center = mesh.bounding_sphere.primitive.center
    radius = float(mesh.bounding_sphere.primitive.radius) + near
    flat = local.reshape(-1, 3)
    cand = np.linalg.norm(flat - center, axis=1) < radius
    signed = np.full(flat.shape[0], np.inf)
    closest = np.zeros_like(flat)
    normal = np.zeros_like(flat)
    if cand.any():
        cp, dist, tri = trimesh.proximity.closest_point(mesh, flat[cand])
        nrm = mesh.face_normals[tri]
        inside = np.einsum("ij,ij->i", flat[cand] - cp, nrm) < 0
        signed[cand] = np.where(inside, -dist, dist)
        closest[cand], normal[cand] = cp, nrm
    signed = signed.reshape(T, K, samples)
    best = signed.argmin(axis=2)
    ti, ki = np.meshgrid(np.arange(T), np.arange(K), indexing="ij")
    touching = signed[ti, ki, best] < near
    snapped = (
        closest.reshape(T, K, samples, 3)[ti, ki, best]
        - grip * normal.reshape(T, K, samples, 3)[ti, ki, best]
    )
    world = np.einsum("tij,tkj->tki", motion.object_rot, snapped) + motion.object_pos[:, None]
    return np.where(touching[..., None], world, tips), touching
