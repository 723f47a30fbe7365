"""Functional checks of a motion: does the object move only when a hand holds it, do the hands
stay out of the table and of each other, does it end where the text says, and does it do the
named action in ways an action recognizer cannot fake.

Per sequence, on every frame (world z-up, table top at z = 0, the person at negative y facing
+y, so their right is +x). A hand is *in contact* on a frame when at least
``contact_min_vertices`` (7, as :mod:`hoisynth.eval.physical`) of its vertices have a signed
distance <= ``contact_threshold_m`` (5 mm) to the object (the object's signed-distance grid,
:func:`hoisynth.refine.object_sdf`). The object's *speed* between two frames is the fastest
object vertex's displacement times the frame rate (so rotation counts).

Keys of :meth:`FunctionalMetrics.values` (NaN where a check does not apply):

- ``unsupported_moving_frames``: frame steps on which the object moves faster than
  ``still_speed_m_s`` (1 cm/s) while no hand is in contact on either frame of the step;
  ``unsupported_max_speed``: the fastest such step (m/s, 0 if none);
  ``unsupported_ok``: 1 when that speed is <= ``still_speed_m_s`` (the issue's "never moves
  > 1 cm/s without a hand");
- ``floating_frames``: frames with the object's lowest vertex more than ``lift_m`` (5 mm)
  above the table and no hand in contact;
- ``pre_contact_displacement_m``: the largest distance any object vertex has moved from frame 0
  before the first frame a hand is in contact (all frames if none is);
- ``join_jump_m``: the largest per-frame object step (fastest vertex, metres per frame) on the
  two steps around the stage join ``labels["grasp_frame"]``; ``max_object_step_m``: the largest
  on any step;
- ``table_penetration_mm`` (and ``right_``/``left_``): deepest hand vertex below the table over
  all frames, every present hand (idle ones too);
- ``hand_hand_penetration_mm``: deepest vertex of one hand inside the other, over all frames
  (see :func:`mesh_penetration_depth`: point-to-plane distance to the other hand's nearest
  vertex, its vertex normal giving the side);
- ``end_height_m``: the object's lowest vertex above the table on the last frame;
  ``put_down_ok``: when the text says the object is put down (:func:`says_put_down`), 1 if it
  ends within ``rest_tolerance_m`` (1 cm) of the table and still (last step <=
  ``still_speed_m_s``);
- action checks, by the action :func:`hoisynth.text.prompt.parse_prompt` reads:
  ``shake_oscillations`` (:func:`oscillation_count`, ``shake_ok`` >= ``shake_min_oscillations``),
  ``pour_tilt_deg`` (largest angle between the object's up axis and the world's,
  ``pour_ok`` in [``pour_min_tilt_deg``, ``pour_max_tilt_deg``]), ``handover_displacement_m``
  (largest object displacement from its start toward the side the text names, right +x, left -x,
  across +y; horizontal distance when none is named; ``handover_ok`` >= ``handover_min_m``),
  ``pass_ok`` (the hands' contact order, :func:`contact_order`: one hand holds first, the other
  takes over and holds last, and they are the ones the text names); ``action_check_ok`` is the
  one of these that applies.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from hoisynth.errors import EvaluationError
from hoisynth.geometry.contact import (
    CONTACT_DISTANCE_M,
    CONTACT_MIN_VERTICES,
    LIFT_M,
    STILL_SPEED_M_S,
)
from hoisynth.geometry.penetration import (
    hand_hand_depth,
    mesh_penetration_depth,
    vertex_normals,
)
from hoisynth.text.prompt import says_put_down

if TYPE_CHECKING:
    from hoisynth.geometry.sdf_grid import SDFGrid

__all__ = [
    "FUNCTIONAL_INFO",
    "FUNCTIONAL_KEYS",
    "FUNCTIONAL_TABLE",
    "FunctionalConfig",
    "FunctionalMetrics",
    "contact_order",
    "functional_metrics",
    "hand_hand_depth",
    "handover_direction",
    "mesh_penetration_depth",
    "oscillation_count",
    "pass_giver",
    "says_put_down",
    "vertex_normals",
]

#: The per-sequence keys, in report order.
FUNCTIONAL_KEYS: tuple[str, ...] = (
    "unsupported_moving_frames", "unsupported_max_speed", "unsupported_ok", "floating_frames",
    "pre_contact_displacement_m", "join_jump_m", "max_object_step_m", "table_penetration_mm",
    "right_table_penetration_mm", "left_table_penetration_mm", "hand_hand_penetration_mm",
    "end_height_m", "put_down_ok", "shake_oscillations", "shake_ok", "pour_tilt_deg", "pour_ok",
    "handover_displacement_m", "handover_ok", "pass_ok", "action_check_ok",
)  # fmt: skip


#: The columns of the benchmark's functional table.
FUNCTIONAL_TABLE: tuple[str, ...] = (
    "unsupported_ok", "unsupported_max_speed", "floating_frames", "pre_contact_displacement_m",
    "join_jump_m", "table_penetration_mm", "hand_hand_penetration_mm", "put_down_ok",
    "action_check_ok", "shake_ok", "pour_ok", "handover_ok", "pass_ok",
)  # fmt: skip

#: key -> (column label, unit, which way is better) for the report tables.
FUNCTIONAL_INFO: dict[str, tuple[str, str, str]] = {
    "unsupported_moving_frames": ("moved w/o hand", "frames", "lower"),
    "unsupported_max_speed": ("speed w/o hand", "m/s", "lower"),
    "unsupported_ok": ("held when moved", "ratio", "higher"),
    "floating_frames": ("floating", "frames", "lower"),
    "pre_contact_displacement_m": ("moved before contact", "m", "lower"),
    "join_jump_m": ("jump at join", "m/frame", "lower"),
    "max_object_step_m": ("max object step", "m/frame", "lower"),
    "table_penetration_mm": ("hand-table", "mm", "lower"),
    "right_table_penetration_mm": ("R hand-table", "mm", "lower"),
    "left_table_penetration_mm": ("L hand-table", "mm", "lower"),
    "hand_hand_penetration_mm": ("hand-hand", "mm", "lower"),
    "end_height_m": ("end height", "m", "lower"),
    "put_down_ok": ("put down", "ratio", "higher"),
    "shake_oscillations": ("shakes", "count", "higher"),
    "shake_ok": ("shake ok", "ratio", "higher"),
    "pour_tilt_deg": ("pour tilt", "deg", "higher"),
    "pour_ok": ("pour ok", "ratio", "higher"),
    "handover_displacement_m": ("hand-over shift", "m", "higher"),
    "handover_ok": ("hand-over ok", "ratio", "higher"),
    "pass_ok": ("pass order ok", "ratio", "higher"),
    "action_check_ok": ("action check", "ratio", "higher"),
}


@dataclass(frozen=True)
class FunctionalConfig:
    """Thresholds of :func:`functional_metrics` (metres, seconds, degrees)."""

    contact_threshold_m: float = CONTACT_DISTANCE_M
    contact_min_vertices: int = CONTACT_MIN_VERTICES
    still_speed_m_s: float = STILL_SPEED_M_S
    lift_m: float = LIFT_M
    rest_tolerance_m: float = 0.01
    shake_swing_m: float = 0.015
    shake_min_oscillations: int = 2
    pour_min_tilt_deg: float = 45.0
    pour_max_tilt_deg: float = 150.0
    handover_min_m: float = 0.10
    pass_min_lead_frames: int = 3


@dataclass
class FunctionalMetrics:
    """The checks of one sequence: ``values()`` (floats) and what they were computed from.

    Attributes:
        contact: side -> (T,) bool, the hand is in contact with the object.
        object_speed: (T - 1,) fastest object vertex speed per step (m/s).
        action: the action class read from the text (None: none / no text).
        pass_order: for a pass, ``"right->left"``, ``"left->right"``, ``"together"`` or
            ``"none"`` (see :func:`contact_order`).
    """

    metrics: dict[str, float]
    contact: dict[str, np.ndarray]
    object_speed: np.ndarray
    action: str | None = None
    pass_order: str | None = None
    notes: dict[str, str] = field(default_factory=dict)

    def values(self) -> dict[str, float]:
        return dict(self.metrics)


# ----------------------------------------------------------------------------------------------
# Text: what the sentence asks for beyond the action class
# ----------------------------------------------------------------------------------------------

_OWNER = r"(?:the|his|her|their|your|my|its)"


def handover_direction(text: str | None) -> str | None:
    """Where a hand-over goes: ``"right"`` / ``"left"`` (someone *on* or *to the* right/left,
    not a hand), ``"front"`` (across / opposite / the other side of the table) or None."""
    if not text:
        return None
    for m in re.finditer(
        rf"\b(?:on|to|at)\s+{_OWNER}\s+(right|left)\b(?!\s*-?\s*hand)", text, re.I
    ):
        return m.group(1).lower()
    if re.search(r"\b(?:across|opposite|other side of the table|in front of)\b", text, re.I):
        return "front"
    return None


def pass_giver(text: str | None) -> str | None:
    """The hand a pass starts in: "from the X hand" gives X; "to/into/over to the X (hand)"
    gives the other; else the first side named ("The left hand lifts it and ..."); None."""
    if not text:
        return None
    m = re.search(rf"\bfrom\s+(?:{_OWNER}\s+)?(right|left)\b", text, re.I)
    if m:
        return m.group(1).lower()
    m = re.search(
        rf"\b(?:to|into|over to|across to|over into)\s+(?:{_OWNER}\s+)?(?:other\s+)?(right|left)\b",
        text,
        re.I,
    )
    if m:
        return "left" if m.group(1).lower() == "right" else "right"
    m = re.search(r"\b(right|left)\b", text, re.I)
    return m.group(1).lower() if m else None


def oscillation_count(positions: np.ndarray, swing: float = 0.015) -> int:
    """Full back-and-forth cycles of a (T, 3) trajectory: per axis, the direction reversals of
    a zig-zag that only turns after moving ``swing`` metres back from its last extreme; the
    most reversals over the three axes, halved (rounded down). A lift-and-place is 0, a pick
    and place done twice 1, a shake of three cycles 2-3."""
    x = np.asarray(positions, np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise EvaluationError(f"positions must have shape (T, 3), got {x.shape}")
    best = 0
    for axis in range(3):
        s = x[:, axis]
        if len(s) < 2:
            continue
        reversals, direction = 0, 0
        lo = hi = extreme = s[0]
        for v in s[1:]:
            if direction == 0:  # not started: wait for the first swing either way
                lo, hi = min(lo, v), max(hi, v)
                if v - lo >= swing:
                    direction, extreme = 1, v
                elif hi - v >= swing:
                    direction, extreme = -1, v
            elif direction * (v - extreme) > 0:
                extreme = v  # on in the same direction
            elif abs(v - extreme) >= swing:
                reversals += 1
                direction, extreme = -direction, v
        best = max(best, reversals)
    return best // 2


def contact_order(contact: dict[str, np.ndarray], min_lead: int = 3) -> str:
    """Who holds first in a two-hand motion: ``"right->left"`` when the right hand's contact
    starts at least ``min_lead`` frames before the left's and ends before it (the left takes
    over and holds last), ``"left->right"`` likewise, ``"together"`` when both start within
    ``min_lead`` frames or one holds throughout, ``"one"`` when only one hand touches, ``"none"``
    when neither does."""
    spans = {}
    for side in ("right", "left"):
        c = np.asarray(contact.get(side, np.zeros(0, bool)), bool)
        if c.any():
            idx = np.nonzero(c)[0]
            spans[side] = (int(idx[0]), int(idx[-1]))
    if not spans:
        return "none"
    if len(spans) == 1:
        return "one"
    (r0, r1), (l0, l1) = spans["right"], spans["left"]
    if r0 + min_lead <= l0 and r1 < l1:
        return "right->left"
    if l0 + min_lead <= r0 and l1 < r1:
        return "left->right"
    return "together"


# ----------------------------------------------------------------------------------------------
# The checks
# ----------------------------------------------------------------------------------------------


def _object_world(seq: object) -> tuple[np.ndarray, np.ndarray]:
    """(T, V, 3) object vertices in the world and the (V, 3) mesh vertices."""
    verts = seq.object_vertices  # type: ignore[attr-defined]
    if verts is None:
        verts = np.asarray(seq.object_mesh_trimesh().vertices)  # type: ignore[attr-defined]
    v = np.asarray(verts, np.float64)
    rot = seq.object_rotations()  # type: ignore[attr-defined]
    world = np.matmul(v[None], np.swapaxes(rot, 1, 2))
    world += np.asarray(seq.object_transl, np.float64)[:, None]  # type: ignore[attr-defined]
    return world, v


def _contact_counts(
    seq: object,
    verts: np.ndarray,
    threshold: float,
    sdf: SDFGrid | None = None,
) -> np.ndarray:
    """(T,) number of (T, V, 3) world hand vertices with signed distance <= ``threshold`` to
    the object: on ``sdf`` (an SDFGrid) when given, else exactly near the surface on the
    evaluation's cached :class:`~hoisynth.eval.physical.PreparedObject`."""
    rot = seq.object_rotations()  # type: ignore[attr-defined]
    trans = np.asarray(seq.object_transl, np.float64)  # type: ignore[attr-defined]
    local = np.matmul(verts - trans[:, None], rot)  # R^T (v - t), row vectors
    if sdf is not None:
        with torch.no_grad():
            d = sdf.query(torch.as_tensor(local, dtype=torch.float32)).double().numpy()
    else:
        from hoisynth.eval.physical import object_mesh_of, prepare_object

        prepared = prepare_object(object_mesh_of(seq))
        d = prepared.signed_distance_near(local.reshape(-1, 3), threshold).reshape(local.shape[:2])
    return (d <= threshold).sum(axis=1)


def functional_metrics(
    seq: object,
    hand_model: object,
    text: str | None = None,
    config: FunctionalConfig | None = None,
    sdf: SDFGrid | None = None,
) -> FunctionalMetrics:
    """The functional checks of a ``HOISequence`` (see the module docstring).

    Args:
        seq: the motion.
        hand_model: its hand model (``use_pca=False``).
        text: the prompt (default: the sequence's first detailed text).
        config: thresholds.
        sdf: an SDFGrid of the object in its own frame for the contact test (default: exact
            distances near the surface, :func:`hoisynth.eval.physical.prepare_object`).
    """
    from hoisynth.text.prompt import parse_prompt

    cfg = config or FunctionalConfig()
    t = int(seq.num_frames)  # type: ignore[attr-defined]
    if t < 2:
        raise EvaluationError("functional checks need at least 2 frames")
    if text is None:
        texts = (getattr(seq, "texts", {}) or {}).get("detailed") or []
        text = texts[0] if texts else None
    action = parse_prompt(text).action if text else None
    fps = float(seq.fps)  # type: ignore[attr-defined]
    world, _ = _object_world(seq)
    step = np.linalg.norm(np.diff(world, axis=0), axis=2).max(axis=1)  # (T-1,) m per frame
    speed = step * fps
    lowest = world[..., 2].min(axis=1)  # (T,)

    with torch.inference_mode():
        outputs = seq.hand_outputs(hand_model)  # type: ignore[attr-defined]
    if not outputs:
        raise EvaluationError("the sequence has no present hand; mark a hand present")
    contact: dict[str, np.ndarray] = {}
    verts: dict[str, np.ndarray] = {}
    m: dict[str, float] = {}
    for side, out in outputs.items():
        v = out.vertices.detach().double().numpy()
        verts[side] = v
        counts = _contact_counts(seq, v, cfg.contact_threshold_m, sdf)
        contact[side] = counts >= cfg.contact_min_vertices
        m[f"{side}_table_penetration_mm"] = max(0.0, -float(v[..., 2].min())) * 1000.0
    any_contact = np.any(np.stack(list(contact.values())), axis=0)

    # (a) motion without a supporting hand
    free_step = ~(any_contact[:-1] | any_contact[1:])
    moving_free = free_step & (speed > cfg.still_speed_m_s)
    m["unsupported_moving_frames"] = float(moving_free.sum())
    m["unsupported_max_speed"] = float(speed[free_step].max()) if free_step.any() else 0.0
    m["unsupported_ok"] = float(m["unsupported_max_speed"] <= cfg.still_speed_m_s)
    m["floating_frames"] = float(((lowest > cfg.lift_m) & ~any_contact).sum())
    first = int(np.argmax(any_contact)) if any_contact.any() else t
    before = world[: max(first, 1)] - world[:1]
    m["pre_contact_displacement_m"] = float(np.linalg.norm(before, axis=2).max())
    # (b) the stage join
    g = (getattr(seq, "labels", {}) or {}).get("grasp_frame")
    if isinstance(g, int) and not isinstance(g, bool) and 0 <= g < t:
        around = step[max(g - 1, 0) : min(g + 1, t - 1)]
        m["join_jump_m"] = float(around.max()) if around.size else 0.0
    else:
        m["join_jump_m"] = float("nan")
    m["max_object_step_m"] = float(step.max())
    # (c) table and hand-hand
    m["table_penetration_mm"] = max(m[f"{s}_table_penetration_mm"] for s in outputs)
    for side in ("right", "left"):
        m.setdefault(f"{side}_table_penetration_mm", float("nan"))
    if len(outputs) == 2:
        m["hand_hand_penetration_mm"] = (
            float(
                hand_hand_depth(
                    verts["right"],
                    verts["left"],
                    outputs["right"].faces.numpy(),
                    outputs["left"].faces.numpy(),
                ).max()
            )
            * 1000.0
        )
    else:
        m["hand_hand_penetration_mm"] = 0.0
    # (d) end state
    m["end_height_m"] = float(lowest[-1])
    if says_put_down(text, action):
        rest = lowest[-1] <= cfg.rest_tolerance_m and speed[-1] <= cfg.still_speed_m_s
        m["put_down_ok"] = float(rest)
    else:
        m["put_down_ok"] = float("nan")
    # (e) action-specific
    for key in (
        "shake_oscillations",
        "shake_ok",
        "pour_tilt_deg",
        "pour_ok",
        "handover_displacement_m",
        "handover_ok",
        "pass_ok",
        "action_check_ok",
    ):
        m[key] = float("nan")
    pass_order = None
    transl = np.asarray(seq.object_transl, np.float64)  # type: ignore[attr-defined]
    if action == "shake":
        m["shake_oscillations"] = float(oscillation_count(transl, cfg.shake_swing_m))
        m["shake_ok"] = float(m["shake_oscillations"] >= cfg.shake_min_oscillations)
        m["action_check_ok"] = m["shake_ok"]
    elif action == "pour":
        up = seq.object_rotations()[:, 2, 2]  # type: ignore[attr-defined]
        tilt = float(np.degrees(np.arccos(np.clip(up, -1.0, 1.0))).max())
        m["pour_tilt_deg"] = tilt
        m["pour_ok"] = float(cfg.pour_min_tilt_deg <= tilt <= cfg.pour_max_tilt_deg)
        m["action_check_ok"] = m["pour_ok"]
    elif action == "handover":
        where = handover_direction(text)
        delta = transl - transl[:1]
        if where in ("right", "left"):
            shift = delta[:, 0] * (1.0 if where == "right" else -1.0)
        elif where == "front":
            shift = delta[:, 1]
        else:
            shift = np.linalg.norm(delta[:, :2], axis=1)
        m["handover_displacement_m"] = float(shift.max())
        m["handover_ok"] = float(m["handover_displacement_m"] >= cfg.handover_min_m)
        m["action_check_ok"] = m["handover_ok"]
    elif action == "pass":
        pass_order = contact_order(contact, cfg.pass_min_lead_frames)
        giver = pass_giver(text)
        if giver is None:
            ok = pass_order in ("right->left", "left->right")
        else:
            ok = pass_order == f"{giver}->{'left' if giver == 'right' else 'right'}"
        m["pass_ok"] = float(ok)
        m["action_check_ok"] = m["pass_ok"]
    ordered = {k: float(m[k]) for k in FUNCTIONAL_KEYS}
    return FunctionalMetrics(
        metrics=ordered, contact=contact, object_speed=speed, action=action, pass_order=pass_order
    )
