"""Target grasps for grasp guidance: read from a file, taken from a sequence or synthesised."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from hoisynth.data.sequence import HOISequence
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.base import HandModel
from hoisynth.pipeline.inputs import PipelineError, placed_object


@dataclass
class GraspReference:
    """A target grasp in the object's frame for grasp guidance (per hand).

    ``hands[side]`` holds ``global_orient`` (3,), ``transl`` (3,) and ``hand_pose`` (45,)
    (applied axis-angle) of the hand model's parameters with the object at its rest pose and its
    base centre at the origin.
    """

    hands: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path) -> GraspReference:
        """Read ``.npz`` (keys ``<side>_global_orient``, ``<side>_transl``, ``<side>_hand_pose``)
        or ``.json`` (``{"right": {"global_orient": [...], ...}}``)."""
        path = Path(path)
        if not path.is_file():
            raise PipelineError(
                f"grasp reference {path} not found; pass an existing .npz or .json file"
            )
        try:
            if path.suffix == ".json":
                raw = json.loads(path.read_text())
                hands = {
                    s: {k: np.asarray(v, np.float64) for k, v in d.items()} for s, d in raw.items()
                }
            else:
                with np.load(path, allow_pickle=False) as z:
                    hands = {}
                    for side in ("right", "left"):
                        keys = [f"{side}_{k}" for k in ("global_orient", "transl", "hand_pose")]
                        if all(k in z.files for k in keys):
                            hands[side] = {
                                k.split("_", 1)[1]: z[k].astype(np.float64) for k in keys
                            }
        except (ValueError, OSError, json.JSONDecodeError) as exc:
            raise PipelineError(f"cannot read grasp reference {path}: {exc}") from exc
        ref = cls(hands)
        ref.validate(str(path))
        return ref

    @classmethod
    def from_sequence(
        cls,
        seq: HOISequence,
        frame: int | None = None,
        sides: tuple[str, ...] | None = None,
        hand_model: HandModel | None = None,
    ) -> GraspReference:
        """The grasp of a (dataset) sequence at ``frame`` (default: its ``grasp_frame`` label),
        moved into the frame of the object's pose on frame 0 (DiffH2O's "dataset keyframe").

        ``sides`` defaults to the sequence's ``active_hands`` label (both hands when absent).
        A hand's parameters move rigidly with ``p' = R0^T (p - t0)``: the global rotation becomes
        ``R0^T R``, and since the model rotates about its rest root joint ``j0``, the
        translation becomes ``R0^T (transl + j0 - t0) - j0`` (``hand_model``,
        gives ``j0``; default: the sequence's own model).
        """
        from scipy.spatial.transform import Rotation

        g = int(seq.labels.get("grasp_frame", 0) if frame is None else frame)
        if not 0 <= g < seq.num_frames:
            raise PipelineError(
                f"grasp frame {g} is outside the sequence's {seq.num_frames} frames"
            )
        if sides is None:
            named = str(seq.labels.get("active_hands", "both"))
            sides = ("right", "left") if named not in ("right", "left") else (named,)
        r0 = Rotation.from_rotvec(np.asarray(seq.object_orient[0], np.float64))
        t0 = np.asarray(seq.object_transl[0], np.float64)
        if hand_model is None:
            from hoisynth.hands import create

            hand_model = create(seq.hand_model)
        hands = {}
        for side in sides:
            track = seq.hands[side]
            zeros = torch.zeros(1, 3)
            betas = torch.as_tensor(track.betas, dtype=torch.float32)[None]
            rest = hand_model.forward(
                zeros,
                torch.zeros(1, 45),
                zeros,
                betas=betas if betas.numel() else None,
                scale=float(track.scale),
                side=side,
                keypoints_only=True,
            )
            j0 = rest.joints[0, 0].double().numpy()
            orient = r0.inv() * Rotation.from_rotvec(np.asarray(track.global_orient[g], np.float64))
            transl = r0.inv().apply(np.asarray(track.transl[g], np.float64) + j0 - t0) - j0
            hands[side] = {
                "global_orient": orient.as_rotvec(),
                "transl": transl,
                "hand_pose": np.asarray(track.hand_pose[g], np.float64),
            }
        ref = cls(hands)
        ref.validate("sequence grasp")
        return ref

    def validate(self, where: str = "grasp reference") -> None:
        if not self.hands or set(self.hands) - {"right", "left"}:
            raise PipelineError(f"{where} must give a 'right' and/or 'left' hand")
        shapes = {"global_orient": (3,), "transl": (3,), "hand_pose": (45,)}
        for side, params in self.hands.items():
            for key, shape in shapes.items():
                value = params.get(key)
                if value is None or value.shape != shape or not np.all(np.isfinite(value)):
                    raise PipelineError(
                        f"{where}: {side} {key} must be {shape} finite numbers; got "
                        f"{None if value is None else value.shape}"
                    )

    @classmethod
    def synthesize(
        cls,
        object_mesh: ObjectMesh | str | Path,
        sides: tuple[str, ...] = ("right",),
        hand_model: HandModel | None = None,
        steps: int = 120,
        seed: int = 0,
    ) -> GraspReference:
        """Grasps of ``object_mesh`` (resting on the table) by the built-in grasp synthesiser.

        An arbitrary mesh has no grasp hints, so the hand wraps the side of its bounding
        cylinder when that is thin enough for a hand (radius <= 4.5 cm), else approaches the top.
        """
        from hoisynth.data.objects import GraspRegion
        from hoisynth.data.synth.generate import CANONICAL_HAND_FROM
        from hoisynth.data.synth.grasp import GraspSynthesizer, choose_grasp_type
        from hoisynth.geometry.sdf_grid import SDFGrid
        from hoisynth.hands import create
        from hoisynth.hands.openhand import openhand_pose

        mesh = placed_object(object_mesh)
        hand = hand_model or create("openhand", flat_hand_mean=True)
        synth = GraspSynthesizer(hand, openhand_pose, steps=steps, candidates=3)
        sdf = SDFGrid.from_mesh(mesh, resolution=48, padding=0.12)
        ext = mesh.extents
        radius = 0.5 * float(min(ext[0], ext[1]))
        height = float(ext[2])
        if radius <= 0.045:
            region = GraspRegion(
                "side", np.array([0, 0, 0.5 * height]), np.array([0, 0, 1.0]), radius, 0.5 * height
            )
        else:
            region = GraspRegion("top", np.array([0, 0, height]), np.array([0, 0, 1.0]), radius)
        rng = np.random.default_rng(seed)
        hands = {}
        for side in sides:
            gtype = choose_grasp_type(region.kind, region.radius, rng)
            g = synth.synthesize(
                mesh, sdf, region, side, CANONICAL_HAND_FROM[side], gtype, seed=seed
            )
            hands[side] = {
                "global_orient": g.global_orient,
                "transl": g.transl,
                "hand_pose": g.hand_pose,
            }
        return cls(hands)

    def save(self, path: str | Path) -> None:
        from hoisynth._io import atomic_save_npz

        atomic_save_npz(
            path, **{f"{s}_{k}": v for s, d in self.hands.items() for k, v in d.items()}
        )
