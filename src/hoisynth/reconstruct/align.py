"""Hand-object alignment at the grasp frame (FlowHOI Supp. C, Eq. S1) on the differentiable SDF.

Hypotheses at grasp completion: (i) fingertip pads touch the object surface, (ii) no deep
penetration. The paper asks for at least three pads including the thumb (``paper_contacts``);
hoisynth's default asks for any two (``min_contacts``): of 38 ground-truth synthetic grasps
(19 sequences, unseen objects), 58 % have the thumb and two more pads within 1 cm, 97 % have
two pads (precision grasps touch with thumb and index; the thumb of many power grasps sits
2-5 cm off). Steps:

1. An object translation offset ``dp`` (world, metres) minimising the distance of the pads to the
   surface (the ``min_contacts`` nearest; the paper: thumb + two nearest others) plus
   penetration of all hand vertices, with a small penalty on ``|dp|``.
2. If the hypotheses still fail: ``dp`` and a 24-D PCA pose correction ``dtheta`` per grasping
   hand, minimising L_dist + lambda_pen L_pen + lambda_reg L_reg (L_reg: ``|dtheta|^2`` and
   ``|dp|^2``, deviation from the fitted pose).

The caller propagates ``dp`` (to the object's poses) and ``dtheta`` (to the hand's frames around
and during the hold).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from hoisynth.geometry.sdf_grid import SDFGrid
from hoisynth.hands.base import HandModel

__all__ = ["AlignConfig", "AlignResult", "align_grasp", "contact_ok", "merge_alignments"]


@dataclass(frozen=True)
class AlignConfig:
    """Settings of :func:`align_grasp` (metres)."""

    steps: int = 100
    lr: float = 2e-3
    lr_pose: float = 0.05
    w_pen: float = 1.0
    w_reg_offset: float = 10.0
    w_reg_pose: float = 1e-3
    contact_distance: float = 0.01
    deep_penetration: float = 0.005
    max_offset: float = 0.05
    min_contacts: int = 2
    paper_contacts: bool = False


@dataclass
class AlignResult:
    """Outcome of the alignment at one grasp frame.

    Attributes:
        offset: (3,) object translation offset in the world.
        offsets: side -> (3,) that hand's own offset, when each hand was aligned on its own
            (:func:`merge_alignments`; then the hand moves by -offset instead of the object).
        pose_correction: side -> (45,) axis-angle added to the hand's fitted pose.
        tips_before, tips_after: side -> (5,) signed tip-pad distances (thumb..pinky).
        penetration_before, penetration_after: deepest hand-vertex penetration (m, >= 0).
        hypotheses_met: contact (``min_contacts`` pads) and no deep penetration after it.
    """

    offset: np.ndarray
    pose_correction: dict[str, np.ndarray] = field(default_factory=dict)
    offsets: dict[str, np.ndarray] = field(default_factory=dict)
    tips_before: dict[str, np.ndarray] = field(default_factory=dict)
    tips_after: dict[str, np.ndarray] = field(default_factory=dict)
    penetration_before: float = 0.0
    penetration_after: float = 0.0
    hypotheses_met: bool = False


def contact_ok(
    tips: np.ndarray, distance: float, min_contacts: int = 2, paper: bool = False
) -> bool:
    """At least ``min_contacts`` tips of (5,) signed distances within ``distance`` (``paper``:
    the thumb and at least two other tips)."""
    near = np.abs(tips) <= distance
    if paper:
        return bool(near[0] and near[1:].sum() >= 2)
    return bool(near.sum() >= min_contacts)


def _pad_distance(
    sd_tips: torch.Tensor, min_contacts: int = 2, paper: bool = False
) -> torch.Tensor:
    """Mean absolute distance of the ``min_contacts`` nearest pads (``paper``: thumb + the two
    nearest other pads)."""
    if paper:
        others = torch.sort(sd_tips[1:].abs())[0][:2]
        return (sd_tips[0].abs() + others.sum()) / 3.0
    return torch.sort(sd_tips.abs())[0][:min_contacts].mean()


def align_grasp(
    hand: HandModel,
    sdf: SDFGrid,
    object_rotation: np.ndarray,
    object_position: np.ndarray,
    poses: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, float]],
    config: AlignConfig = AlignConfig(),
) -> AlignResult:
    """Align the object (offset) and the grasping hands (PCA correction) at one frame.

    Args:
        hand: the hand model (``flat_hand_mean=True``).
        sdf: the object's SDF in the object frame.
        object_rotation: (3, 3), object_position: (3,): the object's pose at the grasp frame.
        poses: side -> (global_orient (3,), hand_pose (45,), transl (3,), scale) at that frame.
    """
    dtype = sdf.values.dtype
    r_o = torch.as_tensor(object_rotation, dtype=dtype)
    p_o = torch.as_tensor(object_position, dtype=dtype)
    sides = list(poses)
    comps = {s: torch.as_tensor(hand.model_data(s).pca_components[:24], dtype=dtype) for s in sides}
    tips = {s: torch.as_tensor(hand.model_data(s).tip_vertex_ids) for s in sides}

    def vertices(side: str, dtheta: torch.Tensor) -> torch.Tensor:
        go, hp, tr, sc = poses[side]
        out = hand(torch.as_tensor(go[None], dtype=hand.dtype),
                   torch.as_tensor(hp[None], dtype=hand.dtype) + (dtheta @ comps[side]).to(hand.dtype)[None],
                   torch.as_tensor(tr[None], dtype=hand.dtype), scale=sc, side=side)  # fmt: skip
        return out.vertices[0].to(dtype)

    def distances(dp: torch.Tensor, dthetas: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = {}
        for s in sides:
            local = (vertices(s, dthetas[s]) - p_o - dp) @ r_o  # world -> object frame
            out[s] = sdf(local)
        return out

    def losses(dp: torch.Tensor, dthetas: dict[str, torch.Tensor]) -> torch.Tensor:
        total = config.w_reg_offset * (dp * dp).sum()
        for s, sd in distances(dp, dthetas).items():
            pads = _pad_distance(sd[tips[s]], config.min_contacts, config.paper_contacts)
            total = total + pads + config.w_pen * torch.relu(-sd).sum()
            total = total + config.w_reg_pose * (dthetas[s] * dthetas[s]).sum()
        return total

    def measure(dp: torch.Tensor, dthetas: dict[str, torch.Tensor]) -> tuple[dict, float]:
        with torch.no_grad():
            d = distances(dp, dthetas)
        tip_d = {s: d[s][tips[s]].double().numpy() for s in sides}
        pen = max(float(torch.relu(-v).max()) for v in d.values())
        return tip_d, pen

    zero = {s: torch.zeros(24, dtype=dtype) for s in sides}
    dp = torch.zeros(3, dtype=dtype, requires_grad=True)
    result = AlignResult(offset=np.zeros(3))
    result.tips_before, result.penetration_before = measure(dp.detach(), zero)

    def run(params: list[dict], dthetas: dict[str, torch.Tensor]) -> None:
        opt = torch.optim.Adam(params)
        for _ in range(config.steps):
            loss = losses(dp, dthetas)
            opt.zero_grad()
            loss.backward()
            opt.step()
            with torch.no_grad():
                n = dp.norm()
                if n > config.max_offset:
                    dp.mul_(config.max_offset / n)

    def met(tip_d: dict, pen: float) -> bool:
        ok = all(
            contact_ok(v, config.contact_distance, config.min_contacts, config.paper_contacts)
            for v in tip_d.values()
        )
        return ok and pen <= config.deep_penetration

    run([{"params": [dp], "lr": config.lr}], zero)
    tip_d, pen = measure(dp.detach(), zero)
    dthetas = zero
    if not met(tip_d, pen):
        dthetas = {s: torch.zeros(24, dtype=dtype, requires_grad=True) for s in sides}
        run([{"params": [dp], "lr": config.lr},
             {"params": list(dthetas.values()), "lr": config.lr_pose}], dthetas)  # fmt: skip
        tip_d, pen = measure(dp.detach(), dthetas)
    result.offset = dp.detach().double().numpy()
    result.pose_correction = {s: (dthetas[s].detach() @ comps[s]).double().numpy() for s in sides}
    result.tips_after, result.penetration_after = tip_d, pen
    result.hypotheses_met = met(tip_d, pen)
    return result


def merge_alignments(results: dict[str, AlignResult]) -> AlignResult:
    """One result from per-hand alignments (side -> result of that hand alone): each hand keeps
    its own offset (``offsets``); ``offset`` is their mean."""
    merged = AlignResult(offset=np.mean([r.offset for r in results.values()], axis=0))
    for side, r in results.items():
        merged.offsets[side] = r.offset
        merged.pose_correction.update(r.pose_correction)
        merged.tips_before.update(r.tips_before)
        merged.tips_after.update(r.tips_after)
    merged.penetration_before = max(r.penetration_before for r in results.values())
    merged.penetration_after = max(r.penetration_after for r in results.values())
    merged.hypotheses_met = all(r.hypotheses_met for r in results.values())
    return merged
