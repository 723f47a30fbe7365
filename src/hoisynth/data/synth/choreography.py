"""Action scripts: where the object goes and which hand holds it, over time.

A :class:`Choreography` is the kinematic plan of one synthetic sequence, before any hand is
posed: the object's world trajectory, and for each hand the intervals during which it holds the
object. It is built from an action class, the active hand(s) and random timing variation, in a
table-top scene:

- world frame z-up, table top at z = 0, the person sits at negative y facing +y;
- the object's frame has its base centre at the origin, so a placed object has z = 0;
- places people reach for (mouth, in front of the eyes, to someone on the left/right at chest or
  shoulder height) are fixed points of :class:`Scene`, jittered per sequence.

Timing uses minimum-jerk segments (``trajectory.py``), with per-sequence random durations and
amplitudes, so the same text has several motions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from hoisynth.data.synth.trajectory import PoseTrack

#: Action classes of the synthetic dataset (at least the 8 the data issue asks for).
ACTIONS: tuple[str, ...] = (
    "lift_place",
    "pick_place_repeat",
    "pass",
    "handover",
    "inspect",
    "drink",
    "pour",
    "shake",
)

IDENTITY = Rotation.identity()


@dataclass(frozen=True)
class Scene:
    """Fixed places of the table-top scene (metres, world frame)."""

    mouth: tuple[float, float, float] = (0.0, -0.30, 0.42)
    eyes_front: tuple[float, float, float] = (0.0, -0.10, 0.36)
    handover_chest: float = 0.25
    handover_shoulder: float = 0.42
    handover_x: float = 0.45
    handover_y: float = 0.05
    center_lift: tuple[float, float, float] = (0.0, -0.08, 0.22)


@dataclass
class HoldInterval:
    """A hand holds the object rigidly from ``start`` to ``end`` seconds."""

    side: str
    start: float
    end: float


@dataclass
class StepLabel:
    """One step of the action plan, for text generation: verb, hand(s), place (or None)."""

    verb: str
    hand: str
    place: str | None = None


@dataclass
class Choreography:
    """The plan of one sequence (times in seconds).

    Attributes:
        action: action class, one of :data:`ACTIONS`.
        active_hands: ``"right"``, ``"left"`` or ``"both"``.
        object_track: world pose of the object frame over time.
        holds: intervals during which each hand is attached to the object.
        grasp_time: end of the grasping stage (first attachment).
        duration: total length.
        steps: the ordered plan, for texts.
    """

    action: str
    active_hands: str
    object_track: PoseTrack
    holds: list[HoldInterval]
    grasp_time: float
    duration: float
    steps: list[StepLabel] = field(default_factory=list)
    details: dict[str, str] = field(default_factory=dict)

    def holds_of(self, side: str) -> list[HoldInterval]:
        return [h for h in self.holds if h.side == side]


def other(side: str) -> str:
    return "left" if side == "right" else "right"


def _sign(side: str) -> float:
    return 1.0 if side == "right" else -1.0


class _Builder:
    """Accumulates object keyframes and holds with a running clock."""

    def __init__(self, start: np.ndarray, rng: np.random.Generator, grasp_time: float) -> None:
        self.rng = rng
        self.track = PoseTrack().add(0.0, start, IDENTITY)
        self.t = grasp_time
        self.track.hold(self.t)
        self.holds: list[HoldInterval] = []
        self.steps: list[StepLabel] = []

    def jitter(self, scale: float) -> np.ndarray:
        return self.rng.normal(0.0, scale, size=3)

    def dur(self, low: float, high: float) -> float:
        return float(self.rng.uniform(low, high))

    def move(self, position, rotation: Rotation | None = None, duration: float = 1.0) -> None:  # noqa: ANN001
        rot = self.track.last.rotation if rotation is None else rotation
        self.t += duration
        self.track.add(self.t, np.asarray(position, float), rot)

    def wait(self, duration: float) -> None:
        self.t += duration
        self.track.hold(self.t)

    @property
    def position(self) -> np.ndarray:
        return self.track.last.position.copy()


def plan_choreography(
    action: str,
    active_hands: str,
    start_position: np.ndarray,
    object_height: float,
    rng: np.random.Generator,
    *,
    scene: Scene | None = None,
) -> Choreography:
    """Plan an action for ``active_hands`` ("right", "left" or "both").

    ``start_position`` is the object's base centre on the table; ``object_height`` (m) sets how
    high lifts go so the object clears the table. For "pass" the active hand is the one that
    picks the object up; the other hand receives it (``active_hands`` must not be "both").
    """
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}")
    if active_hands not in ("right", "left", "both"):
        raise ValueError(f"active_hands must be right, left or both, got {active_hands!r}")
    if action == "pass" and active_hands == "both":
        raise ValueError("the pass action moves the object between hands: give the first hand")
    scene = scene or Scene()
    grasp_time = float(rng.uniform(1.3, 2.2))
    b = _Builder(np.asarray(start_position, float), rng, grasp_time)
    holders = ["right", "left"] if active_hands == "both" else [active_hands]
    lift = max(0.10, 0.6 * object_height) + rng.uniform(0.0, 0.08)
    base = b.position
    details: dict[str, str] = {}
    first = holders[0]
    s = _sign(first) if active_hands != "both" else 0.0

    def lift_up(height: float = lift) -> None:
        b.move(base + np.array([0.0, -0.03, height]) + b.jitter(0.01), duration=b.dur(0.7, 1.1))

    def put_down(at: np.ndarray | None = None) -> None:
        target = base if at is None else at
        above = target + np.array([0.0, 0.0, 0.03])
        b.move(above, IDENTITY, duration=b.dur(0.7, 1.1))
        b.move(target, IDENTITY, duration=b.dur(0.3, 0.5))

    b.wait(b.dur(0.05, 0.15))  # hold still a moment after closing the fingers
    if action == "lift_place":
        b.steps.append(StepLabel("lift", active_hands))
        lift_up()
        b.wait(b.dur(0.3, 0.9))
        put_down()
        b.steps.append(StepLabel("place", active_hands, "table"))
    elif action == "pick_place_repeat":
        reps = 2
        details["repetitions"] = str(reps)
        for _ in range(reps):
            lift_up(lift * rng.uniform(0.7, 1.0))
            b.wait(b.dur(0.1, 0.3))
            put_down()
            b.wait(b.dur(0.1, 0.3))
        b.steps.append(StepLabel("pick_place_repeat", active_hands, "table"))
    elif action == "handover":
        side_to = str(rng.choice(["left", "right"]))
        height_name = str(rng.choice(["chest", "shoulder"]))
        z = scene.handover_chest if height_name == "chest" else scene.handover_shoulder
        target = np.array([_sign(side_to) * scene.handover_x, scene.handover_y, z]) + b.jitter(0.02)
        details.update(direction=side_to, height=height_name)
        b.steps.append(StepLabel("lift", active_hands))
        lift_up()
        b.move(target, duration=b.dur(1.0, 1.4))
        b.wait(b.dur(0.5, 1.0))
        b.steps.append(StepLabel("handover", active_hands, f"{side_to}_{height_name}"))
        put_down()
        b.steps.append(StepLabel("place", active_hands, "table"))
    elif action == "inspect":
        b.steps.append(StepLabel("lift", active_hands))
        lift_up()
        eyes = np.array(scene.eyes_front) + b.jitter(0.02)
        b.move(eyes, duration=b.dur(0.8, 1.1))
        yaw = rng.uniform(0.6, 1.1) * rng.choice([-1.0, 1.0])
        tilt = rng.uniform(0.3, 0.6)
        b.move(eyes, Rotation.from_euler("zx", [yaw, tilt]), duration=b.dur(0.8, 1.1))
        b.move(eyes, Rotation.from_euler("zx", [-0.5 * yaw, -0.5 * tilt]), duration=b.dur(0.8, 1.1))
        b.move(eyes, IDENTITY, duration=b.dur(0.5, 0.8))
        b.steps.append(StepLabel("inspect", active_hands))
        put_down()
        b.steps.append(StepLabel("place", active_hands, "table"))
    elif action == "drink":
        b.steps.append(StepLabel("lift", active_hands))
        lift_up()
        mouth = np.array(scene.mouth) + b.jitter(0.015)
        mouth[2] -= object_height * 0.6
        mouth[0] += 0.03 * s
        b.move(mouth, duration=b.dur(0.9, 1.2))
        tilt = rng.uniform(0.7, 1.1)
        b.move(mouth, Rotation.from_euler("x", tilt), duration=b.dur(0.5, 0.8))
        b.wait(b.dur(0.4, 0.9))
        b.move(mouth, IDENTITY, duration=b.dur(0.5, 0.7))
        b.steps.append(StepLabel("drink", active_hands))
        put_down()
        b.steps.append(StepLabel("place", active_hands, "table"))
    elif action == "pour":
        b.steps.append(StepLabel("lift", active_hands))
        lift_up()
        direction = -s if s != 0 else float(rng.choice([-1.0, 1.0]))
        spot = base + np.array([0.05 * s, -0.02, lift + 0.05]) + b.jitter(0.01)
        b.move(spot, duration=b.dur(0.5, 0.8))
        angle = rng.uniform(1.2, 1.9) * direction
        b.move(spot, Rotation.from_euler("y", angle), duration=b.dur(0.8, 1.1))
        b.wait(b.dur(0.4, 0.9))
        b.move(spot, IDENTITY, duration=b.dur(0.7, 1.0))
        b.steps.append(StepLabel("pour", active_hands))
        put_down()
        b.steps.append(StepLabel("place", active_hands, "table"))
    elif action == "shake":
        b.steps.append(StepLabel("lift", active_hands))
        lift_up(lift + 0.05)
        centre = b.position
        amplitude = rng.uniform(0.03, 0.06)
        axis = np.array([0.0, 0.0, 1.0]) if rng.random() < 0.6 else np.array([1.0, 0.0, 0.0])
        half_period = 1.0 / (2.0 * rng.uniform(2.0, 3.0))
        for k in range(int(rng.integers(3, 6)) * 2):
            b.move(centre + (1 if k % 2 == 0 else -1) * amplitude * axis, duration=half_period)
        b.move(centre, duration=half_period)
        b.steps.append(StepLabel("shake", active_hands))
        put_down()
        b.steps.append(StepLabel("place", active_hands, "table"))
    elif action == "pass":
        receiver = other(first)
        b.steps.append(StepLabel("pick_up", first))
        centre = np.array(scene.center_lift) + b.jitter(0.02)
        centre[0] = 0.5 * (base[0] + centre[0])
        b.move(centre, duration=b.dur(0.9, 1.2))
        handoff_start = b.t + b.dur(0.6, 0.9)  # receiver closes its grasp at this time
        release = handoff_start + b.dur(0.2, 0.4)
        b.wait(release - b.t + 0.05)
        new_place = base.copy()
        new_place[0] = _sign(receiver) * rng.uniform(0.08, 0.18)
        b.steps.append(StepLabel("pass", f"{first}->{receiver}"))
        put_down(new_place)
        b.steps.append(StepLabel("place", receiver, "table"))
        first_hold = HoldInterval(first, grasp_time, release)
        second_hold = HoldInterval(receiver, handoff_start, b.t)
        b.holds = [first_hold, second_hold]
    if action != "pass":
        b.holds = [HoldInterval(h, grasp_time, b.t) for h in holders]
    duration = b.t + float(rng.uniform(0.9, 1.3))  # release and retreat
    b.track.hold(duration)
    return Choreography(
        action=action,
        active_hands=active_hands,
        object_track=b.track,
        holds=b.holds,
        grasp_time=grasp_time,
        duration=duration,
        steps=b.steps,
        details=details,
    )
