"""Hand-keypoint layouts of trackers, mapped to hoisynth's 21 keypoints.

hoisynth's order (:data:`hoisynth.hands.model_data.KEYPOINT_NAMES`): the wrist, then thumb,
index, middle, ring and pinky, each from its base joint to its tip. A layout names, for each of
those 21 keypoints, which column of the tracker's array holds it:

- ``"openhand"`` (alias ``"hoisynth"``): hoisynth's own order, 21 keypoints.
- ``"mediapipe"``: MediaPipe Hands' 21 landmarks (wrist; thumb CMC, MCP, IP, tip; index MCP,
  PIP, DIP, tip; middle; ring; pinky). The same order as hoisynth's: the identity map.
- ``"mano"``: MANO's 16 skeleton joints in MANO's order (wrist; index, middle, pinky, ring,
  thumb, three each) followed by the five tips thumb, index, middle, ring, pinky (the order
  smplx-style code appends them).
- ``"arkit"``: an ARKit / visionOS-style 25-joint skeleton with metacarpals: wrist; thumb
  knuckle, intermediate base, intermediate tip, tip; then for index, middle, ring and little
  finger: metacarpal, knuckle, intermediate base, intermediate tip, tip. The four finger
  metacarpals have no counterpart in hoisynth and are dropped.

Joint definitions differ a little between trackers (a MediaPipe MCP is not exactly where a MANO
joint sits); the hand fit's robust loss absorbs a few millimetres of such offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hoisynth.errors import HoisynthError
from hoisynth.hands.model_data import KEYPOINT_NAMES

__all__ = ["LAYOUTS", "KeypointLayout", "get_layout", "to_hoisynth"]


@dataclass(frozen=True)
class KeypointLayout:
    """A tracker's keypoint order.

    Attributes:
        name: the layout's name.
        num_keypoints: K, the tracker's number of keypoints per hand.
        source: (21,) for each hoisynth keypoint, the tracker column that holds it.
    """

    name: str
    num_keypoints: int
    source: tuple[int, ...]


def _mano_order() -> tuple[int, ...]:
    # MANO skeleton columns: 0 wrist, 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb;
    # tips 16 thumb, 17 index, 18 middle, 19 ring, 20 pinky.
    thumb, index, middle, pinky, ring = (13, 14, 15), (1, 2, 3), (4, 5, 6), (7, 8, 9), (10, 11, 12)
    return (0, *thumb, 16, *index, 17, *middle, 18, *ring, 19, *pinky, 20)


def _arkit_order() -> tuple[int, ...]:
    # 0 wrist; 1-4 thumb (knuckle, base, tip-joint, tip); then 5 columns per finger starting
    # with its metacarpal (dropped).
    fingers = [tuple(range(5 + 5 * f + 1, 5 + 5 * f + 5)) for f in range(4)]
    return (0, 1, 2, 3, 4, *[c for cols in fingers for c in cols])


LAYOUTS: dict[str, KeypointLayout] = {
    "openhand": KeypointLayout("openhand", 21, tuple(range(21))),
    "hoisynth": KeypointLayout("hoisynth", 21, tuple(range(21))),
    "mediapipe": KeypointLayout("mediapipe", 21, tuple(range(21))),
    "mano": KeypointLayout("mano", 21, _mano_order()),
    "arkit": KeypointLayout("arkit", 25, _arkit_order()),
}
assert all(len(lay.source) == len(KEYPOINT_NAMES) for lay in LAYOUTS.values())


def get_layout(name: str) -> KeypointLayout:
    """The layout called ``name``, else a one-line error listing the known ones."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise HoisynthError(
            f"unknown keypoint layout {name!r}; use one of {', '.join(sorted(LAYOUTS))}"
        ) from None


def to_hoisynth(values: np.ndarray, layout: KeypointLayout) -> np.ndarray:
    """Reorder a tracker's (..., K, ...) array along axis 1 (the keypoint axis) to hoisynth's 21.

    Args:
        values: (T, K) or (T, K, 3) array in the tracker's order.
        layout: the tracker's layout (K must match).
    """
    return np.take(np.asarray(values), np.asarray(layout.source), axis=1)
