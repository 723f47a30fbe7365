"""The object's trajectory when only its initial pose is known: static, then carried.

The object rests at its initial pose until a hand grasps it, then moves rigidly with the hands
that hold it and stays where it was let go. Time is cut into segments at every grasp and
release; in a segment the set of holding hands is fixed, and the object keeps the pose relative
to them that it had at the segment's first frame (grasp completion, after alignment):

- ``mode="keypoints"`` (default): the rigid motion of the holders is the Kabsch fit between the
  holders' keypoints (all 21 of each holding hand, both hands of a two-hand hold together) at
  the segment's first frame and at frame t. With two hands this is the motion that fits both
  best (not one hand's frame), and 21 or 42 points average out keypoint noise the wrist frame
  alone keeps.
- ``mode="wrist"``: the earlier rule, the object fixed in the wrist frame of the newest grasp.

A handover is two segments with one overlap: the giver alone, both while both hold (re-anchored
at the receiver's grasp), the receiver alone from the giver's release.
"""

from __future__ import annotations

import numpy as np

from hoisynth.errors import HoisynthError

__all__ = ["Hold", "carry_object", "hold_segments", "rigid_motion"]

#: (side, grasp frame, release frame or None = held to the end)
Hold = tuple[str, int, "int | None"]


def rigid_motion(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with target ~ R @ source + t for (N, 3) corresponding points (least squares)."""
    a_mean, b_mean = source.mean(0), target.mean(0)
    u, _, vt = np.linalg.svd((source - a_mean).T @ (target - b_mean))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, b_mean - rot @ a_mean


def hold_segments(num_frames: int, holds: list[Hold]) -> list[tuple[int, int, tuple[str, ...]]]:
    """Maximal runs (first, last, holders) of frames with the same non-empty set of holders."""
    out: list[tuple[int, int, tuple[str, ...]]] = []
    prev: tuple[str, ...] = ()
    for t in range(num_frames):
        cur = tuple(sorted({s for s, g, r in holds if g <= t and (r is None or t <= r)}))
        if cur and cur == prev:
            out[-1] = (out[-1][0], t, cur)
        elif cur:
            out.append((t, t, cur))
        prev = cur
    return out


def carry_object(
    initial_rotation: np.ndarray,
    initial_position: np.ndarray,
    num_frames: int,
    holds: list[Hold],
    wrist_rotations: dict[str, np.ndarray],
    wrist_positions: dict[str, np.ndarray],
    keypoints: dict[str, np.ndarray] | None = None,
    mode: str = "keypoints",
) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) rotations and (T, 3) positions of the object (object frame to world).

    Args:
        initial_rotation: (3, 3); initial_position: (3,).
        holds: the grasp intervals (side, start, end); end inclusive, None: to the last frame.
        wrist_rotations / wrist_positions: side -> (T, 3, 3) / (T, 3) of each holding hand.
        keypoints: side -> (T, K, 3) keypoints of each holding hand (``mode="keypoints"``).
        mode: ``"keypoints"`` or ``"wrist"`` (see the module docstring).
    """
    if mode not in ("keypoints", "wrist"):
        raise HoisynthError(f"unknown carry mode {mode!r}; use 'keypoints' or 'wrist'")
    if mode == "keypoints" and keypoints is None:
        raise HoisynthError("carry mode 'keypoints' needs the holding hands' keypoints")
    rot = np.tile(np.asarray(initial_rotation, np.float64), (num_frames, 1, 1))
    pos = np.tile(np.asarray(initial_position, np.float64), (num_frames, 1))
    if mode == "wrist":
        return _carry_wrist(rot, pos, holds, wrist_rotations, wrist_positions)
    assert keypoints is not None
    prev_last, prev_holders = -2, ()
    for first, last, holders in hold_segments(num_frames, holds):
        common = [s for s in holders if s in prev_holders]
        if prev_last == first - 1 and common:  # the hands that go on holding carry it into
            a = np.concatenate([keypoints[s][first - 1] for s in common])  # the first frame
            b = np.concatenate([keypoints[s][first] for s in common])
            r, d = rigid_motion(a, b)
            rot[first], pos[first] = r @ rot[first - 1], r @ pos[first - 1] + d
        prev_last, prev_holders = last, holders
        r0, p0 = rot[first].copy(), pos[first].copy()  # the pose when this set of holders took it
        pts = np.concatenate([keypoints[s][first : last + 1] for s in holders], axis=1)
        for t in range(first + 1, last + 1):
            r, d = rigid_motion(pts[0], pts[t - first])
            rot[t], pos[t] = r @ r0, r @ p0 + d
        rot[last + 1 :], pos[last + 1 :] = rot[last], pos[last]  # let go: it stays there
    return rot, pos


def _carry_wrist(
    rot: np.ndarray,
    pos: np.ndarray,
    holds: list[Hold],
    wrist_rotations: dict[str, np.ndarray],
    wrist_positions: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """The earlier rule: fixed in the wrist frame of the newest grasp."""
    num_frames = len(rot)
    cur_r, cur_p = rot[0].copy(), pos[0].copy()
    holder: tuple[str, int] | None = None
    rel_r = rel_p = None
    for t in range(num_frames):
        active = [(g, s) for s, g, r in holds if g <= t and (r is None or t <= r)]
        newest = max(active) if active else None
        if newest is not None and (holder is None or (newest[1], newest[0]) != holder):
            g, s = newest
            wr, wp = wrist_rotations[s][t], wrist_positions[s][t]
            rel_r, rel_p = wr.T @ cur_r, wr.T @ (cur_p - wp)
            holder = (s, g)
        elif newest is None:
            holder = None
        if holder is not None:
            s = holder[0]
            cur_r = wrist_rotations[s][t] @ rel_r
            cur_p = wrist_positions[s][t] + wrist_rotations[s][t] @ rel_p
        rot[t], pos[t] = cur_r, cur_p
    return rot, pos
