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
    hand_points: int = 64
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


class _PathImpute:
    """The object columns of every clean estimate replaced by the path, and the holding hands'
    wrists carried rigidly with it (their translation offset to the object and their rotation
    at the grasp frame, as the estimate has them) from the grasp to the release, then blended
    back into their own motion over the remaining frames; exact on the finished sample."""

    needs_grad = False

    def __init__(
        self,
        values: torch.Tensor,
        mask: torch.Tensor,
        ctx: GuideContext,
        carried: tuple[int, int],
        holders: tuple[str, ...] | None,
    ) -> None:
        self.values, self.mask = values, mask
        self.mean, self.std = ctx.stage.mean.float(), ctx.stage.std.float()
        sl = ctx.features.slices()
        self.obj = sl["object.position"]
        self.hand = {s: (sl[f"{s}.transl"], sl[f"{s}.rot6d"]) for s in ("right", "left")}
        self.a, self.b = carried
        self.holders = holders
        self.frames = ctx.frames
        rest = np.arange(self.b + 1, self.frames)
        w = _smoothstep((rest - self.b) / max(self.frames - 1 - self.b, 1))
        self.back = torch.as_tensor(w, dtype=torch.float32)[None, :, None]  # (1, R, 1)

    def _apply(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.where(self.mask, self.values, x)
        raw = out * self.std + self.mean
        a, b = self.a, self.b
        obj = raw[:, :, self.obj]
        dist = {}
        for s, (c_t, _) in self.hand.items():
            dist[s] = (raw[:, a, c_t] - obj[:, a]).norm(dim=-1)  # (B,)
        for s, (c_t, c_r) in self.hand.items():
            if self.holders is not None:
                use = torch.full_like(dist[s], float(s in self.holders), dtype=torch.bool)
            else:  # the hand nearer the object at the grasp
                other = dist["left" if s == "right" else "right"]
                use = dist[s] <= other
            if not bool(use.any()):
                continue
            offset = raw[:, a, c_t] - obj[:, a]  # (B, 3)
            carried = raw.clone()
            carried[:, a : b + 1, c_t] = obj[:, a : b + 1] + offset[:, None]
            carried[:, a : b + 1, c_r] = raw[:, a : a + 1, c_r]
            end, w = self.frames, self.back
            for cols in (c_t, c_r):  # after the release: back into the hand's own motion
                carried[:, b + 1 : end, cols] = (1 - w) * carried[:, b : b + 1, cols] + w * raw[
                    :, b + 1 : end, cols
                ]
            norm = (carried - self.mean) / self.std
            sel = use[:, None, None]
            out = out.clone()
            for cols in (c_t, c_r):
                out[:, a:end, cols] = torch.where(sel, norm[:, a:end, cols], out[:, a:end, cols])
        return out

    def __call__(self, state: StepState) -> Any:
        from hoisynth.generative.sampling import StepUpdate

        if state.phase == "post":
            return StepUpdate(x_clean=self._apply(state.x_clean))
        if state.phase == "final":
            return StepUpdate(x=self._apply(state.x))
        return None


class _HandClearance:
    """Each hand's translation moved out of the scene's parts on the clean estimate."""

    needs_grad = False

    def __init__(
        self,
        scene: Scene,
        ctx: GuideContext,
        margin: float,
        until: float,
        n_points: int,
    ) -> None:
        self.scene, self.ctx, self.margin, self.until = scene, ctx, margin, until
        self.exclude = tuple(p.name for p in scene.parts if p.label == "table")
        sl = ctx.features.slices()
        self.sides = [s for s in ("right", "left") if f"{s}.transl" in sl]
        self.cols = {s: (sl[f"{s}.transl"], sl[f"{s}.rot6d"]) for s in self.sides}
        self.local: dict[str, torch.Tensor] = {}
        self.pivot: dict[str, torch.Tensor] = {}
        hm = ctx.hand_model
        for s in self.sides:
            pose = torch.zeros(1, 45, dtype=hm.dtype)
            if not hm.flat_hand_mean:
                pose = hm.encode_hand_pose(pose, s)
            with torch.no_grad():
                out = hm.forward(torch.zeros(1, 3, dtype=hm.dtype), pose, side=s)
            verts = out.vertices[0].double()
            pivot = hm.rest_joints(s).reshape(-1, 3)[0].double()
            idx = torch.linspace(0, len(verts) - 1, min(n_points, len(verts))).long()
            self.local[s] = (verts[idx] - pivot).float()  # about the wrist joint
            self.pivot[s] = pivot.float()
        self.mean = ctx.stage.mean.float()
        self.std = ctx.stage.std.float()
        self.origin = torch.as_tensor(ctx.object_position, dtype=torch.float32)
        self.frames = slice(0, ctx.frames)
        self.iterations = 4

    def push(self, x_norm: torch.Tensor) -> torch.Tensor:
        """The normalised state/estimate with the hands moved out (same shape)."""
        out = x_norm.clone()
        for _ in range(self.iterations):  # a few projections: other points may be inside too
            if not self._push_once(out):
                break
        return out

    def _push_once(self, out: torch.Tensor) -> bool:
        """Move each hand of ``out`` (normalised, in place) by the deficit of its deepest point;
        False when no point was within the margin."""
        from hoisynth.geometry.rotations import rotation_6d_to_matrix

        x = out.float() * self.std + self.mean
        moved = False
        for s in self.sides:
            c_t, c_r = self.cols[s]
            transl = x[:, self.frames, c_t]  # (B, T, 3), relative to the object's start
            rot = rotation_6d_to_matrix(x[:, self.frames, c_r])  # (B, T, 3, 3)
            wrist = transl + self.pivot[s] + self.origin
            pts = torch.einsum("btij,vj->btvi", rot, self.local[s]) + wrist[:, :, None]
            pts = pts.detach().requires_grad_(True)
            with torch.enable_grad():
                d = self.scene.sdf(pts.double(), exclude=self.exclude)
                (grad,) = torch.autograd.grad(d.sum(), pts)
            d = d.detach().float()
            deficit = (self.margin - d).clamp(min=0.0)  # (B, T, V)
            worst, idx = deficit.max(dim=-1)  # (B, T)
            if not bool((worst > 0).any()):
                continue
            g = torch.gather(grad, 2, idx[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]
            g = g / g.norm(dim=-1, keepdim=True).clamp(min=1e-9)
            shift = g * worst[..., None]  # world metres
            out[:, self.frames, c_t] = out[:, self.frames, c_t] + shift / self.std[c_t]
            moved = True
        return moved

    def __call__(self, state: StepState) -> Any:
        from hoisynth.generative.sampling import StepUpdate

        if state.phase == "post" and state.progress < self.until:
            return StepUpdate(x_clean=self.push(state.x_clean))
        if state.phase == "final":
            return StepUpdate(x=self.push(state.x))
        return None


def _goal_path_term(guide: SceneGuidance, ctx: GuideContext) -> StepCallback | None:
    """The object path to the goal as an imputation of the object columns (module docstring)."""
    if guide.goal is None:
        return None
    from hoisynth.scene.paths import choose_goal_point, plan_carry

    cfg = guide.config
    rng = np.random.default_rng([int(ctx.seed), 17])
    verts = np.asarray(ctx.mesh.vertices, np.float64)
    start = np.asarray(ctx.object_position, np.float64).copy()
    target = choose_goal_point(guide.goal, verts, guide.scene, rng, margin=0.005)
    if target is None:  # the region is too small for the object: its centre
        target = guide.goal.center.copy()
    fallback = None
    if cfg.path == "straight":
        way = _straight_path(start, target)
        height = float(way[1][2])
    elif cfg.path == "planned":
        plan = None
        for margin in (cfg.carry_margin, 0.02, 0.005):  # the widest clearance that is possible
            plan = plan_carry(start, target, verts, guide.scene, rng, margin=margin)
            if plan is not None:
                break
        if plan is None:  # nothing clears: the straight path, said in the metadata
            way = _straight_path(start, target, lift=0.1)
            height, fallback = float(way[1][2]), "straight (no clear carry path)"
        else:
            way, height = plan.waypoints, plan.height
    else:
        raise SceneError(f"unknown scene guidance path {cfg.path!r}; use planned or straight")
    a = ctx.grasp_frames - 1
    after = ctx.frames - a
    path = timed_path([np.asarray(w, float) for w in way], after, cfg.timing)
    sl = ctx.features.slices()
    raw = torch.zeros(1, ctx.window, ctx.stage.mean.numel())
    raw[0, a : ctx.frames, sl["object.position"]] = torch.as_tensor(
        path - start, dtype=torch.float32
    )
    raw[0, :, sl["object.rot6d"]] = torch.tensor([1.0, 0, 0, 0, 1.0, 0])
    values = ctx.stage.normalize(raw)
    mask = torch.zeros(1, ctx.window, raw.shape[-1], dtype=torch.bool)
    mask[0, a : ctx.frames, sl["object.position"]] = True
    mask[0, a : ctx.frames, sl["object.rot6d"]] = True
    values = values.expand(ctx.num_samples, -1, -1)
    mask = mask.expand(ctx.num_samples, -1, -1)
    guide.planned = {
        "goal": guide.goal.name,
        "path": fallback or cfg.path,
        "target": [round(float(v), 4) for v in target],
        "carry_height": round(float(height), 4),
        "frames": [int(a), int(ctx.frames)],
    }
    from hoisynth.text.prompt import parse_prompt

    named = parse_prompt(ctx.text).hands
    holders = ("right", "left") if named == "both" else (named,) if named else None
    release = a + int(round(float(np.cumsum(cfg.timing)[-2] / np.sum(cfg.timing)) * (after - 1)))
    return _PathImpute(values, mask, ctx, (a, min(release, ctx.frames - 1)), holders)


def _hand_clearance_term(guide: SceneGuidance, ctx: GuideContext) -> StepCallback | None:
    cfg = guide.config
    return _HandClearance(guide.scene, ctx, cfg.hand_margin, cfg.clearance_until, cfg.hand_points)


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
            v = torch.as_tensor(verts + offset[:, None]).requires_grad_(True)
            d = scene.sdf(v, exclude=exclude)
            (grad,) = torch.autograd.grad(d.sum(), v)
            d = d.detach().numpy()
            deep = d.argmin(axis=1)
            t = np.arange(seq.num_frames)
            depth = np.maximum(-d[t, deep] + margin, 0.0)
            if not (depth > margin).any():
                break
            n = grad.numpy()[t, deep]
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
            step = n * np.where(depth > margin, depth, 0.0)[:, None]
            smooth = sigma > 0 and k < passes
            offset += gaussian_smooth(step, sigma, axis=0) if smooth else step
        if offset.any():
            track = seq.hands[s]
            hands[s] = replace(track, transl=(track.transl + offset).astype(np.float32))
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
