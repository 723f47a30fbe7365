"""Scene-aware sampling with a model's own weights: the goal the prompt names, the scene's SDF.

A model without a scene encoder (the shipped one) generates on an empty table. Scene guidance
makes it use a scene anyway, at sampling time, through the samplers' step callbacks and the
post-processing's support hook (:mod:`hoisynth.pipeline.scene_hooks`):

1. **Goal** (:func:`resolve_goal`): the goal region the prompt names, found by its phrase ("on
   the top shelf", "to the left of the red box") or by its words (``shelf``; a side, ``box`` and
   the box's colour); a prompt that names a shelf or a box the scene has no goal for, or that
   fits several goals equally, is refused in one line; a prompt that names no place gets no goal
   (the other terms still run).
2. **Object path** (term ``"goal_path"``): a lift - carry - lower path for the object's base
   centre from where it stands at the grasp to a point of the goal region where it stands clear
   of everything but its support (:func:`~hoisynth.scene.paths.choose_goal_point`), planned
   against the scene's exact SDF with the ground truth's planner
   (:func:`~hoisynth.scene.paths.plan_carry`: the lowest carry height whose path clears every
   part by ``carry_margin``), timed over the frames after the grasp (still, lift, carry, lower,
   set down, rest), upright. It enters the flow sampling of the interaction stage by imputing
   the object columns of every clean estimate (DiffH2O eq. 5 applied to a path: the network sees
   a state consistent with the path and fills in the hands around it) and setting them exactly
   on the finished sample. ``path="straight"`` is the ablation without the SDF: lift 6 cm above
   the higher end, straight over, down (it goes through what stands in the way).
3. **Hand clearance** (term ``"hand_clearance"``): on every clean estimate, each hand's wrist
   frame carries a rigid sample of its rest-pose vertices; where one is closer than
   ``hand_margin`` to a part other than the table (the post-processing lifts hands above the
   table), the hand's translation is moved out along the SDF gradient at its deepest point
   (a projection, scale-free), while ``progress < clearance_until``.
4. **Support** (``support``): the height of the part under the object (a shelf board's top,
   a box's), which the post-processing puts a released object down on instead of the table.
5. **Finish** (term ``"hand_pushout"``): after the post-processing, hand vertices still inside a
   part other than the table (exact, every vertex) are pushed out by a smooth translation.

:data:`TERMS` is the table of terms (swappable: ``SceneGuidance(..., terms=(...))``);
:data:`PRESETS` names the two used in the docs: ``full`` (all terms) and ``goal`` (the goal by a
straight path, the support, no SDF term).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from hoisynth.scene.format import GoalRegion, Scene, SceneError
from hoisynth.scene.sampler import COLOURS

if TYPE_CHECKING:
    from hoisynth.data.sequence import HOISequence
    from hoisynth.generative.sampling import StepCallback, StepState
    from hoisynth.hands.base import HandModel
    from hoisynth.pipeline.scene_hooks import GuideContext


# ---------------------------------------------------------------------------- the goal
def _words(text: str) -> list[str]:
    return re.findall(r"[a-z]+", text.lower())


def resolve_goal(text: str, scene: Scene) -> GoalRegion | None:
    """The goal region of ``scene`` that ``text`` names, or None when the text names no place.

    A goal's phrase in the text picks it ("... sets it down on the top shelf"). Else the place
    words: "left/right of the [colour] box" picks the goal on that side of the box of that
    colour (any box's, without a colour), "on/onto the [top] shelf" the shelf goal. Raises
    :class:`SceneError` when the text names a place the scene has no goal for, or one that fits
    several goals (name the box's colour)."""
    low = " ".join(_words(text))
    for goal in scene.goals:  # the phrase itself
        if " ".join(_words(goal.phrase)) in low:
            return goal
    side = re.search(r"\b(left|right) of\b((?: [a-z]+){0,3})", low)
    if side is not None:
        after = side.group(2).split()
        colour = next((w for w in after if w in COLOURS), None)
        what = f"{side.group(1)} of the {colour + ' ' if colour else ''}box"
        found = [
            g
            for g in scene.goals
            if {side.group(1), "of"} <= set(_words(g.phrase))
            and (colour is None or colour in _words(g.phrase))
        ]
    elif re.search(r"\b(on|onto)\b(?: [a-z]+){0,3} shelf\b", low):
        what = "on the shelf"
        found = [g for g in scene.goals if "shelf" in _words(g.phrase)]
        if len(found) > 1 and "top" in low.split():
            found = [g for g in found if "top" in _words(g.phrase)] or found
    else:
        return None
    if not found:
        have = "; ".join(f"'{g.phrase}'" for g in scene.goals) or "none"
        raise SceneError(
            f"the prompt names a place ('{what}') that the scene has no goal region for "
            f"(its goals: {have}); name one of them, or leave the place out"
        )
    if len(found) > 1:
        raise SceneError(
            f"the prompt's place ('{what}') fits several goal regions "
            f"({', '.join(repr(g.phrase) for g in found)}); name one (e.g. the box's colour)"
        )
    return found[0]


# ---------------------------------------------------------------------------- the support
def support_surface(scene: Scene, reach: float = 0.03) -> Callable[[np.ndarray], np.ndarray]:
    """``positions (T, 3) -> (T,)``: the top of the highest part (not the wall) under each
    position and at most ``reach`` above it (a shelf board the object sits on or just above), else
    0 (the table)."""
    parts = [p for p in scene.parts if p.label not in ("table", "wall")]

    def support(positions: np.ndarray) -> np.ndarray:
        p = np.asarray(positions, np.float64).reshape(-1, 3)
        out = np.zeros(len(p))
        for part in parts:
            local = part.to_local(p)
            inside = np.all(np.abs(local[:, :2]) <= part.half_size[:2] + 1e-6, axis=1)
            ok = inside & (part.top <= p[:, 2] + reach)
            out = np.where(ok, np.maximum(out, part.top), out)
        return out

    return support


# ---------------------------------------------------------------------------- the terms
@dataclass
class SceneGuidanceConfig:
    """Settings of :class:`SceneGuidance` (metres; fractions of the frames after the grasp)."""

    terms: tuple[str, ...] = ("goal_path", "hand_clearance", "hand_pushout")
    path: str = "planned"  # "planned" (clears the scene) or "straight" (the ablation)
    carry_margin: float = 0.04
    hand_margin: float = 0.01
    clearance_until: float = 1.0
    hand_points: int = 256
    #: the carry path and the goal point cleared by the object and the holding hands' posed
    #: vertices at the grasp (the grasp stage's output), the fingers held as at the grasp over
    #: the carry, and the holding hands taken back by a path that clears the scene after the
    #: release; False: the object alone (the hands follow, unplanned)
    hand_geometry: bool = True
    #: the hand clearance term poses each hand's mesh per frame (False: a rigid rest-pose
    #: stand-in of ``hand_points`` vertices in the wrist frame)
    posed_hands: bool = True
    #: still, up, over, lower, down, rest: shares of the frames after the release
    return_timing: tuple[float, ...] = (0.05, 0.25, 0.35, 0.15, 0.1, 0.1)
    #: with a planned object track, the hands' translations after the grasp smoothed over this
    #: many frames (sigma) after the post-processing (0: not)
    smooth_hands: float = 1.5
    #: still, lift, carry, lower, set down, rest: shares of the frames after the grasp
    timing: tuple[float, ...] = (0.04, 0.16, 0.30, 0.14, 0.10, 0.26)
    support: bool = True


PRESETS: dict[str, SceneGuidanceConfig] = {
    "full": SceneGuidanceConfig(),
    "goal": SceneGuidanceConfig(terms=("goal_path",), path="straight"),
}


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def timed_path(waypoints: list[np.ndarray], frames: int, timing: tuple[float, ...]) -> np.ndarray:
    """(frames, 3) positions: still at the first waypoint for ``timing[0]`` of the frames, then
    one eased segment per waypoint pair (shares ``timing[1:-1]``), then still at the last."""
    w = np.asarray(timing, float)
    if len(w) != len(waypoints) + 1:
        raise SceneError(
            f"timing has {len(w)} shares for {len(waypoints)} waypoints; give waypoints + 1"
        )
    edges = np.concatenate([[0.0], np.cumsum(w / w.sum())]) * (frames - 1)
    t = np.arange(frames, dtype=float)
    out = np.repeat(np.asarray(waypoints[0], float)[None], frames, 0)
    for k in range(len(waypoints) - 1):
        a, b = edges[k + 1], edges[k + 2]
        s = _smoothstep((t - a) / max(b - a, 1e-9))[:, None]
        seg = (t >= a)[:, None]
        out = np.where(seg, waypoints[k] + s * (waypoints[k + 1] - waypoints[k]), out)
    return out


def _straight_path(start: np.ndarray, goal: np.ndarray, lift: float = 0.06) -> list[np.ndarray]:
    h = max(start[2], goal[2]) + lift
    up = np.array([start[0], start[1], h])
    over = np.array([goal[0], goal[1], h])
    near = goal + np.array([0.0, 0.0, 0.03])
    return [start, up, over, near, goal]


def posed_hand_vertices(
    hand_model: HandModel,
    raw: torch.Tensor,
    slices: dict[str, slice],
    side: str,
    origin: np.ndarray,
    every: int = 1,
) -> torch.Tensor:
    """World vertices (N, V, 3) (every ``every``-th) of one hand posed by de-normalised feature
    rows ``raw`` (N, D): wrist rotation (6D), PCA finger pose, translation relative to
    ``origin`` (the object's place at the grasp, the position features' origin). A parametric
    hand skins only those vertices (the same numbers as its ``forward``, at a fraction of the
    cost); any other hand model is posed whole and sampled."""
    from hoisynth.geometry.rotations import rotation_6d_to_axis_angle

    dtype = hand_model.dtype
    every = max(int(every), 1)
    with torch.no_grad():
        orient = rotation_6d_to_axis_angle(raw[:, slices[f"{side}.rot6d"]].to(dtype))
        coeffs = raw[:, slices[f"{side}.pose"]].to(dtype)
        comps = torch.as_tensor(
            hand_model.model_data(side).pca_components[: coeffs.shape[1]], dtype=dtype
        )
        # forward's input is the pose relative to the model's mean: the PCA part alone
        pose = coeffs @ comps
        transl = raw[:, slices[f"{side}.transl"]].to(dtype) + torch.as_tensor(origin, dtype=dtype)
        buf = getattr(hand_model, "_buf", None)
        if buf is None or getattr(hand_model, "use_pca", False):
            out = hand_model.forward(orient, pose, transl, side=side)
            return out.vertices[:, ::every].float()
        from hoisynth.hands.lbs import skin

        full = hand_model.decode_hand_pose(pose, side)
        n = orient.shape[0]
        joints = torch.cat([orient, full], dim=1).reshape(n, -1, 3)
        ids = torch.arange(0, buf(side, "v_template").shape[0], every)
        res = skin(
            joints,
            torch.zeros(n, hand_model.num_betas, dtype=dtype),
            buf(side, "v_template"),
            buf(side, "shapedirs"),
            buf(side, "posedirs"),
            buf(side, "j_regressor"),
            buf(side, "skin_weights"),
            hand_model._parents[side],
            vertex_ids=ids,
            has_posedirs=hand_model._has_posedirs[side],
        )
    return (res.vertices + transl[:, None]).float()


_SIDES = ("right", "left")


class _PathImpute:
    """The object columns of every clean estimate replaced by the path, and the holding hands
    carried rigidly with it from the grasp to the release; exact on the finished sample.

    With the grasp (``grasp``: per side the wrist's offset to the object, its rotation and the
    finger pose of the grasp stage's last frame) the holding hands keep exactly that pose over
    the carry (the geometry the path was planned with); without it, the offset and rotation the
    estimate has at the grasp frame. After the release a holding hand follows its planned return
    path (``returns``: per side (B, R, 3) translations and (B,) whether one was found) while its
    rotation and fingers blend back into the network's own motion; without one it blends back
    entirely."""

    needs_grad = False

    def __init__(
        self,
        values: torch.Tensor,
        mask: torch.Tensor,
        ctx: GuideContext,
        carried: tuple[int, int],
        holders: torch.Tensor | None,
        grasp: dict[str, tuple[torch.Tensor, ...]] | None = None,
        returns: dict[str, tuple[torch.Tensor, torch.Tensor]] | None = None,
        rise: int | None = None,
    ) -> None:
        self.values, self.mask = values, mask
        self.mean, self.std = ctx.stage.mean.float(), ctx.stage.std.float()
        sl = ctx.features.slices()
        self.obj = sl["object.position"]
        self.hand = {s: (sl[f"{s}.transl"], sl[f"{s}.rot6d"], sl[f"{s}.pose"]) for s in _SIDES}
        self.a, self.b = carried
        self.holders = holders  # (B, 2) bool (right, left), or None: the nearer hand
        self.grasp, self.returns = grasp, returns
        self.frames = ctx.frames
        rest = np.arange(self.b + 1, self.frames)
        w = _smoothstep((rest - self.b) / max(self.frames - 1 - self.b, 1))
        self.back = torch.as_tensor(w, dtype=torch.float32)[None, :, None]  # (1, R, 1)
        held = np.arange(self.a, self.b + 1)
        r = _smoothstep((held - self.a) / max((rise or self.a) - self.a, 1))
        self.rise = torch.as_tensor(r, dtype=torch.float32)[None, :]  # (1, H)

    def _uses(self, raw: torch.Tensor, obj: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.holders is not None:
            return {s: self.holders[:, i] for i, s in enumerate(_SIDES)}
        a = self.a
        dist = {s: (raw[:, a, c[0]] - obj[:, a]).norm(dim=-1) for s, c in self.hand.items()}
        return {"right": dist["right"] <= dist["left"], "left": dist["left"] < dist["right"]}

    def _apply(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.where(self.mask, self.values, x)
        raw = out * self.std + self.mean
        a, b, end = self.a, self.b, self.frames
        obj = raw[:, :, self.obj]
        for s, use in self._uses(raw, obj).items():
            if not bool(use.any()):
                continue
            c_t, c_r, c_p = self.hand[s]
            carried = raw.clone()
            if self.grasp is not None:
                offset, rot, pose, up = self.grasp[s]
                offset = offset[:, None] + torch.zeros(3).index_fill(0, torch.tensor([2]), 1.0) * (
                    up[:, None, None] * self.rise[..., None]
                )  # (B, H, 3): raised over the lift by what keeps the fingers above the base
                carried[:, a : b + 1, c_p] = pose[:, None]
                blend = (c_r, c_p)
            else:
                offset, rot = (raw[:, a, c_t] - obj[:, a])[:, None], raw[:, a, c_r]
                blend = (c_r,)
            carried[:, a : b + 1, c_t] = obj[:, a : b + 1] + offset
            carried[:, a : b + 1, c_r] = rot[:, None]
            w = self.back
            for cols in (c_t, *blend):  # after the release: back into the hand's own motion
                carried[:, b + 1 : end, cols] = (1 - w) * carried[:, b : b + 1, cols] + w * raw[
                    :, b + 1 : end, cols
                ]
            if self.returns is not None and s in self.returns:
                path, ok = self.returns[s]
                carried[:, b + 1 : end, c_t] = torch.where(
                    ok[:, None, None], path, carried[:, b + 1 : end, c_t]
                )
            norm = (carried - self.mean) / self.std
            sel = use[:, None, None]
            out = out.clone()
            for cols in (c_t, c_r, c_p):
                out[:, a:end, cols] = torch.where(sel, norm[:, a:end, cols], out[:, a:end, cols])
        return out

    def __call__(self, state: StepState) -> Any:
        from hoisynth.generative.sampling import StepUpdate

        if state.phase == "post":
            return StepUpdate(x_clean=self._apply(state.x_clean))
        if state.phase == "final":
            return StepUpdate(x=self._apply(state.x))
        return None


def _sdf_and_normal(
    scene: Scene, points: np.ndarray, exclude: tuple[str, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For points (..., V, 3): the signed distances (..., V), and per leading index the deepest
    point's index (...,) and the unit SDF gradient there (..., 3) (the SDF of all points without
    gradients, the gradient only where it is used)."""
    d = scene.sdf(points, exclude=exclude)
    idx = d.argmin(axis=-1)
    worst = np.take_along_axis(points, idx[..., None, None], axis=-2)[..., 0, :]
    at = torch.as_tensor(worst, dtype=torch.float64).requires_grad_(True)
    with torch.enable_grad():
        (grad,) = torch.autograd.grad(scene.sdf(at, exclude=exclude).sum(), at)
    g = grad.numpy()
    return d, idx, g / np.maximum(np.linalg.norm(g, axis=-1, keepdims=True), 1e-9)


class _HandClearance:
    """Each hand's translation moved out of the scene's parts on the clean estimate.

    With ``posed`` each hand's mesh is posed per frame from the estimate (wrist, fingers; every
    k-th of its vertices, about ``n_points``), once per step; else a rigid sample of its
    rest-pose vertices in the wrist frame stands in for it. Per frame the hand is moved along the
    SDF gradient at its deepest point by that point's deficit to ``margin``, re-measured up to
    4 times (the shifted geometry: a translation does not change it)."""

    needs_grad = False

    def __init__(
        self,
        scene: Scene,
        ctx: GuideContext,
        margin: float,
        until: float,
        n_points: int,
        posed: bool = False,
    ) -> None:
        self.scene, self.ctx, self.margin, self.until = scene, ctx, margin, until
        self.posed = posed
        self.exclude = tuple(p.name for p in scene.parts if p.label == "table")
        sl = ctx.features.slices()
        self.slices = sl
        self.sides = [s for s in _SIDES if f"{s}.transl" in sl]
        self.cols = {s: (sl[f"{s}.transl"], sl[f"{s}.rot6d"]) for s in self.sides}
        self.local: dict[str, torch.Tensor] = {}
        self.pivot: dict[str, torch.Tensor] = {}
        hm = ctx.hand_model
        self.every = 1
        for s in self.sides:
            pose = torch.zeros(1, 45, dtype=hm.dtype)
            if not hm.flat_hand_mean:
                pose = hm.encode_hand_pose(pose, s)
            with torch.no_grad():
                out = hm.forward(torch.zeros(1, 3, dtype=hm.dtype), pose, side=s)
            verts = out.vertices[0].double()
            self.every = max(len(verts) // max(n_points, 1), 1)
            pivot = hm.rest_joints(s).reshape(-1, 3)[0].double()
            idx = torch.linspace(0, len(verts) - 1, min(n_points, len(verts))).long()
            self.local[s] = (verts[idx] - pivot).float()  # about the wrist joint
            self.pivot[s] = pivot.float()
        self.mean = ctx.stage.mean.float()
        self.std = ctx.stage.std.float()
        self.origin = torch.as_tensor(ctx.object_position, dtype=torch.float32)
        self.frames = slice(0, ctx.frames)
        self.iterations = 4

    def points(self, x: torch.Tensor, side: str) -> torch.Tensor:
        """(B, T, V, 3) world points of one hand in the de-normalised estimate ``x``."""
        from hoisynth.geometry.rotations import rotation_6d_to_matrix

        c_t, c_r = self.cols[side]
        if self.posed:
            rows = x[:, self.frames]
            b, t = rows.shape[:2]
            verts = posed_hand_vertices(
                self.ctx.hand_model, rows.reshape(b * t, -1), self.slices, side,
                self.ctx.object_position, self.every,
            )  # fmt: skip
            return verts.reshape(b, t, -1, 3)
        transl = x[:, self.frames, c_t]  # (B, T, 3), relative to the object's start
        rot = rotation_6d_to_matrix(x[:, self.frames, c_r])  # (B, T, 3, 3)
        wrist = transl + self.pivot[side] + self.origin
        return torch.einsum("btij,vj->btvi", rot, self.local[side]) + wrist[:, :, None]

    def push(self, x_norm: torch.Tensor) -> torch.Tensor:
        """The normalised state/estimate with the hands moved out (same shape)."""
        out = x_norm.clone()
        x = out.float() * self.std + self.mean
        for s in self.sides:
            c_t, _ = self.cols[s]
            base = self.points(x, s).detach().double().numpy()  # (B, T, V, 3)
            shift = np.zeros((*base.shape[:2], 3))
            active = np.ones(base.shape[:2], bool)
            for _ in range(self.iterations):  # other points may be inside too
                if not active.any():
                    break
                pts = base[active] + shift[active][:, None]
                d, idx, normal = _sdf_and_normal(self.scene, pts, self.exclude)
                deficit = np.maximum(self.margin - d.min(axis=-1), 0.0)  # (A,)
                step = np.zeros_like(shift)
                step[active] = normal * deficit[:, None]
                shift += step
                moved = np.zeros_like(active)
                moved[active] = deficit > 0
                active = moved  # only the frames that moved can be within the margin still
            if shift.any():
                delta = torch.as_tensor(shift, dtype=torch.float32) / self.std[c_t]
                out[:, self.frames, c_t] = out[:, self.frames, c_t] + delta
        return out

    def __call__(self, state: StepState) -> Any:
        from hoisynth.generative.sampling import StepUpdate

        if state.phase == "post" and state.progress < self.until:
            return StepUpdate(x_clean=self.push(state.x_clean))
        if state.phase == "final":
            return StepUpdate(x=self.push(state.x))
        return None


#: at most about this many object vertices probe the planned paths (every k-th)
PLAN_POINTS = 400


def _holding_sides(ctx: GuideContext, a: int) -> list[tuple[str, ...] | None]:
    """Per sample the hands that carry the object: the ones the prompt names, else the one
    whose wrist is nearer the object at the grasp (from the grasp stage's output; None without
    it: decided on each estimate)."""
    from hoisynth.text.prompt import parse_prompt

    named = parse_prompt(ctx.text).hands
    if named:
        sides = ("right", "left") if named == "both" else (named,)
        return [sides] * ctx.num_samples
    if ctx.prefix is None:
        return [None] * ctx.num_samples
    sl = ctx.features.slices()
    out: list[tuple[str, ...] | None] = []
    for b in range(ctx.num_samples):
        d = {s: float(ctx.prefix[b, a, sl[f"{s}.transl"]].norm()) for s in _SIDES}
        out.append(("right",) if d["right"] <= d["left"] else ("left",))
    return out


def _plan(
    scene: Scene,
    start: np.ndarray,
    target: np.ndarray,
    local: np.ndarray,
    rng: np.random.Generator,
    margins: tuple[float, ...],
    min_lift: float = 0.06,
    max_height: float = 0.6,
) -> tuple[Any, float | None]:
    """The first carry plan that clears the scene by one of ``margins`` (widest first)."""
    from hoisynth.scene.paths import plan_carry

    for margin in margins:
        plan = plan_carry(
            start, target, local, scene, rng, margin=margin, min_lift=min_lift,
            max_height=max_height,
        )  # fmt: skip
        if plan is not None:
            return plan, margin
    return None, None


def _goal_path_term(guide: SceneGuidance, ctx: GuideContext) -> StepCallback | None:
    """The object path to the goal as an imputation of the object columns (module docstring)."""
    if guide.goal is None:
        return None
    from hoisynth.scene.paths import choose_goal_point

    cfg = guide.config
    rng = np.random.default_rng([int(ctx.seed), 17])
    verts = np.asarray(ctx.mesh.vertices, np.float64)
    verts = verts[:: max(len(verts) // PLAN_POINTS, 1)]  # the planner's probe
    start = np.asarray(ctx.object_position, np.float64).copy()
    a = ctx.grasp_frames - 1
    after = ctx.frames - a
    release = a + int(round(float(np.cumsum(cfg.timing)[-2] / np.sum(cfg.timing)) * (after - 1)))
    release = min(release, ctx.frames - 1)
    sl = ctx.features.slices()
    holders = _holding_sides(ctx, a)
    use_hands = cfg.hand_geometry and ctx.prefix is not None and cfg.path == "planned"
    n = ctx.num_samples
    raw = torch.zeros(n, ctx.window, ctx.stage.mean.numel())
    raw[:, :, sl["object.rot6d"]] = torch.tensor([1.0, 0, 0, 0, 1.0, 0])
    grasp: dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] | None = None
    returns: dict[str, tuple[torch.Tensor, torch.Tensor]] | None = None
    if use_hands:
        prefix = ctx.prefix.float()
        grasp = {
            s: (prefix[:, a, sl[f"{s}.transl"]], prefix[:, a, sl[f"{s}.rot6d"]],
                prefix[:, a, sl[f"{s}.pose"]])
            for s in _SIDES
        }  # fmt: skip
        rest = ctx.frames - release  # the release frame and the frames after it
        returns = {
            s: (torch.zeros(n, rest - 1, 3), torch.zeros(n, dtype=torch.bool)) for s in _SIDES
        }
    # the hands' way back clears every part but the table (the post-processing lifts them)
    free = Scene([p for p in guide.scene.parts if p.label != "table"] or guide.scene.parts)
    plans = []
    lift = np.zeros(n)  # the holding hands raised over the lift to clear the object's base
    for b in range(n):
        hands: dict[str, np.ndarray] = {}
        if use_hands and holders[b] is not None:
            for s in holders[b]:
                v = posed_hand_vertices(ctx.hand_model, ctx.prefix[b, a : a + 1], sl, s, start, 8)
                hands[s] = v[0].double().numpy() - start  # the object's frame at the grasp
        carried = verts
        if hands:  # the hands as the post-processing leaves them: not under the table
            held = np.concatenate(list(hands.values()))
            up = max(-float(held[:, 2].min()), 0.0) + 0.002
            lift[b] = up
            hands = {s: hv + [0.0, 0.0, up] for s, hv in hands.items()}
            carried = np.concatenate([verts, held + [0.0, 0.0, up]])
        target = None
        for local in (carried, verts) if hands else (verts,):
            target = choose_goal_point(guide.goal, local, guide.scene, rng, margin=0.005)
            if target is not None:
                break
        if target is None:  # the region is too small for the object: its centre
            target = guide.goal.center.copy()
        fallback, clearance, margin = None, "object", None
        if cfg.path == "straight":
            way = _straight_path(start, target)
            height = float(way[1][2])
        elif cfg.path == "planned":
            margins = (cfg.carry_margin, 0.02, 0.005)  # the widest clearance that is possible
            plan = None
            if hands:
                plan, margin = _plan(guide.scene, start, target, carried, rng, margins)
                clearance = "object and hands" if plan is not None else clearance
            if plan is None:
                plan, margin = _plan(guide.scene, start, target, verts, rng, margins)
            if plan is None:  # nothing clears: the straight path, said in the metadata
                way = _straight_path(start, target, lift=0.1)
                height, fallback = float(way[1][2]), "straight (no clear carry path)"
            else:
                way, height = plan.waypoints, plan.height
        else:
            raise SceneError(f"unknown scene guidance path {cfg.path!r}; use planned or straight")
        path = timed_path([np.asarray(w, float) for w in way], after, cfg.timing)
        raw[b, a : ctx.frames, sl["object.position"]] = torch.as_tensor(
            path - start, dtype=torch.float32
        )
        back = {}
        for s, hv in hands.items():  # the holding hand's way back after the release
            assert returns is not None and ctx.prefix is not None
            off = ctx.prefix[b, a, sl[f"{s}.transl"]].double().numpy() + [0.0, 0.0, lift[b]]
            wrist = path[release - a] + off  # world, where it lets go
            home = ctx.prefix[b, 0, sl[f"{s}.transl"]].double().numpy() + start
            local = hv - off  # about the wrist's translation
            top = max(wrist[2], home[2]) + 0.3
            plan, m = _plan(free, wrist, home, local, rng, (0.02, 0.005), 0.04, top)
            if plan is None:
                back[s] = None
                continue
            go = timed_path([np.asarray(w, float) for w in plan.waypoints],
                            ctx.frames - release, cfg.return_timing)  # fmt: skip
            returns[s][0][b] = torch.as_tensor(go[1:] - start, dtype=torch.float32)
            returns[s][1][b] = True
            back[s] = m
        plans.append({
            "goal": guide.goal.name, "path": fallback or cfg.path,
            "target": [round(float(v), 4) for v in target],
            "carry_height": round(float(height), 4), "frames": [int(a), int(ctx.frames)],
            "cleared_by": clearance, "margin": margin,
            **({"hands_back": back} if back else {}),
        })  # fmt: skip
    values = ctx.stage.normalize(raw)
    mask = torch.zeros(n, ctx.window, raw.shape[-1], dtype=torch.bool)
    mask[:, a : ctx.frames, sl["object.position"]] = True
    mask[:, a : ctx.frames, sl["object.rot6d"]] = True
    guide.planned = {**plans[0], **({"samples": plans} if n > 1 else {})}
    use = None
    if all(h is not None for h in holders):
        use = torch.tensor([[s in h for s in _SIDES] for h in holders], dtype=torch.bool)
    rise = a + int(round(float(np.sum(cfg.timing[:2]) / np.sum(cfg.timing)) * (after - 1)))
    if grasp is not None:
        up = torch.as_tensor(lift, dtype=torch.float32)
        grasp = {s: (o, r, p, up) for s, (o, r, p) in grasp.items()}
    return _PathImpute(values, mask, ctx, (a, release), use, grasp, returns, rise)


def _hand_clearance_term(guide: SceneGuidance, ctx: GuideContext) -> StepCallback | None:
    cfg = guide.config
    return _HandClearance(
        guide.scene, ctx, cfg.hand_margin, cfg.clearance_until, cfg.hand_points, cfg.posed_hands
    )


#: name -> (guidance, context) -> step callback or None; "hand_pushout" runs after decoding.
TERMS: dict[str, Callable[[SceneGuidance, GuideContext], StepCallback | None] | None] = {
    "goal_path": _goal_path_term,
    "hand_clearance": _hand_clearance_term,
    "hand_pushout": None,
}


def push_hands_out(
    seq: HOISequence,
    scene: Scene,
    hand_model: HandModel,
    margin: float = 0.001,
    passes: int = 3,
    sigma: float = 2.0,
) -> HOISequence:
    """A copy of ``seq`` whose hands are moved (smooth translation offsets) out of every part
    but the table wherever a vertex is deeper than ``margin`` inside one, along the SDF gradient
    at the deepest vertex; re-measured for ``passes`` passes."""
    from hoisynth.geometry.smoothing import gaussian_smooth

    exclude = tuple(p.name for p in scene.parts if p.label == "table")
    if len(exclude) == len(scene.parts):
        return seq
    with torch.inference_mode():
        outs = seq.hand_outputs(hand_model)
    hands = dict(seq.hands)
    for s, o in outs.items():
        verts = o.vertices.detach().double().numpy()
        offset = np.zeros((seq.num_frames, 3))
        for k in range(passes + 1):  # smoothed passes, then one exact
            d, _, n = _sdf_and_normal(scene, verts + offset[:, None], exclude)
            depth = np.maximum(-d.min(axis=1) + margin, 0.0)
            if not (depth > margin).any():
                break
            step = n * np.where(depth > margin, depth, 0.0)[:, None]
            smooth = sigma > 0 and k < passes
            offset += gaussian_smooth(step, sigma, axis=0) if smooth else step
        if offset.any():
            track = seq.hands[s]
            hands[s] = replace(track, transl=(track.transl + offset).astype(np.float32))
    return replace(seq, hands=hands)


def smooth_hand_translations(seq: HOISequence, start: int, sigma: float) -> HOISequence:
    """A copy of ``seq`` whose hands' translations from frame ``start`` on are smoothed over
    time (a Gaussian of ``sigma`` frames; the frames before stay). The contact refinement pulls
    a holding hand onto the object on the frames it counts as moving, which along a slow,
    planned put-down alternate frame by frame: hands 4-5 cm up and down on every other frame,
    into a shelf board on half of them."""
    from hoisynth.geometry.smoothing import gaussian_smooth

    hands = dict(seq.hands)
    for s in seq.present_sides:
        track = seq.hands[s]
        t = np.asarray(track.transl, np.float64).copy()
        lo = max(int(start) - int(np.ceil(3 * sigma)), 0)  # eased in across the start
        smooth = gaussian_smooth(t[lo:], sigma, axis=0)
        w = np.clip((np.arange(lo, len(t)) - lo) / max(start - lo, 1), 0.0, 1.0)[:, None]
        t[lo:] = (1 - w) * t[lo:] + w * smooth
        hands[s] = replace(track, transl=t.astype(np.float32))
    return replace(seq, hands=hands)


def settle_on_support(
    seq: HOISequence, support: Callable[[np.ndarray], np.ndarray] | None, gap: float = 0.008
) -> HOISequence:
    """A copy of ``seq`` whose object, when it ends at rest (its last frames still) less than
    ``gap`` above or below the surface under it, sits on that surface over those frames (the
    post-processing counts an object within its lift threshold as resting and leaves it there,
    a few mm above a shelf board, or lowers it onto the board from a point beside the one it
    ends at)."""
    if support is None:
        return seq
    t = np.asarray(seq.object_transl, np.float64)
    still = np.linalg.norm(t - t[-1], axis=1) < 1e-6
    first = len(t) - int(np.argmin(still[::-1])) if not still.all() else 0
    rot = seq.object_rotations()[-1]
    lowest = float((np.asarray(seq.object_vertices, np.float64) @ rot.T)[:, 2].min() + t[-1, 2])
    drop = lowest - float(support(t[-1:])[0])
    if not (0.0 < abs(drop) < gap):
        return seq
    t = t.copy()
    t[first:, 2] -= drop
    return replace(seq, object_transl=t.astype(np.float32))


@dataclass
class SceneGuidance:
    """A scene guide for ``GenerationConfig.scene_guidance`` (see the module docstring).

    Args:
        scene: the scene in the generation's frame (the object stands at
            ``HOIPipeline.object_position`` at the grasp; :func:`object_centred_scene` moves a
            data set's scene there).
        text: the prompt (its goal is resolved here, so a bad one fails before sampling).
        config: a :class:`SceneGuidanceConfig`, or a preset name (``"full"``, ``"goal"``).
    """

    scene: Scene
    text: str
    config: SceneGuidanceConfig | str = "full"
    goal: GoalRegion | None = field(init=False, default=None)
    planned: dict[str, Any] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.config, str):
            if self.config not in PRESETS:
                raise SceneError(
                    f"unknown scene guidance {self.config!r}; use {' or '.join(PRESETS)}"
                )
            self.config = PRESETS[self.config]
        unknown = [t for t in self.config.terms if t not in TERMS]
        if unknown:
            raise SceneError(f"unknown scene guidance terms {unknown}; use some of {list(TERMS)}")
        self.goal = resolve_goal(self.text, self.scene)

    @property
    def fixes_object_track(self) -> bool:
        """With a goal the object's track is the planned path: the post-processing must not
        rebuild it from where the fingers touch (``consistent_track``), which drops the object
        where a hand seems to let go."""
        return self.goal is not None and "goal_path" in self.config.terms

    @property
    def support(self) -> Callable[[np.ndarray], np.ndarray] | None:
        return support_surface(self.scene) if self.config.support else None

    def sampling_callback(self, context: GuideContext) -> StepCallback | None:
        from hoisynth.generative.sampling import compose

        callbacks = []
        for name in self.config.terms:
            factory = TERMS[name]
            if factory is not None:
                callbacks.append(factory(self, context))
        callbacks = [c for c in callbacks if c is not None]
        return compose(*callbacks) if callbacks else None

    def finish(self, seq: HOISequence, hand_model: HandModel) -> HOISequence:
        if self.config.support:
            seq = settle_on_support(seq, self.support)
        if self.config.smooth_hands > 0 and self.fixes_object_track:
            seq = smooth_hand_translations(
                seq, int(seq.labels.get("grasp_frame", 0)), self.config.smooth_hands
            )
        if "hand_pushout" in self.config.terms:
            seq = push_hands_out(seq, self.scene, hand_model)
        return seq

    def describe(self) -> dict[str, Any]:
        return {
            "mechanism": "guidance",
            "terms": list(self.config.terms),
            "path": self.config.path,
            "goal": None if self.goal is None else self.goal.name,
            **({"plan": dict(self.planned)} if self.planned else {}),
        }
