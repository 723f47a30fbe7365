"""Smooth keyframe trajectories for the synthetic dataset.

Motions are built from keyframes (time, position, rotation) joined by minimum-jerk segments:
between two keyframes the progress is ``s(u) = 10u^3 - 15u^4 + 6u^5`` (Flash & Hogan 1985), which
starts and ends with zero velocity and acceleration, like a person's reach. Rotations follow the
same progress along the shortest arc (slerp). Everything here is numpy; times are in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


def minimum_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress ``s(u)`` for ``u`` in [0, 1] (clipped outside)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass
class Keyframe:
    """A pose at a time: ``position`` (3,) metres, ``rotation`` a scipy Rotation."""

    time: float
    position: np.ndarray
    rotation: Rotation


@dataclass
class PoseTrack:
    """A piecewise minimum-jerk trajectory through keyframes, sampled on a frame grid.

    Keyframes must be added in increasing time. Before the first keyframe the pose holds the first
    keyframe; after the last it holds the last.
    """

    keyframes: list[Keyframe] = field(default_factory=list)

    def add(self, time: float, position: np.ndarray, rotation: Rotation) -> PoseTrack:
        if self.keyframes and time < self.keyframes[-1].time - 1e-9:
            raise ValueError(f"keyframe at t={time:.3f}s is before the previous one")
        self.keyframes.append(Keyframe(float(time), np.asarray(position, float), rotation))
        return self

    def hold(self, until: float) -> PoseTrack:
        """Stay at the last pose until ``until`` seconds."""
        last = self.keyframes[-1]
        return self.add(until, last.position, last.rotation)

    @property
    def end_time(self) -> float:
        return self.keyframes[-1].time if self.keyframes else 0.0

    @property
    def last(self) -> Keyframe:
        return self.keyframes[-1]

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, Rotation]:
        """Positions (N, 3) and rotations (N,) at ``times`` (N,) seconds."""
        if not self.keyframes:
            raise ValueError("cannot sample an empty track")
        times = np.asarray(times, float)
        key_t = np.array([k.time for k in self.keyframes])
        positions = np.empty((len(times), 3))
        quats = np.empty((len(times), 4))
        seg = np.clip(np.searchsorted(key_t, times, side="right") - 1, 0, len(key_t) - 1)
        for i, (t, k) in enumerate(zip(times, seg, strict=True)):
            a = self.keyframes[k]
            if k + 1 >= len(self.keyframes) or t <= a.time:
                positions[i] = a.position
                quats[i] = a.rotation.as_quat()
                continue
            b = self.keyframes[k + 1]
            span = b.time - a.time
            s = float(minimum_jerk(np.array((t - a.time) / span))) if span > 0 else 1.0
            positions[i] = (1 - s) * a.position + s * b.position
            relative = (a.rotation.inv() * b.rotation).as_rotvec()
            quats[i] = (a.rotation * Rotation.from_rotvec(s * relative)).as_quat()
        return positions, Rotation.from_quat(quats)


@dataclass
class ScalarTrack:
    """A piecewise minimum-jerk scalar (e.g. finger closure from 0 = open to 1 = grasp)."""

    times: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)

    def add(self, time: float, value: float) -> ScalarTrack:
        if self.times and time < self.times[-1] - 1e-9:
            raise ValueError(f"key at t={time:.3f}s is before the previous one")
        self.times.append(float(time))
        self.values.append(float(value))
        return self

    def sample(self, times: np.ndarray) -> np.ndarray:
        key_t = np.asarray(self.times)
        key_v = np.asarray(self.values)
        times = np.asarray(times, float)
        seg = np.clip(np.searchsorted(key_t, times, side="right") - 1, 0, len(key_t) - 1)
        out = key_v[seg].astype(float)
        nxt = np.minimum(seg + 1, len(key_t) - 1)
        span = key_t[nxt] - key_t[seg]
        moving = (nxt > seg) & (span > 0) & (times > key_t[seg])
        u = np.where(moving, (times - key_t[seg]) / np.where(span > 0, span, 1.0), 0.0)
        s = minimum_jerk(u)
        out[moving] = (1 - s[moving]) * key_v[seg][moving] + s[moving] * key_v[nxt][moving]
        return out
