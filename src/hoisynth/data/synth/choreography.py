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

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from hoisynth.data.actions import ACTION_CLASSES
from hoisynth.data.synth.trajectory import PoseTrack

#: Action classes of the synthetic dataset: the 8 the data issue asks for, plus moving the
#: object to another spot and turning it over (sentences name them; the paraphrase set has them).
#: The classes captions are written for and read back (:mod:`hoisynth.data.actions`), in their
#: order (the generator draws from this tuple).
ACTIONS: tuple[str, ...] = ACTION_CLASSES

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
        self.grasp_time = grasp_time
        self.t = grasp_time
        self.track.hold(self.t)
        self.holds: list[HoldInterval] = []
        self.steps: list[StepLabel] = []

    def jitter(self, scale: float) -> np.ndarray:
        return self.rng.normal(0.0, scale, size=3)

    def dur(self, low: float, high: float) -> float:
        return float(self.rng.uniform(low, high))

    def move(
        self, position: np.ndarray, rotation: Rotation | None = None, duration: float = 1.0
    ) -> None:
        rot = self.track.last.rotation if rotation is None else rotation
        self.t += duration
        self.track.add(self.t, np.asarray(position, float), rot)

    def wait(self, duration: float) -> None:
        self.t += duration
        self.track.hold(self.t)

    @property
    def position(self) -> np.ndarray:
        return self.track.last.position.copy()


class _Plan(_Builder):
    """A builder that knows the action's hands, scene and heights (what every planner needs)."""

    def __init__(
        self,
        start: np.ndarray,
        rng: np.random.Generator,
        grasp_time: float,
        *,
        active_hands: str,
        object_height: float,
        scene: Scene,
    ) -> None:
        super().__init__(start, rng, grasp_time)
        self.active_hands = active_hands
        self.object_height = object_height
        self.scene = scene
        self.base = self.position
        self.lift = max(0.10, 0.6 * object_height) + rng.uniform(0.0, 0.08)
        self.first = "right" if active_hands == "both" else active_hands
        #: +1 right hand, -1 left hand, 0 both (which way the holding hand's side lies).
        self.sign = _sign(active_hands) if active_hands != "both" else 0.0
        self.details: dict[str, str] = {}
        self.holds_override: list[HoldInterval] | None = None

    def step(self, verb: str, place: str | None = None, hand: str | None = None) -> None:
        self.steps.append(StepLabel(verb, hand or self.active_hands, place))

    def lift_up(self, height: float | None = None) -> None:
        height = self.lift if height is None else height
        up = self.base + np.array([0.0, -0.03, height]) + self.jitter(0.01)
        self.move(up, duration=self.dur(0.6, 0.9))

    def put_down(self, at: np.ndarray | None = None, rotation: Rotation = IDENTITY) -> None:
        """Lower the object onto the table (carefully: the last 3 cm are slow)."""
        target = self.base if at is None else np.asarray(at, float)
        above = target + np.array([0.0, 0.0, 0.03])
        self.move(above, rotation, duration=self.dur(0.8, 1.2))
        self.move(target, rotation, duration=self.dur(0.35, 0.55))


def _lift_act_place(act: Callable[[_Plan], None], verb: str) -> Callable[[_Plan], None]:
    """The common shape: lift the object, do ``act``, put it back where it was."""

    def plan(p: _Plan) -> None:
        p.step("lift")
        act(p)
        p.step(verb)
        p.put_down()
        p.step("place", "table")

    return plan


def _plan_lift_place(p: _Plan) -> None:
    p.step("lift")
    p.lift_up()
    p.wait(p.dur(0.3, 0.9))
    p.put_down()
    p.step("place", "table")


def _plan_repeat(p: _Plan) -> None:
    reps = 2
    p.details["repetitions"] = str(reps)
    for _ in range(reps):
        p.lift_up(p.lift * p.rng.uniform(0.7, 1.0))
        p.wait(p.dur(0.1, 0.3))
        p.put_down()
        p.wait(p.dur(0.1, 0.3))
    p.step("pick_place_repeat", "table")


def _plan_handover(p: _Plan) -> None:
    side_to = str(p.rng.choice(["left", "right"]))
    height_name = str(p.rng.choice(["chest", "shoulder"]))
    sc = p.scene
    z = sc.handover_chest if height_name == "chest" else sc.handover_shoulder
    target = np.array([_sign(side_to) * sc.handover_x, sc.handover_y, z]) + p.jitter(0.02)
    p.details.update(direction=side_to, height=height_name)
    p.step("lift")
    p.lift_up()
    p.move(target, duration=p.dur(1.0, 1.4))
    p.wait(p.dur(0.5, 1.0))
    p.step("handover", f"{side_to}_{height_name}")
    p.put_down()
    p.step("place", "table")


def _act_inspect(p: _Plan) -> None:
    p.lift_up()
    eyes = np.array(p.scene.eyes_front) + p.jitter(0.02)
    p.move(eyes, duration=p.dur(0.8, 1.1))
    yaw = p.rng.uniform(0.6, 1.1) * p.rng.choice([-1.0, 1.0])
    tilt = p.rng.uniform(0.3, 0.6)
    p.move(eyes, Rotation.from_euler("zx", [yaw, tilt]), duration=p.dur(0.8, 1.1))
    p.move(eyes, Rotation.from_euler("zx", [-0.5 * yaw, -0.5 * tilt]), duration=p.dur(0.8, 1.1))
    p.move(eyes, IDENTITY, duration=p.dur(0.5, 0.8))


def _act_drink(p: _Plan) -> None:
    p.lift_up()
    mouth = np.array(p.scene.mouth) + p.jitter(0.015)
    mouth[2] -= p.object_height * 0.6
    mouth[0] += 0.03 * p.sign
    p.move(mouth, duration=p.dur(0.9, 1.2))
    # Tipping the cup towards the mouth is slower than setting it upright again.
    p.move(mouth, Rotation.from_euler("x", p.rng.uniform(0.7, 1.1)), duration=p.dur(0.7, 1.0))
    p.wait(p.dur(0.4, 0.9))
    p.move(mouth, IDENTITY, duration=p.dur(0.4, 0.6))


def _act_pour(p: _Plan) -> None:
    p.lift_up()
    direction = -p.sign if p.sign != 0 else float(p.rng.choice([-1.0, 1.0]))
    spot = p.base + np.array([0.05 * p.sign, -0.02, p.lift + 0.05]) + p.jitter(0.01)
    p.move(spot, duration=p.dur(0.5, 0.8))
    # A careful, slow tilt while pouring; a quick return upright once done.
    angle = p.rng.uniform(1.2, 1.9) * direction
    p.move(spot, Rotation.from_euler("y", angle), duration=p.dur(1.1, 1.5))
    p.wait(p.dur(0.4, 0.9))
    p.move(spot, IDENTITY, duration=p.dur(0.5, 0.7))


def _act_shake(p: _Plan) -> None:
    p.lift_up(p.lift + 0.05)
    centre = p.position
    amplitude = p.rng.uniform(0.03, 0.06)
    axis = np.array([0.0, 0.0, 1.0]) if p.rng.random() < 0.6 else np.array([1.0, 0.0, 0.0])
    half_period = 1.0 / (2.0 * p.rng.uniform(2.0, 3.0))
    for k in range(int(p.rng.integers(3, 6)) * 2):
        p.move(centre + (1 if k % 2 == 0 else -1) * amplitude * axis, duration=half_period)
    p.move(centre, duration=half_period)


#: Where "move" takes the object, relative to the table's centre line (person's left is -x).
_MOVE_TARGETS: dict[str, tuple[float, float]] = {
    "table_left": (-0.22, 0.04),
    "table_right": (0.22, 0.04),
    "table_front": (0.0, -0.10),
    "table_back": (0.0, 0.20),
}


def _plan_move(p: _Plan) -> None:
    """Carry the object low over the table to another spot and set it down there."""
    key = str(p.rng.choice([*_MOVE_TARGETS, "new_place"]))
    if key == "new_place":
        angle = p.rng.uniform(0.0, 2.0 * np.pi)
        offset = p.rng.uniform(0.14, 0.22) * np.array([np.cos(angle), np.sin(angle), 0.0])
        target = p.base + offset
    else:
        x, y = _MOVE_TARGETS[key]
        target = np.array([x, y, 0.0]) + p.jitter(0.015) * np.array([1.0, 1.0, 0.0])
    target[2] = 0.0
    p.details["target"] = key
    p.step("lift")
    carry = p.rng.uniform(0.05, 0.09) + 0.2 * p.object_height
    p.lift_up(carry)
    mid = 0.5 * (p.position + target) + np.array([0.0, 0.0, carry + 0.02])
    p.move(mid, duration=p.dur(0.5, 0.8))
    p.put_down(at=target)
    p.step("move", key)


def _plan_turn_over(p: _Plan) -> None:
    """Lift the object high, roll it upside down, hold it there, roll it back, put it down.

    One hand rolls it about the forearm (y) axis, two hands about the axis through both hands
    (x). It is set down upright again: a hand still holding an object that is set down upside
    down would be under it, inside the table (every grasp whose hand reaches above the
    object's top). The roll over is slower than the roll back.
    """
    p.step("lift")
    p.lift_up(max(p.lift, 1.1 * p.object_height + 0.08))
    axis = "x" if p.active_hands == "both" else "y"
    roll = np.pi * (p.sign if p.sign != 0 else float(p.rng.choice([-1.0, 1.0])))
    # Keyframes at 1/2 and 0.95 of the roll: slerp takes the short way, so a whole pi would
    # leave the direction to rounding.
    half = Rotation.from_euler(axis, 0.5 * roll)
    over = Rotation.from_euler(axis, 0.95 * roll)
    p.move(p.position + np.array([0.0, 0.0, 0.02]), half, duration=p.dur(0.6, 0.9))
    p.move(p.position, over, duration=p.dur(0.6, 0.9))
    p.wait(p.dur(0.3, 0.6))
    p.move(p.position, half, duration=p.dur(0.35, 0.5))
    p.move(p.position, IDENTITY, duration=p.dur(0.35, 0.5))
    p.step("turn_over")
    p.put_down()
    p.step("place", "table")


def _plan_pass(p: _Plan) -> None:
    first = p.first
    receiver = other(first)
    p.step("pick_up", hand=first)
    centre = np.array(p.scene.center_lift) + p.jitter(0.02)
    centre[0] = 0.5 * (p.base[0] + centre[0])
    p.move(centre, duration=p.dur(0.9, 1.2))
    handoff_start = p.t + p.dur(0.6, 0.9)  # receiver closes its grasp at this time
    release = handoff_start + p.dur(0.2, 0.4)
    p.wait(release - p.t + 0.05)
    new_place = p.base.copy()
    new_place[0] = _sign(receiver) * p.rng.uniform(0.08, 0.18)
    p.step("pass", hand=f"{first}->{receiver}")
    p.put_down(new_place)
    p.step("place", "table", hand=receiver)
    p.holds_override = [
        HoldInterval(first, p.grasp_time, release),
        HoldInterval(receiver, handoff_start, p.t),
    ]


#: One planner per action class: it appends object keyframes, plan steps and details.
_PLANNERS: dict[str, Callable[[_Plan], None]] = {
    "lift_place": _plan_lift_place,
    "pick_place_repeat": _plan_repeat,
    "pass": _plan_pass,
    "handover": _plan_handover,
    "inspect": _lift_act_place(_act_inspect, "inspect"),
    "drink": _lift_act_place(_act_drink, "drink"),
    "pour": _lift_act_place(_act_pour, "pour"),
    "shake": _lift_act_place(_act_shake, "shake"),
    "move": _plan_move,
    "turn_over": _plan_turn_over,
}
assert set(_PLANNERS) == set(ACTIONS)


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
    grasp_time = float(rng.uniform(1.3, 2.2))
    p = _Plan(
        np.asarray(start_position, float),
        rng,
        grasp_time,
        active_hands=active_hands,
        object_height=object_height,
        scene=scene or Scene(),
    )
    p.wait(p.dur(0.05, 0.15))  # hold still a moment after closing the fingers
    _PLANNERS[action](p)
    holders = ["right", "left"] if active_hands == "both" else [active_hands]
    holds = p.holds_override or [HoldInterval(h, grasp_time, p.t) for h in holders]
    duration = p.t + float(rng.uniform(0.8, 1.1))  # release and retreat
    p.track.hold(duration)
    return Choreography(
        action=action,
        active_hands=active_hands,
        object_track=p.track,
        holds=holds,
        grasp_time=grasp_time,
        duration=duration,
        steps=p.steps,
        details=p.details,
    )
