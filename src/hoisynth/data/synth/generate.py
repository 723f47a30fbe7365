"""The synthetic HOI dataset: the project's embedded default training data.

``generate_dataset`` writes GRAB-like two-hand table-top interactions as :class:`HOISequence`
files, made kinematically:

1. **Objects** come from :mod:`hoisynth.data.objects` (27 families x 3 sizes) with DiffH2O-style
   unseen-object split (:func:`~hoisynth.data.objects.object_split`).
2. **Grasps** are synthesised once per (object, hand, region) by optimisation against the
   object's signed distance (:mod:`.grasp`) and cached in ``grasps.npz``.
3. **Motion**: an action plan (:mod:`.choreography`) moves the object; a holding hand follows it
   rigidly (its grasp in the object frame); free hands move with minimum-jerk segments from a
   rest pose on the table to a pre-grasp pose (backed off along the approach, fingers
   pre-shaped), close the fingers, and after the action release and retreat.
4. **Scenes** (``SynthConfig.scenes``, ``data synth --scenes``): each sequence in a sampled scene,
   checked against its SDF, some lift-and-place sequences turned into goal placements
   (:mod:`hoisynth.scene.synth`, which the caller passes in as ``composer``); without it the
   output is unchanged.
5. **Texts** at three levels (:mod:`hoisynth.data.texts`) and labels (action, hands, family,
   grasp frame) go with each sequence.

Layout of an output folder::

    DIR/train/000000.npz ...   HOISequence files of the training objects
    DIR/test/000000.npz ...    sequences of the unseen test objects
    DIR/index.json             one record per file (split, action, hands, object, frames, quality)
    DIR/grasps.npz             the synthesised grasps (references for grasp guidance)
    DIR/config.json            the generator settings (reproducible with the same seed)
"""

from __future__ import annotations

import json
import multiprocessing as mp
import multiprocessing.pool
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from hoisynth._io import atomic_save_npz, atomic_write_text
from hoisynth.data.index import DatasetIndex, IndexRecord
from hoisynth.data.objects import (
    GraspRegion,
    ProceduralObject,
    builtin_object,
    list_builtin_objects,
    object_split,
)
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.data.synth.choreography import ACTIONS, Choreography, plan_choreography
from hoisynth.data.synth.grasp import WRAP_KINDS, GraspResult, GraspSynthesizer, choose_grasp_type
from hoisynth.data.synth.trajectory import PoseTrack, ScalarTrack
from hoisynth.errors import HoisynthError
from hoisynth.hands.base import HandModel

GENERATOR_VERSION = 1
SIDES = ("right", "left")
#: Where each hand starts, relative to the object's base (object frame before yaw), metres.
CANONICAL_HAND_FROM = {
    "right": np.array([0.25, -0.25, 0.05]),
    "left": np.array([-0.25, -0.25, 0.05]),
}
#: Where each hand comes from when both hold one object (object frame, before the yaw): from
#: the object's own side, so that the two grasps land on opposite sides instead of both on the
#: front face (data v1-v2 drew two-hand holds from the one-hand library and stacked the hands).
PAIR_HAND_FROM = {
    "right": np.array([0.35, -0.06, 0.05]),
    "left": np.array([-0.35, -0.06, 0.05]),
}
#: Rest position of the wrist on the table, world frame (z is set so the hand clears the table).
REST_WRIST_XY = {"right": (0.22, -0.30), "left": (-0.22, -0.30)}


@dataclass
class SynthConfig:
    """Settings of the generator (saved as ``config.json``)."""

    num_train: int = 2000
    num_test: int = 400
    seed: int = 0
    fps: float = 20.0
    max_frames: int = 200
    grasp_steps: int = 120
    grasp_candidates: int = 3
    workers: int = 2
    objects: list[str] | None = None  # restrict to these object names (tests)
    texts_per_level: int = 5
    scenes: bool = False  # each sequence in a sampled scene (hoisynth.scene.synth)
    #: a dataset folder (or its grasps.npz) whose grasps to reuse instead of synthesising them
    #: (the slow half of generation; grasps depend only on the objects and the grasp settings).
    grasps_from: str | None = None
    #: with ``scenes``: the chance that a lift-and-place sequence becomes a goal placement
    scene_goal_prob: float = 0.6
    #: with ``scenes``: a goal placement gets a box between the object and its goal
    scene_obstacle_in_path: bool = False
    #: restrict the drawn actions to these classes (None: all of ``ACTIONS``)
    actions: list[str] | None = None
    #: objects at least this big (m) may be held with both hands (families that are always
    #: two-handed aside); data v1-v2 used 0.10, which left every object under 10 cm one-handed
    two_hand_min_size_m: float = 0.06
    #: the share of both-hand sequences among objects that may be held either way (v1-v2: 0.2)
    two_hand_share: float = 0.30
    #: two hands holding one object must not be deeper than this (m) in each other at the grasp;
    #: the pair of grasps is chosen to meet it, and a one-hand-optional object falls back to
    #: one hand when no pair does. None: no check (data v1-v2, which have stacked hands).
    two_hand_clearance_m: float | None = 0.003
    #: also check every frame of a two-hand sequence (the hands arriving and leaving together),
    #: falling back to one hand when they meet; data v3 (session 9) was made without it
    two_hand_path_check: bool = True


@dataclass
class SequenceSpec:
    """What one sequence shows (drawn from the seed)."""

    index: int
    split: str
    object_name: str
    action: str
    active_hands: str
    seed: int


# ---------------------------------------------------------------------------- hands at rest
class HandKinematics:
    """Conversions between wrist world poses and hand-model parameters for one hand model."""

    def __init__(
        self,
        hand_model: HandModel,
        synth: GraspSynthesizer,
        library: Callable[[str, str], np.ndarray],
    ) -> None:
        self.hand = hand_model
        self.synth = synth
        self.library = library
        self.j0 = {s: hand_model.rest_joints(s)[0].detach().double().numpy() for s in SIDES}
        self.relaxed = {s: np.asarray(library("relaxed", s), float) for s in SIDES}
        self.rest_rotation: dict[str, np.ndarray] = {}
        self.rest_position: dict[str, np.ndarray] = {}
        for side in SIDES:
            finger, normal = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])
            thumb = np.array([-1.0, 0.0, 0.0]) if side == "right" else np.array([1.0, 0.0, 0.0])
            rot = synth.palm_rotation(side, finger, normal, thumb)
            # Lift the wrist so the relaxed hand's lowest point is 5 mm above the table.
            verts = self.vertices(side, rot, np.zeros(3), self.relaxed[side])
            x, y = REST_WRIST_XY[side]
            self.rest_rotation[side] = rot
            self.rest_position[side] = np.array([x, y, 0.005 - verts[:, 2].min()])

    def project_pose(self, pose: np.ndarray, side: str, num_comps: int = 24) -> np.ndarray:
        """Project (N, 45) poses onto the model's affine PCA space (mean + first components).

        Ground truth then lies exactly in the space the canonical features use, so encoding
        and decoding a sequence reproduces it (as GRAB, which is fitted with 24 components).
        """
        data = self.hand.model_data(side)
        comps = data.pca_components[:num_comps].astype(np.float64)
        centred = np.asarray(pose, np.float64) - data.pca_mean
        return data.pca_mean + (centred @ np.linalg.pinv(comps)) @ comps

    def vertices(
        self, side: str, rot: np.ndarray, wrist: np.ndarray, pose: np.ndarray
    ) -> np.ndarray:
        orient, transl = self.params(side, rot[None], wrist[None])
        out = self.hand(
            torch.as_tensor(orient, dtype=self.hand.dtype),
            self.hand.encode_hand_pose(torch.as_tensor(pose[None], dtype=self.hand.dtype), side),
            torch.as_tensor(transl, dtype=self.hand.dtype),
            side=side,
        )
        return out.vertices[0].detach().double().numpy()

    def params(
        self, side: str, rot: np.ndarray, wrist: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Wrist rotations (N,3,3) and wrist joint positions (N,3) -> (global_orient, transl)."""
        # forward(): world = R (x - j0) + j0 + transl, so the wrist joint sits at j0 + transl.
        return Rotation.from_matrix(rot).as_rotvec(), wrist - self.j0[side]

    def grasp_wrist_local(self, grasp: GraspResult) -> tuple[np.ndarray, np.ndarray]:
        """(rotation, wrist joint position) of a grasp in the object frame."""
        rot = Rotation.from_rotvec(grasp.global_orient).as_matrix()
        return rot, self.j0[grasp.side] + grasp.transl


# ---------------------------------------------------------------------------- grasp library
def _region_score(region: GraspRegion, hand_from: np.ndarray) -> float:
    d = hand_from - np.asarray(region.center)
    dist = float(np.linalg.norm(d[:2]))
    d = d / max(np.linalg.norm(d), 1e-9)
    axis = np.asarray(region.axis, float)
    if region.kind in WRAP_KINDS:
        score = float(np.linalg.norm(d - np.dot(d, axis) * axis))
        score += 0.3 if region.kind == "handle" else 0.0
    else:
        score = float(np.dot(axis, d)) + (0.4 if region.kind == "top" else 0.0)
    return score - 0.8 * dist


def handle_yaw(obj: ProceduralObject, side: str) -> float | None:
    """Yaw (rad) that turns the object's handle toward ``side``'s hand, if it has a vertical one."""
    for region in obj.grasp_regions:
        if region.kind == "handle" and abs(region.axis[2]) > 0.9:
            c = np.asarray(region.center, float)
            if np.linalg.norm(c[:2]) < 1e-6:
                return None
            hand = CANONICAL_HAND_FROM[side]
            return float(np.arctan2(hand[1], hand[0]) - np.arctan2(c[1], c[0]))
    return None


@dataclass
class ObjectGrasps:
    """Grasps of one object: per side, a list of (grasp, yaw of the object it assumes)."""

    name: str
    by_side: dict[str, list[tuple[GraspResult, float]]] = field(default_factory=dict)
    #: per side, grasps for holding the object with both hands (each hand from its own side of
    #: the object, yaw 0, no handles); empty for objects only ever held with one hand
    pairs: dict[str, list[tuple[GraspResult, float]]] = field(default_factory=dict)


def needs_pair_grasps(obj: ProceduralObject, config: SynthConfig) -> bool:
    """Whether sequences of ``obj`` may hold it with both hands (and so need pair grasps)."""
    return obj.two_handed or obj.size_m >= config.two_hand_min_size_m


def pair_offset(region: GraspRegion, side: str, vertices: np.ndarray) -> np.ndarray | None:
    """Where a pair's hand grasps relative to the region's centre (object frame, m): along a
    lying part's axis (a hammer's handle, a banana) or sideways on a top, an end or a rim, each
    hand toward its own side, so two hands do not share one spot; None for an upright wrap (a
    cylinder's side), whose two hands already face each other across the object."""
    axis = np.asarray(region.axis, float)
    axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
    if region.kind in WRAP_KINDS:
        if abs(axis[2]) >= 0.7:
            return None
        direction = axis
    else:  # across the face: the object's x axis in the face's plane
        direction = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
        if np.linalg.norm(direction) < 0.3:
            return None  # a face looking sideways (an end): its hands are already apart
    direction = direction / np.linalg.norm(direction)
    if direction[0] < 0:
        direction = -direction
    extent = np.ptp(np.asarray(vertices, float) @ direction)
    spacing = min(0.05, 0.3 * float(extent))
    return (spacing if side == "right" else -spacing) * direction


def synthesize_object_grasps(
    name: str, synth: GraspSynthesizer, steps_seed: int = 0, per_side: int = 2, pair: bool = False
) -> ObjectGrasps:
    """Up to ``per_side`` grasps per hand on the best-facing regions of a built-in object; with
    ``pair`` the grasps of a two-hand hold (:data:`PAIR_HAND_FROM`, stored in ``pairs``)."""
    from hoisynth.geometry.sdf_grid import SDFGrid

    obj = builtin_object(name)
    mesh = obj.to_object_mesh()
    sdf = SDFGrid.from_mesh(mesh, resolution=48, padding=0.12)
    result = ObjectGrasps(name)
    for side in SIDES:
        hand_from = (PAIR_HAND_FROM if pair else CANONICAL_HAND_FROM)[side]
        yaw_h = None if pair else handle_yaw(obj, side)
        candidates = []
        for i, region in enumerate(obj.grasp_regions):
            if pair and region.kind == "handle" and abs(region.axis[2]) > 0.9:
                continue  # a mug's handle is for one hand; two hands hold the body
            if region.kind == "handle" and yaw_h is not None:
                # Grasped with the object turned so the handle faces the hand.
                local_from = Rotation.from_euler("z", -yaw_h).apply(hand_from)
                candidates.append((1.0, i, local_from, yaw_h))
            else:
                score = _region_score(region, hand_from)
                if pair:  # each hand on the part on its own side (a hammer's head and handle)
                    score += 3.0 * (1.0 if side == "right" else -1.0) * float(region.center[0])
                candidates.append((score, i, hand_from, 0.0))
        candidates.sort(key=lambda c: c[0], reverse=True)
        grasps = []
        for k, (_, i, local_from, yaw) in enumerate(candidates[:per_side]):
            region = obj.grasp_regions[i]
            rng = np.random.default_rng([steps_seed, i, 0 if side == "right" else 1])
            gtype = choose_grasp_type(region.kind, region.radius, rng)
            forward = Rotation.from_euler("z", -yaw).apply([0.0, 1.0, 0.0])
            offset = pair_offset(region, side, mesh.vertices) if pair else None
            grasp = synth.synthesize(
                mesh, sdf, region, side, local_from, gtype, forward=forward, seed=steps_seed + k,
                offset=offset,
            )  # fmt: skip
            if grasp.max_penetration <= 0.003 and grasp.fingers_in_contact >= 2:
                grasps.append((grasp, yaw))
        if not grasps:  # keep the best effort rather than no grasp at all
            region = obj.grasp_regions[candidates[0][1]]
            gtype = choose_grasp_type(region.kind, region.radius, np.random.default_rng(1))
            grasp = synth.synthesize(mesh, sdf, region, side, candidates[0][2], gtype, seed=99)
            grasps.append((grasp, candidates[0][3]))
        (result.pairs if pair else result.by_side)[side] = grasps
    return result


# ---------------------------------------------------------------------------- one sequence
def _blend_pose(
    value: np.ndarray, relaxed: np.ndarray, open_: np.ndarray, grasp: np.ndarray
) -> np.ndarray:
    """Finger poses (N,45) for shape values in [0, 2]: 0 relaxed, 1 pre-shaped open, 2 grasp."""
    v = value[:, None]
    low = relaxed + np.clip(v, 0, 1) * (open_ - relaxed)
    return np.where(v <= 1.0, low, open_ + np.clip(v - 1.0, 0, 1) * (grasp - open_))


def _grasp_options(
    spec: SequenceSpec, grasps: ObjectGrasps, side: str, yaw: float | None
) -> list[tuple[GraspResult, float]]:
    options = grasps.by_side[side]
    if spec.action == "turn_over":
        # Rolled upside down, a hand that grasped from above would end under the object,
        # inside the table: turn objects over with grasps from the side.
        options = [g for g in options if g[0].approach[2] > -0.5] or options
    if yaw is not None:  # the second hand must agree with the yaw already chosen
        same = [g for g in options if abs(g[1] - yaw) < 1e-6]
        options = same or [g for g in options if g[0].region_kind != "handle"] or options
    return options


def _choose_grasps(
    spec: SequenceSpec, grasps: ObjectGrasps, rng: np.random.Generator
) -> tuple[dict[str, GraspResult], float | None]:
    """Each holder's grasp drawn at random; the first holder's grasp fixes the object's yaw."""
    holders = ["right", "left"] if spec.active_hands == "both" else [spec.active_hands]
    if spec.action == "pass":
        holders = [spec.active_hands, "left" if spec.active_hands == "right" else "right"]
    chosen: dict[str, GraspResult] = {}
    yaw = None
    for side in holders:
        options = _grasp_options(spec, grasps, side, yaw)
        grasp, g_yaw = options[int(rng.integers(len(options)))]
        chosen[side] = grasp
        yaw = g_yaw if yaw is None else yaw
    return chosen, yaw


def two_hand_penetration(kin: HandKinematics, a: GraspResult, b: GraspResult) -> float:
    """How deep (m) two grasps of one object are in each other (both in the object's frame):
    the deeper of either hand's vertices inside the other hand's surface."""
    from hoisynth.geometry.penetration import hand_hand_depth

    va, vb = (kin.vertices(g.side, *kin.grasp_wrist_local(g), g.hand_pose)[None] for g in (a, b))
    faces_a, faces_b = (kin.hand.faces(g.side).numpy() for g in (a, b))
    return float(hand_hand_depth(va, vb, faces_a, faces_b)[0])


def _tracks_penetration(kin: HandKinematics, hands: dict[str, HandTrack]) -> float:
    """How deep (m) the two hands of a sequence get in each other on any frame."""
    from hoisynth.geometry.penetration import hand_hand_depth

    verts = {}
    with torch.no_grad():
        for side, track in hands.items():
            out = kin.hand(
                torch.as_tensor(track.global_orient, dtype=kin.hand.dtype),
                torch.as_tensor(track.hand_pose, dtype=kin.hand.dtype),
                torch.as_tensor(track.transl, dtype=kin.hand.dtype),
                side=side,
            )
            verts[side] = out.vertices.double().numpy()
    faces = {side: kin.hand.faces(side).numpy() for side in hands}
    depth = hand_hand_depth(verts["right"], verts["left"], faces["right"], faces["left"])
    return float(depth.max())


def _choose_two_hand_grasps(
    spec: SequenceSpec,
    obj: ProceduralObject,
    grasps: ObjectGrasps,
    kin: HandKinematics,
    config: SynthConfig,
    rng: np.random.Generator,
) -> tuple[dict[str, GraspResult], float | None, SequenceSpec]:
    """A right and a left grasp that are not inside each other, drawn at random among the pairs
    that agree on the object's yaw and clear ``config.two_hand_clearance_m``. Without such a
    pair the object is held by the right hand alone (the spec says so, so the texts do too),
    even one that is normally held with two: hands inside each other are worse data."""
    tol = float(config.two_hand_clearance_m or 0.0)
    pairs = []
    if all(grasps.pairs.get(side) for side in SIDES):  # grasps made for two-hand holds
        for right, yaw in grasps.pairs["right"]:
            for left, _ in grasps.pairs["left"]:
                pairs.append((two_hand_penetration(kin, right, left), right, left, yaw))
    for right, yaw in _grasp_options(spec, grasps, "right", None):  # and the one-hand library
        for left, _ in _grasp_options(spec, grasps, "left", yaw):
            pairs.append((two_hand_penetration(kin, right, left), right, left, yaw))
    clean = [p for p in pairs if p[0] <= tol]
    if not clean:  # one hand rather than teaching hands inside each other
        spec = replace(spec, active_hands="right")
        right, yaw = _grasp_options(spec, grasps, "right", None)[0]
        return {"right": right}, yaw, spec
    _, right, left, yaw = clean[int(rng.integers(len(clean)))]
    return {"right": right, "left": left}, yaw, spec


def compose_sequence(
    spec: SequenceSpec,
    obj: ProceduralObject,
    grasps: ObjectGrasps,
    kin: HandKinematics,
    config: SynthConfig,
    planner: Callable[[np.ndarray, float, np.random.Generator], Choreography] | None = None,
) -> HOISequence:
    """Build one sequence from its spec (deterministic given ``spec.seed``). ``planner(start,
    yaw, rng)`` replaces the action's choreography (a scene goal placement); it returns a plan
    or raises when it finds none."""
    from hoisynth.data.texts import TextLabels, generate_texts

    rng = np.random.default_rng(spec.seed)
    if spec.active_hands == "both" and config.two_hand_clearance_m is not None:
        chosen, yaw, spec = _choose_two_hand_grasps(spec, obj, grasps, kin, config, rng)
    else:
        chosen, yaw = _choose_grasps(spec, grasps, rng)
    yaw = float(yaw or 0.0) + float(rng.normal(0.0, 0.12))
    start = np.array([rng.uniform(-0.06, 0.06), rng.uniform(0.0, 0.08), 0.0])
    height = float(obj.mesh.bounds[1][2])
    if planner is not None:  # a scene goal placement (hoisynth.scene.synth): a plan, or it raises
        plan: Choreography = planner(start, yaw, rng)
    else:
        plan = plan_choreography(spec.action, spec.active_hands, start, height, rng)
    fps = config.fps
    n = min(int(np.ceil(plan.duration * fps)) + 1, config.max_frames)
    times = np.arange(n) / fps
    yaw_rot = Rotation.from_euler("z", yaw)
    obj_pos, obj_rot = plan.object_track.sample(times)
    obj_rot = obj_rot * yaw_rot

    def attached(side: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rot_l, wrist_l = kin.grasp_wrist_local(chosen[side])
        p, r = plan.object_track.sample(np.atleast_1d(t))
        r = r * yaw_rot
        return r.as_matrix() @ rot_l, p + r.apply(wrist_l)

    hands: dict[str, HandTrack] = {}
    for side in SIDES:
        rest_rot = Rotation.from_matrix(kin.rest_rotation[side])
        rest_pos = kin.rest_position[side] + rng.normal(0.0, 0.01, 3) * np.array([1, 1, 0])
        holds = plan.holds_of(side)
        wrist_track = PoseTrack().add(0.0, rest_pos, rest_rot)
        shape = ScalarTrack().add(0.0, 0.0)
        hold_mask = np.zeros(n, dtype=bool)
        grasp = chosen.get(side)
        for hold in holds:
            approach = np.asarray(grasp.approach, float)
            r_s, p_s = attached(side, hold.start)
            r_world = r_s[0]
            approach_w = r_world @ (
                Rotation.from_rotvec(grasp.global_orient).as_matrix().T @ approach
            )
            # Reaching to grasp is slower (aimed) than letting go and retreating, as in people;
            # it also gives the motion a direction an evaluator can read.
            pre_t = max(hold.start - rng.uniform(0.35, 0.5), 0.05)
            move_t = max(pre_t - rng.uniform(0.7, 1.0), 0.0)
            back = -0.06 * approach_w + np.array([0.0, 0.0, 0.02])
            wrist_track.hold(move_t)
            wrist_track.add(pre_t, p_s[0] + back, Rotation.from_matrix(r_world))
            wrist_track.add(hold.start, p_s[0], Rotation.from_matrix(r_world))
            shape.add(move_t, 0.0).add(pre_t, 1.0).add(hold.start, 2.0)
            # While holding the hand follows the object; resume the free track at release.
            r_e, p_e = attached(side, hold.end)
            wrist_track.add(hold.end, p_e[0], Rotation.from_matrix(r_e[0]))
            approach_e = r_e[0] @ (
                Rotation.from_rotvec(grasp.global_orient).as_matrix().T @ approach
            )
            off_t = hold.end + rng.uniform(0.2, 0.3)
            # After a turn-over the hand is rolled over: lift it clear before it unrolls on
            # the way back to rest, so the fingers do not sweep through the table.
            lift_off = 0.12 if spec.action == "turn_over" else 0.03
            wrist_track.add(
                off_t,
                p_e[0] - 0.06 * approach_e + np.array([0, 0, lift_off]),
                Rotation.from_matrix(r_e[0]),
            )
            wrist_track.add(off_t + rng.uniform(0.45, 0.65), rest_pos, rest_rot)
            shape.add(hold.end, 2.0).add(off_t, 1.0).add(off_t + 0.5, 0.0)
            hold_mask |= (times >= hold.start) & (times <= hold.end)
        pos, rot = wrist_track.sample(times)
        rot_m = rot.as_matrix()
        if hold_mask.any():
            r_h, p_h = attached(side, times[hold_mask])
            rot_m[hold_mask], pos[hold_mask] = r_h, p_h
        relaxed = kin.relaxed[side]
        if grasp is not None and holds:
            pose = _blend_pose(shape.sample(times), relaxed, grasp.open_pose, grasp.hand_pose)
        else:  # idle hand: relaxed with a little finger drift
            drift = 0.03 * np.sin(times[:, None] * rng.uniform(0.5, 1.5) + rng.uniform(0, 6, 45))
            pose = relaxed[None] + drift * (np.abs(relaxed[None]) > 1e-3)
        pose = kin.project_pose(pose, side)
        orient, transl = kin.params(side, rot_m, pos)
        hands[side] = HandTrack(
            global_orient=orient.astype(np.float32),
            hand_pose=pose.astype(np.float32),
            transl=transl.astype(np.float32),
        )

    if (
        spec.active_hands == "both"
        and config.two_hand_clearance_m is not None
        and config.two_hand_path_check
        and _tracks_penetration(kin, hands) > config.two_hand_clearance_m
    ):  # the hands meet on the way to or from the object: one hand instead
        return compose_sequence(
            replace(spec, active_hands="right"), obj, grasps, kin, config, planner
        )
    grasp_frame = int(round(plan.grasp_time * fps))
    text_labels = TextLabels(
        object_name=obj.caption_name,
        action=spec.action,
        plan=plan.steps,
        hands=spec.active_hands,
        object_family=obj.family,
    )
    texts = generate_texts(text_labels, rng, n=config.texts_per_level)
    labels = {
        "action": spec.action,
        "active_hands": spec.active_hands,
        "hands_used": "both" if spec.action == "pass" else spec.active_hands,
        "object_family": obj.family,
        "object_size": obj.size_name,
        "grasp_frame": grasp_frame,
        "grasp_types": {s: g.grasp_type for s, g in chosen.items()},
        "hold_frames": {
            h.side: [int(np.ceil(h.start * fps)), min(int(np.floor(h.end * fps)), n - 1)]
            for h in plan.holds
        },
        **{f"detail_{k}": v for k, v in plan.details.items()},
    }
    return HOISequence(
        fps=fps,
        object_name=obj.name,
        object_vertices=np.asarray(obj.mesh.vertices, np.float32),
        object_faces=np.asarray(obj.mesh.faces, np.int64),
        object_transl=obj_pos.astype(np.float32),
        object_orient=obj_rot.as_rotvec().astype(np.float32),
        hands=hands,
        hand_model=kin.hand.name,
        texts=texts,
        labels=labels,
        metadata={
            "generator": "hoisynth.synth",
            "generator_version": GENERATOR_VERSION,
            "seed": int(spec.seed),
            "split": spec.split,
        },
    )


# ---------------------------------------------------------------------------- the dataset
def draw_specs(config: SynthConfig) -> list[SequenceSpec]:
    """The list of sequences to make (objects, actions, hands), deterministic per seed."""
    split = object_split()
    names = set(config.objects) if config.objects else None
    pools = {
        part: [n for n in split[part] if names is None or n in names] for part in ("train", "test")
    }
    actions = tuple(config.actions) if config.actions else ACTIONS
    unknown = sorted(set(actions) - set(ACTIONS))
    if unknown:
        raise HoisynthError(f"unknown actions {unknown}; choose from {', '.join(ACTIONS)}")
    rng = np.random.default_rng(config.seed)
    specs = []
    for part, count in (("train", config.num_train), ("test", config.num_test)):
        if count and not pools[part]:
            raise HoisynthError(
                f"no {part} objects among {sorted(names or [])}; add one from that split"
            )
        for i in range(count):
            name = str(pools[part][int(rng.integers(len(pools[part])))])
            obj = builtin_object(name)
            action = str(rng.choice(actions))
            if obj.two_handed:
                hands = "both"
                if action == "pass":
                    action = "lift_place"
            else:
                r = rng.random()
                one_hand = 1.0 - config.two_hand_share  # right : left = 0.45 : 0.35 as before
                hands = "right" if r < 0.5625 * one_hand else "left" if r < one_hand else "both"
                if hands == "both" and (
                    obj.size_m < config.two_hand_min_size_m or action == "pass"
                ):
                    hands = "right" if rng.random() < 0.55 else "left"
            specs.append(SequenceSpec(i, part, name, action, hands, int(rng.integers(2**31))))
    return specs


_WORKER: dict[str, object] = {}


#: A scene composer (``data synth --scenes``: :func:`hoisynth.scene.synth.compose_in_scene`):
#: ``(compose_sequence, spec, obj, grasps, kin, config) -> HOISequence``. The caller passes it
#: in (a module-level function, so that the worker processes can unpickle it), as the scene
#: layer sits above the data layer.
SceneComposer = Callable[..., HOISequence]


def _worker_init(config: SynthConfig, composer: SceneComposer | None = None) -> None:
    from hoisynth.hands import create
    from hoisynth.hands.openhand import openhand_pose

    torch.set_num_threads(1)
    hand = create("openhand", flat_hand_mean=True)
    synth = GraspSynthesizer(hand, openhand_pose, config.grasp_steps, config.grasp_candidates)
    kin = HandKinematics(hand, synth, openhand_pose)
    _WORKER.update(hand=hand, synth=synth, kin=kin, config=config, composer=composer)


def _worker_grasps(job: tuple[str, bool]) -> ObjectGrasps:
    name, pair = job
    per_side = 1 if pair else 2  # a pair's variety comes from the two hands and the yaw
    synth: GraspSynthesizer = _WORKER["synth"]  # type: ignore[assignment]
    return synthesize_object_grasps(name, synth, per_side=per_side, pair=pair)


def _worker_sequence(job: tuple[SequenceSpec, ObjectGrasps, str]) -> dict[str, object]:
    spec, grasps, out_path = job
    config: SynthConfig = _WORKER["config"]  # type: ignore[assignment]
    kin: HandKinematics = _WORKER["kin"]  # type: ignore[assignment]
    composer: SceneComposer | None = _WORKER["composer"]  # type: ignore[assignment]
    obj = builtin_object(spec.object_name)
    if composer is not None:  # data synth --scenes
        seq = composer(compose_sequence, spec, obj, grasps, kin, config)
    else:
        seq = compose_sequence(spec, obj, grasps, kin, config)
    seq.save(out_path)
    return {
        "file": str(Path(out_path).relative_to(Path(out_path).parents[1])),
        "split": spec.split,
        "object": spec.object_name,
        "action": seq.labels["action"],
        "active_hands": seq.labels["active_hands"],
        "frames": seq.num_frames,
        "grasp_frame": seq.labels["grasp_frame"],
        **({"scene_goal": seq.labels["scene_goal"]} if "scene_goal" in seq.labels else {}),
    }


def _pool(
    config: SynthConfig, composer: SceneComposer | None = None
) -> multiprocessing.pool.Pool | None:
    if config.workers <= 1:
        _worker_init(config, composer)
        return None
    return mp.get_context("spawn").Pool(config.workers, _worker_init, (config, composer))


def save_grasps(path: Path, grasps: dict[str, ObjectGrasps]) -> None:
    """All grasps as flat arrays (object frame), usable as grasp-guidance references."""
    rows = [
        (name, side, g, yaw, kind)
        for name, og in sorted(grasps.items())
        for kind, table in ((0, og.by_side), (1, og.pairs))
        for side, items in table.items()
        for g, yaw in items
    ]
    atomic_save_npz(
        path,
        object_name=np.array([r[0] for r in rows]),
        pair=np.array([r[4] for r in rows], dtype=bool),  # a grasp of a two-hand hold
        side=np.array([r[1] for r in rows]),
        grasp_type=np.array([r[2].grasp_type for r in rows]),
        region_kind=np.array([r[2].region_kind for r in rows]),
        yaw=np.array([r[3] for r in rows]),
        global_orient=np.stack([r[2].global_orient for r in rows]),
        transl=np.stack([r[2].transl for r in rows]),
        hand_pose=np.stack([r[2].hand_pose for r in rows]),
        open_pose=np.stack([r[2].open_pose for r in rows]),
        approach=np.stack([r[2].approach for r in rows]),
        max_penetration=np.array([r[2].max_penetration for r in rows]),
        fingers_in_contact=np.array([r[2].fingers_in_contact for r in rows]),
    )


def load_grasps(path: str | Path, names: Sequence[str]) -> dict[str, ObjectGrasps]:
    """The grasps of ``names`` from a ``grasps.npz`` written by :func:`save_grasps`."""
    path = Path(path)
    if path.is_dir():
        path = path / "grasps.npz"
    if not path.is_file():
        raise HoisynthError(f"no grasps file at {path}; give a dataset folder made by data synth")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise HoisynthError(f"cannot read grasps from {path} ({exc}); regenerate them") from exc
    out = {name: ObjectGrasps(name, {side: [] for side in SIDES}) for name in names}
    for i, name in enumerate(arrays["object_name"]):
        if str(name) not in out:
            continue
        grasp = GraspResult(
            side=str(arrays["side"][i]),
            grasp_type=str(arrays["grasp_type"][i]),
            region_kind=str(arrays["region_kind"][i]),
            global_orient=arrays["global_orient"][i],
            transl=arrays["transl"][i],
            hand_pose=arrays["hand_pose"][i],
            open_pose=arrays["open_pose"][i],
            approach=arrays["approach"][i],
            max_penetration=float(arrays["max_penetration"][i]),
            fingers_in_contact=int(arrays["fingers_in_contact"][i]),
            table_clearance=float("nan"),  # not saved; generation does not use it
        )
        pair = "pair" in arrays and bool(arrays["pair"][i])  # files before data v3 have none
        table = out[str(name)].pairs if pair else out[str(name)].by_side
        table.setdefault(grasp.side, []).append((grasp, float(arrays["yaw"][i])))
    missing = [n for n, og in out.items() if not all(og.by_side.values())]
    if missing:
        raise HoisynthError(
            f"{path} has no grasps for {', '.join(missing[:3])}; drop --grasps-from to make them"
        )
    return out


def generate_dataset(
    out_dir: str | Path,
    config: SynthConfig | None = None,
    progress: bool = True,
    composer: SceneComposer | None = None,
) -> Path:
    """Generate the dataset into ``out_dir`` (see the module docstring for the layout).
    ``composer`` places each sequence in a scene; it is required with ``config.scenes`` (pass
    :func:`hoisynth.scene.synth.compose_in_scene`) and refused without it."""
    from tqdm import tqdm

    config = config or SynthConfig()
    if config.scenes and composer is None:
        raise HoisynthError(
            "SynthConfig.scenes needs a scene composer; pass "
            "composer=hoisynth.scene.synth.compose_in_scene"
        )
    if composer is not None and not config.scenes:
        raise HoisynthError(
            "a scene composer was passed without SynthConfig.scenes; set scenes=True"
        )
    out = Path(out_dir)
    if DatasetIndex.exists(out):
        raise HoisynthError(
            f"{out} already holds a dataset (index.json); pass an empty --out folder"
        )
    specs = draw_specs(config)
    names = sorted({s.object_name for s in specs})
    unknown = set(names) - set(list_builtin_objects())
    if unknown:
        raise HoisynthError(f"unknown objects {sorted(unknown)}; see `hoisynth objects list`")
    t0 = time.time()
    pool = _pool(config, composer)
    try:
        mapper = pool.imap if pool is not None else map
        grasps = load_grasps(config.grasps_from, names) if config.grasps_from else {}
        todo = [(n, False) for n in names if n not in grasps]
        if config.two_hand_clearance_m is not None:  # two-hand holds get grasps of their own
            todo += [
                (n, True)
                for n in names
                if needs_pair_grasps(builtin_object(n), config)
                and not (n in grasps and all(grasps[n].pairs.get(s) for s in SIDES))
            ]
        for og in tqdm(
            mapper(_worker_grasps, todo),
            total=len(todo),
            desc="grasps",
            unit="obj",
            disable=not progress,
        ):
            if og.name in grasps and og.pairs:
                grasps[og.name].pairs = og.pairs
            elif og.name in grasps:
                grasps[og.name].by_side = og.by_side
            else:
                grasps[og.name] = og
        jobs = [
            (s, grasps[s.object_name], str(out / s.split / f"{s.index:06d}.npz")) for s in specs
        ]
        records = list(
            tqdm(
                mapper(_worker_sequence, jobs),
                total=len(jobs),
                desc="sequences",
                unit="seq",
                disable=not progress,
            )
        )
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    save_grasps(out / "grasps.npz", grasps)
    atomic_write_text(out / "config.json", json.dumps(asdict(config), indent=2))
    DatasetIndex(
        [IndexRecord.from_dict(r, f"record {i}") for i, r in enumerate(records)],
        source="synthetic",
        hand_model="openhand",
        fps=float(config.fps),
        split_scheme="objects",
        info={"generator_version": GENERATOR_VERSION, "seconds": round(time.time() - t0, 1)},
    ).write(out)
    return out
