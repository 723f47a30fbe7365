"""The object's trajectory when only its initial pose is known: static, then carried.

The object rests at its initial pose until a hand grasps it, then moves rigidly with the holding
hand (its pose fixed in the hand's wrist frame from the grasp frame) until that hand releases it,
and stays where it was let go. When a second hand grasps it while the first still holds it (a
handover), the newer grasp carries it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Hold", "carry_object"]

#: (side, grasp frame, release frame or None = held to the end)
Hold = tuple[str, int, "int | None"]


def carry_object(
    initial_rotation: np.ndarray,
    initial_position: np.ndarray,
    num_frames: int,
    holds: list[Hold],
    wrist_rotations: dict[str, np.ndarray],
    wrist_positions: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3, 3) rotations and (T, 3) positions of the object (object frame to world).

    Args:
        initial_rotation: (3, 3); initial_position: (3,).
        holds: the grasp intervals (side, start, end) ; end inclusive, None: to the last frame.
        wrist_rotations / wrist_positions: side -> (T, 3, 3) / (T, 3) of each holding hand.
    """
    rot = np.empty((num_frames, 3, 3))
    pos = np.empty((num_frames, 3))
    cur_r, cur_p = (
        np.asarray(initial_rotation, np.float64),
        np.asarray(initial_position, np.float64),
    )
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
