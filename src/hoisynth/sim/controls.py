"""Negative controls: motions that must fail in simulation (SR 0) if the metric means anything."""

from __future__ import annotations

import copy

import numpy as np

from hoisynth.data.sequence import HOISequence

__all__ = ["offset_hands", "open_hands"]


def offset_hands(seq: HOISequence, offset: tuple[float, float, float]) -> HOISequence:
    """A copy of ``seq`` with every hand translated by ``offset`` (metres) at every frame."""
    out = copy.deepcopy(seq)
    for track in out.hands.values():
        track.transl = (track.transl + np.asarray(offset, np.float32)[None]).astype(np.float32)
    return out


def open_hands(seq: HOISequence) -> HOISequence:
    """A copy of ``seq`` whose fingers stay flat (45-D finger pose zero) at every frame."""
    out = copy.deepcopy(seq)
    for track in out.hands.values():
        track.hand_pose = np.zeros_like(track.hand_pose)
    return out
