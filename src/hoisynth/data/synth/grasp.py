"""Grasp synthesis by optimisation against an object's signed distance.

Given a hand model, an object (mesh + grasp-region hints) and where the hand comes from, find a
static grasp: wrist pose and finger pose with the finger pads on the surface, no penetration
(< 2 mm), no hand below the table, and the hand placed where a person would hold the object.

Method (all in the object's frame, table top at z = 0):

1. **Initial pose from the region hint.** Every library grasp pose has a *grasp centre*: the
   centroid of its contact fingertips (plus the palm centre for wrap grasps). The wrist is placed
   so that this centre sits on the region (on the axis of a wrap region, just under the surface
   of an approach region), oriented so that the palm faces the region, the thumb runs along a
   wrap axis, and the fingers point away from the person.
2. **Optimisation** (Adam, a few hundred small steps, several candidates in one batch): wrist
   rotation and translation, and one closure value per finger that blends the finger's joints
   from an open pose to the library's closed pose. Terms: squared signed distance of each
   contact finger's nearest distal-segment vertex (and of the palm for wrap grasps), a strong
   penalty on penetration of every vertex, a table penalty, and a weak pull toward the initial
   wrist pose.
3. **Selection**: the candidate with the most fingers in contact among those with penetration
   under the limit.

Distances come from a cached :class:`~hoisynth.geometry.sdf_grid.SDFGrid` (differentiable);
final figures are re-measured on the exact mesh.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from hoisynth.data.objects import GraspRegion
from hoisynth.errors import HoisynthError
from hoisynth.geometry.contact import CONTACT_DISTANCE_M
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from hoisynth.geometry.sdf_grid import SDFGrid
from hoisynth.hands.base import HandModel, HandOutput

#: Skeleton joint ids per finger (MANO order) and the distal joint of each finger.
FINGER_JOINTS: dict[str, tuple[int, int, int]] = {
    "thumb": (13, 14, 15),
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "ring": (10, 11, 12),
    "pinky": (7, 8, 9),
}
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
WRAP_KINDS = frozenset({"handle", "side", "body", "neck", "stem"})


@dataclass(frozen=True)
class GraspType:
    """A grasp family: the library pose it closes toward and which parts must touch."""

    name: str
    closed_pose: str
    open_pose: str
    contact_fingers: tuple[str, ...]
    palm_contact: bool


GRASP_TYPES: dict[str, GraspType] = {
    "power": GraspType("power", "fist", "open_wide", FINGERS, True),
    "hook": GraspType("hook", "hook", "relaxed", ("index", "middle", "ring", "pinky"), False),
    "spherical": GraspType("spherical", "spherical", "open_wide", FINGERS, True),
    "precision": GraspType("precision", "pinch", "open_wide", ("thumb", "index"), False),
    "tripod": GraspType("tripod", "tripod", "open_wide", ("thumb", "index", "middle"), False),
    "lateral": GraspType("lateral", "lateral_pinch", "relaxed", ("thumb", "index"), False),
    "disc": GraspType("disc", "disc", "open_wide", FINGERS, False),
}


@dataclass
class GraspResult:
    """A synthesised grasp in the object's frame.

    Attributes:
        side: ``"right"`` or ``"left"``.
        grasp_type: key of :data:`GRASP_TYPES`.
        region_kind: the kind of region grasped.
        global_orient: (3,) axis-angle of the wrist (hand-model parameter).
        transl: (3,) hand-model translation parameter.
        hand_pose: (45,) applied axis-angle finger pose.
        open_pose: (45,) the pre-shaped open pose used on approach.
        approach: (3,) unit direction from the hand toward the object (the palm normal).
        max_penetration: deepest hand vertex inside the object (m, >= 0).
        fingers_in_contact: number of contact fingers within ``contact_tol`` of the surface.
        table_clearance: lowest hand vertex height (m).
    """

    side: str
    grasp_type: str
    region_kind: str
    global_orient: np.ndarray
    transl: np.ndarray
    hand_pose: np.ndarray
    open_pose: np.ndarray
    approach: np.ndarray
    max_penetration: float
    fingers_in_contact: int
    table_clearance: float
    info: dict[str, float] = field(default_factory=dict)

    def wrist_matrix(self) -> np.ndarray:
        return axis_angle_to_matrix(
            torch.as_tensor(self.global_orient, dtype=torch.float64)
        ).numpy()


def choose_grasp_type(region_kind: str, radius: float, rng: np.random.Generator) -> str:
    """A plausible grasp family for a region of this kind and size (with some variety)."""
    if region_kind in ("handle", "neck", "stem"):
        return "power" if radius >= 0.006 else "hook"
    if region_kind in ("side", "body"):
        if radius <= 0.045:
            return str(rng.choice(["power", "power", "tripod"])) if radius < 0.025 else "power"
        return "disc"
    if region_kind in ("rim", "edge"):
        return str(rng.choice(["lateral", "precision"]))
    if region_kind == "end":
        return "precision"
    # "top" and anything else: grasp from above
    if radius <= 0.03:
        return str(rng.choice(["tripod", "precision"]))
    return str(rng.choice(["spherical", "disc"]))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else v


def _project_perp(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return v - np.dot(v, axis) * axis


class GraspSynthesizer:
    """Finds grasps of objects for one hand model (reuse it: it caches per-hand arrays).

    Args:
        hand_model: a :class:`~hoisynth.hands.parametric.ParametricHand` (OpenHand or MANO) with
            ``flat_hand_mean=True`` semantics handled internally.
        library: callable ``(pose_name, side) -> (45,)`` applied axis-angle pose.
        steps: optimisation steps.
        candidates: initial poses optimised together (different roll/offset jitter).
    """

    def __init__(
        self,
        hand_model: HandModel,
        library: Callable[[str, str], np.ndarray],
        steps: int = 160,
        candidates: int = 4,
    ) -> None:
        self.hand = hand_model
        self.library = library
        self.steps = steps
        self.candidates = candidates
        self._segments: dict[str, dict[str, torch.Tensor]] = {}
        self._palm: dict[str, torch.Tensor] = {}

    # -------------------------------------------------------------- per-hand arrays
    def _full_to_param(self, full: torch.Tensor, side: str) -> torch.Tensor:
        return self.hand.encode_hand_pose(full, side)

    def _pose_forward(
        self, orient: torch.Tensor, full: torch.Tensor, transl: torch.Tensor, side: str
    ) -> HandOutput:
        return self.hand(orient, self._full_to_param(full, side), transl, side=side)

    def _finger_segments(self, side: str) -> dict[str, torch.Tensor]:
        """Vertex ids of each finger's distal segment (skin weight on the distal joint)."""
        if side not in self._segments:
            weights = torch.as_tensor(self.hand.model_data(side).skin_weights)
            out = {}
            for finger, joints in FINGER_JOINTS.items():
                w = weights[:, joints[2]]
                ids = torch.nonzero(w > 0.5).flatten()
                if ids.numel() < 5:
                    ids = torch.topk(w, 20).indices
                out[finger] = ids
            palm_w = weights[:, 0]
            self._palm[side] = torch.nonzero(palm_w > 0.8).flatten()
            self._segments[side] = out
        return self._segments[side]

    def palm_frame(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(centre, palm normal, finger direction, thumb direction) in the rest pose."""
        from hoisynth.hands.openhand import palm_frame as openhand_palm_frame

        if self.hand.name == "openhand":
            pf = openhand_palm_frame(side)
            return pf.center, pf.normal, pf.finger_dir, pf.thumb_dir
        # Generic estimate from keypoints of the flat hand (works for MANO).
        zero = torch.zeros(1, 3, dtype=self.hand.dtype)
        out = self._pose_forward(zero, torch.zeros(1, 45, dtype=self.hand.dtype), zero, side)
        k = out.joints[0].detach().double().numpy()
        wrist, index, pinky, middle = k[0], k[5], k[17], k[9]
        finger = _unit(middle - wrist)
        across = np.cross(index - wrist, pinky - wrist)
        if np.linalg.norm(across) < 1e-9 or np.linalg.norm(finger) < 1e-9:
            raise HoisynthError(
                f"the {self.hand.name} hand's flat-hand keypoints lie on a line, so its palm has "
                "no orientation; use real MANO files (--mano-dir) or the openhand model"
            )
        normal = _unit(across)
        if side == "left":
            normal = -normal
        fist = torch.as_tensor(self.library("fist", side), dtype=self.hand.dtype)[None]
        tips_fist = self._pose_forward(zero, fist, zero, side).joints[0, [8, 12]].detach().numpy()
        if np.dot(tips_fist.mean(0) - k[[8, 12]].mean(0), normal) < 0:
            normal = -normal
        # An orthonormal frame whatever the hand's proportions: the thumb axis is normal x finger,
        # on the side of the thumb tip (the tip may lie nearly along the fingers).
        normal = _unit(_project_perp(normal, finger))
        thumb = _unit(np.cross(normal, finger))
        if np.dot(thumb, k[4] - wrist) < 0:
            thumb = -thumb
        centre = 0.5 * (wrist + middle) * 0.8 + 0.01 * normal
        return centre, normal, finger, thumb

    def palm_rotation(
        self, side: str, finger: np.ndarray, normal: np.ndarray, thumb: np.ndarray
    ) -> np.ndarray:
        """Wrist rotation (3, 3) that turns the rest palm frame onto (finger, normal, thumb)."""
        _, n0, f0, t0 = self.palm_frame(side)
        src = np.stack([f0, n0, t0], axis=1)
        dst = np.stack([finger, normal, thumb], axis=1)
        rot = dst @ np.linalg.inv(src)
        u, _, vt = np.linalg.svd(rot)  # nearest proper rotation
        return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt

    # -------------------------------------------------------------- initial pose
    def _grasp_centre(self, gtype: GraspType, side: str) -> np.ndarray:
        """Hand-frame point (rest wrist frame) that should sit on the grasped region."""
        closed = torch.as_tensor(self.library(gtype.closed_pose, side), dtype=self.hand.dtype)[None]
        zero = torch.zeros(1, 3, dtype=self.hand.dtype)
        out = self._pose_forward(zero, closed, zero, side)
        tip_index = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "pinky": 20}
        pts = [out.joints[0, tip_index[f]].detach().double().numpy() for f in gtype.contact_fingers]
        centre, normal, _, _ = self.palm_frame(side)
        if gtype.palm_contact:
            pts.append(centre)
            return np.mean(pts, axis=0)
        return np.mean(pts, axis=0)

    def initial_pose(
        self,
        region: GraspRegion,
        gtype: GraspType,
        side: str,
        hand_from: np.ndarray,
        forward: np.ndarray,
        offset: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rotation matrix (3,3), transl (3,), approach (3,)) for the region, in object frame;
        ``offset`` moves the grasp's centre off the region's (the two hands of a pair)."""
        up = np.array([0.0, 0.0, 1.0])
        axis = _unit(np.asarray(region.axis, float))
        center = np.asarray(region.center, float)
        if offset is not None:
            center = center + np.asarray(offset, float)
        approach = _unit(center - hand_from)
        if region.kind in WRAP_KINDS:
            normal = _project_perp(approach - 0.8 * up * (abs(axis[2]) < 0.7), axis)
            if np.linalg.norm(normal) < 1e-6:
                normal = _project_perp(np.array([0.0, 1.0, 0.0]), axis)
            normal = _unit(normal)
            # Thin parts are wrapped around their axis; wide ones are held on the near side.
            reach = 0.028 if gtype.name in ("power", "hook") else 0.012
            target = center - normal * max(0.0, float(region.radius) - reach)
            thumbs = [axis, -axis]
        else:
            normal = -axis
            target = center - axis * min(0.02, 0.5 * max(region.radius, 0.01))
            f0 = _unit(_project_perp(forward, normal))
            if np.linalg.norm(f0) < 1e-6:
                f0 = _unit(_project_perp(approach, normal))
            t_right = np.cross(f0, normal)
            thumbs = [t_right if side == "right" else -t_right]
        best = None
        for thumb in thumbs:
            thumb = _unit(_project_perp(thumb, normal))
            finger = np.cross(normal, thumb) if side == "right" else np.cross(thumb, normal)
            score = float(np.dot(finger, forward)) + 0.3 * float(np.dot(thumb, up))
            if best is None or score > best[0]:
                best = (score, finger, thumb)
        _, finger, thumb = best
        rot = self.palm_rotation(side, finger, normal, thumb)
        centre_local = self._grasp_centre(gtype, side)
        j0 = self.hand.rest_joints(side)[0].detach().double().numpy()
        # forward(): world = R (x - j0) + j0 + transl
        transl = target - j0 - rot @ (centre_local - j0)
        return rot, transl, normal

    # -------------------------------------------------------------- optimisation
    def synthesize(
        self,
        mesh: ObjectMesh,
        sdf: SDFGrid,
        region: GraspRegion,
        side: str,
        hand_from: np.ndarray,
        grasp_type: str,
        *,
        forward: np.ndarray | None = None,
        seed: int = 0,
        max_penetration: float = 0.002,
        contact_tol: float = CONTACT_DISTANCE_M,
        offset: np.ndarray | None = None,
    ) -> GraspResult:
        """Optimise a grasp of ``region`` by ``side`` coming from ``hand_from`` (object frame),
        centred ``offset`` (m, object frame) away from the region's centre when given."""
        gtype = GRASP_TYPES[grasp_type]
        forward = np.array([0.0, 1.0, 0.0]) if forward is None else _unit(np.asarray(forward))
        gen = torch.Generator().manual_seed(seed)
        dtype = torch.float32
        rot0, transl0, approach = self.initial_pose(region, gtype, side, hand_from, forward, offset)
        b = self.candidates
        open_full = torch.as_tensor(self.library(gtype.open_pose, side), dtype=dtype)
        closed_full = torch.as_tensor(self.library(gtype.closed_pose, side), dtype=dtype)
        # Candidates: jitter roll about the palm normal and the offset along it.
        jitter_rot = 0.25 * (torch.rand(b, 3, generator=gen, dtype=dtype) - 0.5)
        jitter_rot[0] = 0.0
        rot0_t = torch.as_tensor(rot0, dtype=dtype)
        base_rot = axis_angle_to_matrix(jitter_rot) @ rot0_t
        transl_init = torch.as_tensor(transl0, dtype=dtype).expand(b, 3).clone()
        transl_init += 0.01 * (torch.rand(b, 3, generator=gen, dtype=dtype) - 0.5)
        transl_init[0] = torch.as_tensor(transl0, dtype=dtype)
        # Back off along the approach so fingers start outside, then let contact pull in.
        approach_t = torch.as_tensor(approach, dtype=dtype)
        transl_init -= 0.01 * approach_t

        delta_rot = torch.zeros(b, 3, dtype=dtype, requires_grad=True)
        delta_t = torch.zeros(b, 3, dtype=dtype, requires_grad=True)
        closure = torch.full((b, 5), 0.35, dtype=dtype, requires_grad=True)
        opt = torch.optim.Adam([delta_rot, delta_t, closure], lr=0.01)
        segments = self._finger_segments(side)
        palm_ids = self._palm[side]
        contact_idx = [FINGERS.index(f) for f in gtype.contact_fingers]
        finger_cols = {
            f: torch.tensor([3 * (j - 1) + c for j in FINGER_JOINTS[f] for c in range(3)])
            for f in FINGERS
        }
        limits = None
        if self.hand.has_joint_limits(side):
            lim = torch.as_tensor(self.hand.model_data(side).joint_limits, dtype=dtype)
            limits = lim.reshape(45, 2)

        def pose_from(closure_v: torch.Tensor) -> torch.Tensor:
            full = open_full.expand(b, 45).clone()
            for k, f in enumerate(FINGERS):
                cols = finger_cols[f]
                c = closure_v[:, k : k + 1].clamp(0.0, 1.3)
                full[:, cols] = open_full[cols] + c * (closed_full[cols] - open_full[cols])
            if limits is not None:
                full = torch.maximum(torch.minimum(full, limits[:, 1]), limits[:, 0])
            return full

        def evaluate() -> tuple[HandOutput, torch.Tensor, torch.Tensor, torch.Tensor]:
            rot = axis_angle_to_matrix(delta_rot) @ base_rot
            orient = matrix_to_axis_angle(rot)
            transl = transl_init + delta_t
            full = pose_from(closure)
            out = self._pose_forward(orient, full, transl, side)
            return out, orient, transl, full

        steps = self.steps
        for step in range(steps):
            out, _, _, _ = evaluate()
            verts = out.vertices  # (b, V, 3)
            d = sdf.query(verts)  # (b, V)
            pen = torch.relu(-d)
            loss_pen = 400.0 * (pen**2).sum(1) + 20.0 * pen.amax(1)
            table = torch.relu(0.002 - verts[..., 2])
            loss_table = 400.0 * (table**2).sum(1)
            contact_terms = []
            for k in contact_idx:
                seg_d = d[:, segments[FINGERS[k]]]
                contact_terms.append(torch.relu(seg_d.amin(1)) ** 2 + 0.1 * seg_d.amin(1).abs())
            loss_contact = 300.0 * torch.stack(contact_terms, 1).sum(1)
            if gtype.palm_contact and palm_ids.numel() > 0:
                palm_d = torch.relu(d[:, palm_ids].amin(1))
                loss_contact = loss_contact + 100.0 * palm_d**2
            loss_reg = 0.5 * (delta_rot**2).sum(1) + 20.0 * (delta_t**2).sum(1)
            loss = (loss_pen + loss_table + loss_contact + loss_reg).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step == steps // 2:
                for group in opt.param_groups:
                    group["lr"] = 0.004

        with torch.no_grad():
            out, orient, transl, full = evaluate()
        verts = out.vertices.detach().double().numpy()
        results = []
        for i in range(b):
            sd = mesh.signed_distance(verts[i])
            pen = float(max(0.0, -sd.min()))
            fingers = sum(
                int(np.min(np.abs(sd[segments[FINGERS[k]].numpy()])) < contact_tol)
                for k in contact_idx
            )
            clearance = float(verts[i][:, 2].min())
            ok = pen <= max_penetration and clearance > -0.001
            results.append((ok, fingers, -pen, i, pen, clearance))
        results.sort(key=lambda r: (r[0], r[1], r[2]), reverse=True)
        _, fingers, _, i, pen, clearance = results[0]
        return GraspResult(
            side=side,
            grasp_type=grasp_type,
            region_kind=region.kind,
            global_orient=orient[i].detach().double().numpy(),
            transl=transl[i].detach().double().numpy(),
            hand_pose=full[i].detach().double().numpy(),
            open_pose=open_full.double().numpy(),
            approach=approach,
            max_penetration=pen,
            fingers_in_contact=fingers,
            table_clearance=clearance,
            info={"candidates": float(b), "steps": float(steps)},
        )
