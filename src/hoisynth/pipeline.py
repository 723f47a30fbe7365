"""Two-stage generation: text + object mesh in, hand-object motion out.

``HOIPipeline`` chains the two stage models of DiffH2O / FlowHOI:

1. **Grasping stage** (hands only, the object rests on the table): a window of ``n_g`` frames
   from the rest pose to the grasp, optionally steered by **grasp guidance** (DiffH2O sec. 4.3,
   eq. 6): the gradient of ``G = || h(x) - h_ref ||^2`` on the last grasp frame's hand
   parameters, back-propagated through the network.
2. **Interaction / manipulation stage** over the whole sequence, whose first ``n_g`` frames are
   known from stage 1 (hands) and from the static object. They are joined either by DiffH2O's
   **subsequence imputing** (eq. 5: the grasp part of every denoised estimate is replaced) or
   by FlowHOI's **soft inpainting** of the prefix while tau < 0.9 plus a **hard clamp** of the
   transition frame (eqs. 23-24). ``join="auto"`` picks imputing for diffusion and inpainting
   for flow.

Either stage may be a diffusion or a flow model (:mod:`hoisynth.generative`); the networks are
any backbone (:mod:`hoisynth.models`). Features are decoded to :class:`HOISequence` objects in
the world frame (object resting at :attr:`HOIPipeline.object_position`), with optional light
post-processing (object exactly static until the grasp, kept above the table, smoothed
translations).
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hoisynth.data.features import FeatureCodec, FeatureConfig
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import HoisynthError
from hoisynth.geometry.mesh import SUPPORTED_SUFFIXES, ObjectMesh
from hoisynth.hands.base import HandModel

#: Classifier-free guidance scale of a model whose model.json names none (FlowHOI's).
DEFAULT_GUIDANCE_SCALE = 2.5
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "assets" / "models" / "default"
MAX_PROMPT_CHARS = 1000
#: Frames after the grasp that a requested length should at least leave (half a second at 20 fps).
MIN_INTERACTION_FRAMES = 10
#: Hand vertices nearer than this to the object's surface touch it (the summaries' contact).
CONTACT_DISTANCE_M = 0.005


def _mesh_key(mesh: ObjectMesh) -> str:
    """The fingerprint of a mesh rounded to float32 (what a saved sequence holds), so the mesh a
    sample was generated for and the mesh read back from the sample share their SDF grid."""
    return ObjectMesh(mesh.vertices.astype(np.float32), mesh.faces, mesh.name).fingerprint


class PromptWarning(UserWarning):
    """A prompt the model may not follow (e.g. not English)."""


class PipelineError(HoisynthError):
    """Bad input to the generation pipeline (text, object, grasp reference, checkpoint)."""


@dataclass
class GenerationConfig:
    """Sampling settings; None means the stage model's own default.

    Attributes:
        sampler: diffusion ``"ddpm"`` / ``"ddim"``; flow ``"euler"`` / ``"midpoint"`` / ``"heun"``;
            the shorthands ``"flow"`` (Euler) and ``"diffusion"`` (DDIM) pick the right one.
        steps: sampling steps of each stage.
        guidance_scale: classifier-free guidance scale; None: the model's own (``model.json``
            ``"guidance_scale"``, chosen on its card), else 2.5 (FlowHOI).
        join: ``"auto"``, ``"impute"`` (DiffH2O eq. 5) or ``"inpaint"`` (FlowHOI eqs. 23-24).
        grasp_guidance_scale: grasp-guidance strength (used when a reference grasp is given);
            keep ``scale * step weight`` below ~1 (e.g. <= 4 for 8 flow steps).
        guidance_through_network: take the guidance gradient through the network (DiffH2O
            eq. 6) instead of w.r.t. the clean estimate.
        grasp_frames: frames of the grasping stage (default: the training median).
        num_frames: total frames (default: the training median).
        postprocess: apply the light post-processing.
        refine_contacts: with ``postprocess``, also refine hand translations so that hands do
            not sink into the object and the nearest hand touches it while it moves
            (:func:`hoisynth.refine.refine_contacts`).
    """

    sampler: str | None = None
    steps: int | None = None
    guidance_scale: float | None = None
    join: str = "auto"
    grasp_guidance_scale: float = 2.0
    guidance_through_network: bool = False
    grasp_frames: int | None = None
    num_frames: int | None = None
    postprocess: bool = True
    refine_contacts: bool = True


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
        hand_model=None,  # noqa: ANN001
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
                zeros, torch.zeros(1, 45), zeros, betas=betas if betas.numel() else None,
                scale=float(track.scale), side=side, keypoints_only=True,
            )  # fmt: skip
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
        hand_model=None,  # noqa: ANN001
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

        mesh = rest_on_table(_object_mesh(object_mesh))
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


@dataclass
class StageOutputs:
    """Raw features of both stages (before decoding).

    Attributes:
        grasp: (B, n_g, hands dims) grasping-stage features.
        full: (B, n, D) whole-sequence features; its first ``grasp_frames`` frames are the
            grasping stage's (imputed exactly, or inpainted and clamped at the transition).
        mesh: the object as placed (resting on the table at the origin).
        grasp_frames: n_g.
        join: ``"impute"`` or ``"inpaint"``.
    """

    grasp: torch.Tensor
    full: torch.Tensor
    mesh: ObjectMesh
    grasp_frames: int
    join: str


class StageModel:
    """A trained stage: network (EMA weights), generative process and normalisation."""

    def __init__(self, net: torch.nn.Module, process, config) -> None:  # noqa: ANN001
        self.net = net.eval()
        self.process = process
        self.config = config
        norm = config.data.normalization or {}
        if "mean" not in norm or "std" not in norm:
            raise PipelineError("the checkpoint has no normalisation statistics; retrain it")
        self.mean = torch.as_tensor(np.asarray(norm["mean"], np.float32))
        self.std = torch.as_tensor(np.asarray(norm["std"], np.float32))
        self.info = norm

    @classmethod
    def load(cls, path: str | Path) -> StageModel:
        from hoisynth.training.checkpoint import load_for_inference

        net, process, config = load_for_inference(path)
        return cls(net, process, config)

    @property
    def kind(self) -> str:
        return "flow" if type(self.process).__name__ == "FlowMatching" else "diffusion"

    def steps_for(self, steps: int | None) -> int | None:
        """Sampling steps: the caller's, else 20 Euler steps for flow (as good as 50 for the
        default model on the text-following benchmark, 2.5x faster), else the sampler's default."""
        if steps is not None:
            if steps < 1:
                raise PipelineError(f"steps must be >= 1, got {steps}")
            return steps
        return 20 if self.kind == "flow" else None

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    def sampler_for(self, name: str | None) -> str | None:
        if name in (None, ""):
            return None
        if name == "flow":
            name = "euler"
        if name == "diffusion":
            name = "ddim"
        flow_solvers = ("euler", "midpoint", "heun")
        if (self.kind == "flow") != (name in flow_solvers):
            raise PipelineError(
                f"sampler {name!r} does not fit this {self.kind} model; use "
                + ("euler, midpoint or heun" if self.kind == "flow" else "ddpm or ddim")
            )
        return name


def _object_mesh(obj: ObjectMesh | str | Path) -> ObjectMesh:
    """An ObjectMesh from a mesh, a mesh file or a built-in object name."""
    if isinstance(obj, ObjectMesh):
        return obj
    text = str(obj)
    if Path(text).suffix.lower() in SUPPORTED_SUFFIXES:
        return ObjectMesh.load(text)
    from hoisynth.data.builtin_meshes import load_builtin_mesh

    shipped = load_builtin_mesh(text)  # no trimesh import for a built-in object
    if shipped is not None:
        return shipped
    from hoisynth.data.objects import builtin_object

    return builtin_object(text).to_object_mesh()


def _window(stage: StageModel, length: int, real: int) -> int:
    """Frames to sample of a ``length``-frame window with ``real`` real frames."""
    return real if getattr(stage.net, "padding_free", False) else length


def rest_on_table(mesh: ObjectMesh) -> ObjectMesh:
    """The mesh moved so its bounding box is centred in x, y and its lowest point is at z = 0."""
    lo, hi = mesh.bounds
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    matrix = np.eye(4)
    matrix[:3, 3] = shift
    return mesh.transformed(matrix)


def check_prompt(text: str) -> str:
    if not isinstance(text, str) or not text.strip():
        raise PipelineError(
            "the prompt is empty; describe the motion, e.g. 'The person lifts the mug.'"
        )
    if len(text) > MAX_PROMPT_CHARS:
        raise PipelineError(
            f"the prompt has {len(text)} characters; keep it under {MAX_PROMPT_CHARS} (one or two sentences)"
        )
    return text.strip()


class HOIPipeline:
    """Text + object -> :class:`HOISequence` samples (see the module docstring).

    Build it with :meth:`from_pretrained`; call :meth:`generate`.
    """

    #: Where the object rests in the generated scene (base centre, metres, world frame).
    object_position = np.array([0.0, 0.04, 0.0])

    def __init__(
        self,
        grasp: StageModel | None,
        full: StageModel,
        bps,  # noqa: ANN001
        hand_model: HandModel | None = None,
        text_encoder=None,  # noqa: ANN001
    ) -> None:
        from hoisynth import hands

        self.grasp = grasp
        self.full = full
        self.bps = bps
        trained = full.config.data.hand_model or "openhand"
        if hand_model is None:
            hand_model = hands.create(trained)
        elif hand_model.name != trained:
            raise PipelineError(
                f"the model was trained with the {trained!r} hand model; a {hand_model.name!r} "
                f"model cannot decode its features (use --hand-model {trained})"
            )
        self.hand_model = hand_model
        self._text_encoder = text_encoder
        self._sdf_cache: dict[str, Any] = {}
        #: action -> {"frames", "grasp_frames"}: the training medians per action (model.json)
        self.lengths_by_action: dict[str, dict[str, int]] = {}
        #: classifier-free guidance scale when the config gives none (model.json)
        self.default_guidance_scale = DEFAULT_GUIDANCE_SCALE
        data = full.config.data
        self.codec = FeatureCodec(
            self.hand_model,
            FeatureConfig(data.distance_mode, data.num_pca_comps, include_object=True),  # type: ignore[arg-type]
        )
        if grasp is not None and grasp.config.data.feature_dim != (
            self.codec.dim - self.codec.config.object_dim
        ):
            raise PipelineError(
                "the grasp and interaction checkpoints use different feature variants"
            )
        self.fps = float(data.fps)

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | Path = "default",
        hand_model: HandModel | str | None = None,
        mano_dir: str | Path | None = None,
    ) -> HOIPipeline:
        """Load ``"default"`` (the model shipped in the package) or a folder with ``grasp/``,
        ``full/`` (checkpoints of ``hoisynth train``) and ``bps.npz``. A folder without
        ``grasp/`` whose ``model.json`` says ``"single_stage": true`` is a single-stage model
        (the whole sequence in one pass, the MDM-like baseline).

        The hand model is the one the model was trained with (``model.json``'s
        ``hand_model``, default ``"openhand"``); ``hand_model`` (a name or a model) must agree.
        MANO is read from ``mano_dir`` (None: ``$HOISYNTH_MANO_DIR``)."""
        from hoisynth.geometry.bps import BPSBasis

        root = DEFAULT_MODEL_DIR if str(name_or_path) == "default" else Path(name_or_path)
        if not root.is_dir():
            raise PipelineError(
                f"model folder {root} not found; pass 'default' or a folder with grasp/, full/ and bps.npz"
            )
        meta: dict[str, Any] = {}
        if (root / "model.json").is_file():
            try:
                meta = json.loads((root / "model.json").read_text())
                if not isinstance(meta, dict):
                    raise AttributeError("not an object")
            except (json.JSONDecodeError, AttributeError) as exc:
                raise PipelineError(f"{root / 'model.json'} is not valid JSON: {exc}") from exc
        single = bool(meta.get("single_stage"))
        for part in ("full", "bps.npz") if single else ("grasp", "full", "bps.npz"):
            if not (root / part).exists():
                raise PipelineError(
                    f"model folder {root} has no {part}; it must hold grasp/, full/ and bps.npz "
                    "(see `hoisynth train --help`)"
                )
        try:
            grasp = None if single else StageModel.load(root / "grasp")
            full = StageModel.load(root / "full")
        except HoisynthError as exc:
            raise PipelineError(f"cannot load the model in {root}: {exc}") from exc
        from hoisynth import hands

        trained = str(meta.get("hand_model") or full.config.data.hand_model or "openhand")
        wanted = hand_model if isinstance(hand_model, str) or hand_model is None else None
        if wanted is not None and hands.check_name(wanted) != trained:
            raise PipelineError(
                f"the model in {root} was trained with the {trained!r} hand model, not "
                f"{wanted!r}; use --hand-model {trained}"
            )
        if full.config.data.hand_model is None:  # checkpoints from before it was recorded
            full.config.data.hand_model = trained
        if not isinstance(hand_model, HandModel):
            hand_model = hands.create(trained, mano_dir)
        pipe = cls(grasp, full, BPSBasis.load(root / "bps.npz"), hand_model=hand_model)
        lengths = meta.get("lengths_by_action")
        pipe.lengths_by_action = dict(lengths) if isinstance(lengths, dict) else {}
        if isinstance(meta.get("guidance_scale"), int | float):
            pipe.default_guidance_scale = float(meta["guidance_scale"])
        return pipe

    @property
    def text_encoder(self):  # noqa: ANN201
        if self._text_encoder is None:
            from hoisynth.text import get_text_encoder

            self._text_encoder = get_text_encoder(self.full.config.data.text_encoder)
        return self._text_encoder

    # ------------------------------------------------------------------ conditions
    def condition(  # noqa: ANN201 - Condition
        self,
        text: str,
        mesh: ObjectMesh,
        num: int,
        frames: int,
        stage: StageModel,
        encoded: tuple[Any, torch.Tensor] | None = None,
    ):
        """The condition of ``num`` samples of ``frames`` frames; ``encoded`` is an earlier
        ``(text embedding, object code)`` of the same text and mesh (both stages share it)."""
        from hoisynth.models.conditioning import Condition

        emb, code = encoded if encoded is not None else self.encode_inputs(text, mesh)
        mask = torch.ones(num, frames, dtype=torch.bool)
        extra = None
        if stage.config.data.extra_dim:  # trained with the prompt code (data.options.text_codes)
            from hoisynth.text.prompt_code import prompt_code

            extra = torch.as_tensor(prompt_code(text))[None].expand(num, -1)
        return Condition(
            text_tokens=emb.tokens.expand(num, -1, -1),
            text_mask=emb.mask.expand(num, -1),
            text_pooled=emb.pooled.expand(num, -1),
            object_code=code.expand(num, -1),
            extra=extra,
            frame_mask=mask,
        )

    def encode_inputs(self, text: str, mesh: ObjectMesh) -> tuple[Any, torch.Tensor]:
        """(text embedding, (1, Do) object code) of a prompt and a mesh."""
        from hoisynth.data.builtin_meshes import shipped_bps_code

        emb = self.text_encoder.encode([text])
        code = shipped_bps_code(mesh, self.bps)  # a built-in object's code is shipped
        if code is None:
            code = self.bps.encode(mesh)
        return emb, torch.as_tensor(code, dtype=torch.float32)[None]

    def _grasp_target(
        self, reference: GraspReference, mesh: ObjectMesh
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised target values and a column mask of the grasping stage's last frame."""
        from hoisynth.data.dataset import hands_only_columns
        from hoisynth.geometry.rotations import axis_angle_to_rotation_6d

        cfg = self.codec.config
        sl = cfg.slices()
        cols = hands_only_columns(cfg)
        target = torch.zeros(cfg.dim)
        use = torch.zeros(cfg.dim, dtype=torch.bool)
        for side, params in reference.hands.items():
            world_transl = params["transl"] + self.object_position
            target[sl[f"{side}.transl"]] = torch.as_tensor(
                world_transl - self.object_position, dtype=torch.float32
            )
            target[sl[f"{side}.rot6d"]] = axis_angle_to_rotation_6d(
                torch.as_tensor(params["global_orient"], dtype=torch.float32)
            )
            data = self.hand_model.model_data(side)
            mean = 0.0 if self.hand_model.flat_hand_mean else data.pca_mean
            comps = data.pca_components[: cfg.num_pca_comps]
            pca = (params["hand_pose"] - mean) @ np.linalg.pinv(comps)
            target[sl[f"{side}.pose"]] = torch.as_tensor(pca, dtype=torch.float32)
            for key in ("transl", "rot6d", "pose"):
                use[sl[f"{side}.{key}"]] = True
        target, use = target[cols], use[cols]
        return self.grasp.normalize(target), use

    def resolve_guidance(self, config: GenerationConfig) -> float:
        """The classifier-free guidance scale ``config`` asks for, else the model's default."""
        if config.guidance_scale is None:
            return self.default_guidance_scale
        return float(config.guidance_scale)

    def typical_lengths(self, text: str) -> tuple[int, int]:
        """(grasp frames, frames) for ``text`` when the config gives none: the training medians
        of the action the prompt names (``model.json``'s ``lengths_by_action``), else of all
        training sequences."""
        from hoisynth.text.prompt import parse_prompt

        n_g = int(self.full.info.get("median_grasp_frames", 35))
        n = int(self.full.info.get("median_frames", 150))
        typical = self.lengths_by_action.get(parse_prompt(text).action or "")
        if typical:
            n_g, n = int(typical["grasp_frames"]), int(typical["frames"])
        return n_g, n

    # ------------------------------------------------------------------ generation
    def generate_features(
        self,
        text: str,
        object_mesh: ObjectMesh | str | Path,
        num_samples: int = 1,
        seed: int = 0,
        config: GenerationConfig | None = None,
        grasp_reference: GraspReference | None = None,
    ) -> StageOutputs:
        """Run both stages; return raw (de-normalised) features of each (see :class:`StageOutputs`)."""
        from hoisynth.generative import sampling as gs

        cfg = config or GenerationConfig()
        text = check_prompt(text)
        if not 1 <= num_samples <= 256:
            raise PipelineError(f"num_samples must be between 1 and 256, got {num_samples}")
        mesh = rest_on_table(_object_mesh(object_mesh))
        gen = torch.Generator().manual_seed(int(seed))
        f_len = self.full.config.data.num_frames
        g_len = f_len if self.grasp is None else self.grasp.config.data.num_frames
        typical_g, typical = self.typical_lengths(text)
        n = int(cfg.num_frames or min(typical, f_len))
        n_g = int(cfg.grasp_frames or max(min(typical_g, g_len, n - 1), 2))
        need = typical_g + MIN_INTERACTION_FRAMES
        if cfg.num_frames is not None and cfg.grasp_frames is None and n < need:
            # Else the grasp stage is cut to fit: a clip in which no hand reaches the object.
            raise PipelineError(
                f"{n} frames leave no time after the grasp stage ({typical_g} frames for this "
                f"prompt); ask for at least {need} frames (--frames), or leave --frames out"
            )
        if not 2 <= n_g <= g_len or not n_g < n <= f_len:
            raise PipelineError(
                f"frames must satisfy 2 <= grasp_frames ({n_g}) <= {g_len} and grasp_frames < "
                f"num_frames ({n}) <= {f_len}"
            )
        encoded = self.encode_inputs(text, mesh)
        # Windows actually sampled: just the real frames for networks whose real frames ignore
        # the padding (same numbers as the padded window, ~25% less work).
        f_win = _window(self.full, f_len, n)
        if self.grasp is None:  # single-stage model: the whole sequence in one pass
            if grasp_reference is not None:
                raise PipelineError(
                    "grasp guidance needs a two-stage model; this one is single-stage"
                )
            cond_f = self.condition(text, mesh, num_samples, f_win, self.full, encoded)
            cond_f.frame_mask[:, n:] = False
            full_raw = self._sample_stage(self.full, cond_f, f_len, cfg, gen, None, f_win)[:, :n]
            n_g = detect_grasp_frames(full_raw, self.codec.config, n_g)
            hands = torch.as_tensor(np.arange(self.codec.config.object_dim, self.codec.dim))
            grasp_raw = full_raw[:, :n_g, hands]
            return StageOutputs(grasp_raw.double(), full_raw.double(), mesh, n_g, "none")
        # ---- stage 1: grasping (hands only, window of g_len with n_g real frames)
        g_win = _window(self.grasp, g_len, n_g)
        cond_g = self.condition(text, mesh, num_samples, g_win, self.grasp, encoded)
        cond_g.frame_mask[:, n_g:] = False
        callback = None
        if grasp_reference is not None:
            grasp_reference.validate()
            target, use = self._grasp_target(grasp_reference, mesh)
            last = n_g - 1

            def goal(x: torch.Tensor) -> torch.Tensor:
                diff = (x[:, last, :] - target) * use
                return (diff**2).sum(-1)

            # The goal's gradient w.r.t. the clean estimate, applied to the state with the
            # process's own step weight (beta_t, or dtau for flow): cheap and stable even for a
            # small network. ``guidance_through_network`` backpropagates through the network
            # instead (DiffH2O eq. 6, dense signal for all frames).
            callback = gs.gradient_guidance(
                goal,
                cfg.grasp_guidance_scale,
                through_network=cfg.guidance_through_network,
                weight="process",
            )
        grasp_raw = self._sample_stage(self.grasp, cond_g, g_len, cfg, gen, callback, g_win)
        grasp_raw = grasp_raw[:, :n_g]
        # ---- stage 2: whole sequence with the grasp prefix known
        cols = torch.as_tensor(np.arange(self.codec.config.object_dim, self.codec.dim))
        prefix = torch.zeros(num_samples, f_win, self.codec.dim)
        prefix[:, :n_g, cols] = grasp_raw
        sl = self.codec.config.slices()
        prefix[:, :n_g, sl["object.rot6d"]] = torch.tensor(
            [1.0, 0, 0, 0, 1.0, 0]
        )  # static, upright
        values = self.full.normalize(prefix)
        known = torch.zeros(num_samples, f_win, self.codec.dim, dtype=torch.bool)
        known[:, :n_g] = True
        join = cfg.join
        if join == "auto":
            join = "impute" if self.full.kind == "diffusion" else "inpaint"
        if join == "impute":
            callback2 = gs.impute_clean(values, known)
        elif join == "inpaint":
            transition = torch.zeros_like(known)
            transition[:, n_g - 1] = True
            callback2 = gs.compose(
                gs.soft_inpaint(values, known, until=0.9), gs.hard_clamp(values, transition)
            )
        else:
            raise PipelineError(f"unknown join {cfg.join!r}; use auto, impute or inpaint")
        cond_f = self.condition(text, mesh, num_samples, f_win, self.full, encoded)
        cond_f.frame_mask[:, n:] = False
        full_raw = self._sample_stage(self.full, cond_f, f_len, cfg, gen, callback2, f_win)
        full_raw = full_raw[:, :n]
        if join == "impute":  # the prefix is exactly the grasp stage's output
            full_raw[:, :n_g] = prefix[:, :n_g]
        return StageOutputs(grasp_raw.double(), full_raw.double(), mesh, n_g, join)

    def _sample_stage(
        self,
        stage: StageModel,
        cond,  # noqa: ANN001 - Condition
        length: int,
        cfg: GenerationConfig,
        gen: torch.Generator,
        callback,  # noqa: ANN001
        window: int | None = None,
    ) -> torch.Tensor:
        """De-normalised samples (B, window, D) of one stage model whose training window is
        ``length`` frames; only the first ``window`` (default ``length``) frames are sampled."""
        from hoisynth.generative import sampling as gs
        from hoisynth.generative._common import randn

        num = cond.frame_mask.shape[0]
        window = length if window is None else window
        # The noise of the whole training window, cut: a seed gives the same motion whether or
        # not the padding is sampled.
        dim = stage.mean.numel()
        x_init = randn((num, length, dim), torch.empty(0), gen)[:, :window]
        with torch.no_grad() if callback is None else torch.enable_grad():
            x = gs.sample(
                stage.process,
                stage.net,
                (num, window, dim),
                cond,
                sampler=stage.sampler_for(cfg.sampler),
                steps=stage.steps_for(cfg.steps),
                guidance_scale=self.resolve_guidance(cfg),
                generator=gen,
                callback=callback,
                x_init=x_init,
            ).detach()
        return stage.denormalize(x)

    def generate(
        self,
        text: str,
        object_mesh: ObjectMesh | str | Path,
        num_samples: int = 1,
        seed: int = 0,
        config: GenerationConfig | None = None,
        grasp_reference: GraspReference | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> list[HOISequence]:
        """Generate ``num_samples`` motions for ``text`` and ``object_mesh`` (deterministic per seed).

        ``progress(n)`` is called with the number of samples finished after each one is decoded
        (sampling runs all samples as one batch; decoding and refinement one by one). A prompt
        that does not look English gets a :class:`PromptWarning` (the encoder is English-only).
        """
        from hoisynth.text.language import language_warning
        from hoisynth.text.prompt import parse_prompt

        cfg = config or GenerationConfig()
        text = check_prompt(text)
        message = language_warning(text)
        if message is not None:
            warnings.warn(message, PromptWarning, stacklevel=2)
        t0 = time.perf_counter()
        res = self.generate_features(text, object_mesh, num_samples, seed, cfg, grasp_reference)
        seconds = time.perf_counter() - t0
        out = []
        sdf = None
        if cfg.postprocess and cfg.refine_contacts:  # one grid for all samples
            sdf = self.object_sdf(res.mesh)
        # A text naming both hands has both hold the object; else the nearest one does.
        holders = ("right", "left") if parse_prompt(text).hands == "both" else None
        for b in range(num_samples):
            seq = self._decode(
                res.full[b].numpy(), res.mesh, text, res.grasp_frames, cfg, sdf, holders
            )
            velocity = self.transition_wrist_velocity(seq, res.grasp_frames - 1)
            seq.metadata.update(
                seed=int(seed), sample=b, sampler=cfg.sampler or self.full.kind, steps=cfg.steps,
                guidance_scale=self.resolve_guidance(cfg), join=res.join, seconds=round(seconds / num_samples, 4),
                grasp_guidance=grasp_reference is not None, transition_wrist_velocity=velocity,
            )  # fmt: skip
            out.append(seq)
            if progress is not None:
                progress(b + 1)
        return out

    def summarize(self, seqs: list[HOISequence], stride: int = 2) -> list[dict[str, Any]]:
        """:func:`summarize` with this pipeline's hand model and SDF grids."""
        return summarize(seqs, self.hand_model, stride, sdf_for=self.object_sdf)

    def object_sdf(self, mesh: ObjectMesh):  # noqa: ANN201 - SDFGrid
        """The refinement's signed-distance grid of ``mesh`` (in its own frame), kept for the
        last few meshes so that generation and :func:`summarize` build it once per object."""
        from hoisynth.refine import object_sdf

        key = _mesh_key(mesh)
        if key not in self._sdf_cache:
            if len(self._sdf_cache) >= 4:
                self._sdf_cache.pop(next(iter(self._sdf_cache)))
            self._sdf_cache[key] = object_sdf(mesh)
        return self._sdf_cache[key]

    def transition_wrist_velocity(self, seq: HOISequence, frame: int) -> dict[str, float]:
        """Wrist speed (m/s) per hand across the grasp/interaction transition frame."""
        frames = np.array([max(frame - 1, 0), min(frame + 1, seq.num_frames - 1)])
        outs = seq.hand_outputs(self.hand_model, frames=frames)
        dt = (frames[1] - frames[0]) / seq.fps
        return {
            s: round(float((o.joints[1, 0] - o.joints[0, 0]).norm()) / dt, 4)
            for s, o in outs.items()
        }

    def _decode(
        self,
        features: np.ndarray,
        mesh: ObjectMesh,
        text: str,
        n_g: int,
        cfg: GenerationConfig,
        sdf=None,  # noqa: ANN001 - SDFGrid of ``mesh`` for the contact refinement
        holders: tuple[str, ...] | None = None,
    ) -> HOISequence:
        frames = features.shape[0]
        zeros = np.zeros((frames, 3), np.float32)
        template = HOISequence(
            fps=self.fps,
            object_name=mesh.name,
            object_vertices=mesh.vertices.astype(np.float32),
            object_faces=mesh.faces.astype(np.int64),
            object_transl=zeros + self.object_position.astype(np.float32),
            object_orient=zeros,
            hands={
                s: HandTrack(zeros, np.zeros((frames, 45), np.float32), zeros)
                for s in ("right", "left")
            },
            hand_model=self.hand_model.name,
            texts={"detailed": [text]},
            labels={"grasp_frame": n_g - 1},
            metadata={"generator": "hoisynth.pipeline"},
        )
        seq = self.codec.decode(features, template, reference_position=self.object_position)
        if cfg.postprocess:
            seq = postprocess(seq, mesh, n_g - 1)
            if cfg.refine_contacts:
                from hoisynth.refine import refine_contacts

                seq = refine_contacts(seq, mesh, self.hand_model, n_g - 1, sdf=sdf, holders=holders)
        seq.validate()
        return seq


def detect_grasp_frames(features: torch.Tensor, config: FeatureConfig, default: int) -> int:
    """Frames up to the grasp of single-stage samples (B, T, D): the last frame before the
    object (in any sample) has moved 1 cm from where it started, at least 2; ``default`` when
    it never moves."""
    sl = config.slices()
    pos = features[..., sl["object.position"]]
    moved = (pos - pos[:, :1]).norm(dim=-1) > 0.01  # (B, T)
    any_moved = moved.any(dim=0)
    if not bool(any_moved.any()):
        return int(min(default, features.shape[1] - 1))
    first = int(torch.nonzero(any_moved)[0, 0])
    return int(min(max(first, 2), features.shape[1] - 1))


def postprocess(
    seq: HOISequence, mesh: ObjectMesh, grasp_frame: int, sigma: float = 1.0
) -> HOISequence:
    """Light clean-up: object exactly static until the grasp, never below the table, and
    Gaussian-smoothed translations (``sigma`` frames)."""
    from hoisynth.geometry.rotations import axis_angle_to_matrix
    from hoisynth.geometry.smoothing import gaussian_smooth

    obj_t = np.asarray(seq.object_transl, np.float64).copy()
    obj_r = np.asarray(seq.object_orient, np.float64).copy()
    obj_t[: grasp_frame + 1] = obj_t[0]
    obj_r[: grasp_frame + 1] = 0.0
    obj_t[: grasp_frame + 1, 2] = 0.0
    if sigma > 0 and len(obj_t) > grasp_frame + 2:
        tail = slice(grasp_frame + 1, None)
        obj_t[tail] = gaussian_smooth(obj_t[tail], sigma, axis=0)
    rot = axis_angle_to_matrix(torch.as_tensor(obj_r)).numpy()
    lowest = np.einsum("tij,vj->tvi", rot, mesh.vertices)[..., 2].min(axis=1) + obj_t[:, 2]
    obj_t[:, 2] -= np.minimum(lowest, 0.0)
    hands = {}
    for side, track in seq.hands.items():
        transl = np.asarray(track.transl, np.float64)
        if sigma > 0:
            transl = gaussian_smooth(transl, sigma, axis=0)
        hands[side] = HandTrack(
            track.global_orient,
            track.hand_pose,
            transl.astype(np.float32),
            track.betas,
            track.scale,
            track.present,
        )
    from dataclasses import replace

    return replace(
        seq,
        object_transl=obj_t.astype(np.float32),
        object_orient=obj_r.astype(np.float32),
        hands=hands,
    )


def summarize(
    seqs: list[HOISequence],
    hand_model,  # noqa: ANN001 - HandModel
    stride: int = 2,
    sdf_for: Callable[[ObjectMesh], Any] | None = None,
) -> list[dict[str, Any]]:
    """Quick physics figures per generated sample (every ``stride``-th frame):

    - ``mean_penetration_mm`` / ``max_penetration_mm``: deepest hand vertex inside the object,
      per frame and hand, averaged / at most;
    - ``near_surface_vertex_ratio``: the share of hand vertices within 5 mm of the object's
      surface, over all frames and both hands (how much of the hands touches the object);
    - ``active_hands`` and ``holding_frame_fraction``: per hand, the share of frames after the
      grasp in which it holds the object (at least 10 vertices within 5 mm); a hand holding in at
      least half of them is active.

    ``sdf_for(mesh)`` gives the signed-distance grid of a sequence's object (e.g.
    :meth:`HOIPipeline.object_sdf`, which generation already built); by default one refinement
    grid is built per distinct object.
    """
    from hoisynth.data.stats import active_hands, hand_object_distances

    if sdf_for is None:
        from hoisynth.refine import object_sdf

        grids: dict[str, Any] = {}

        def sdf_for(mesh: ObjectMesh):  # noqa: ANN202
            key = _mesh_key(mesh)
            if key not in grids:
                grids[key] = object_sdf(mesh)
            return grids[key]

    rows = []
    for seq in seqs:
        mesh = ObjectMesh(seq.object_vertices, seq.object_faces, name=seq.object_name)
        sdf = sdf_for(mesh)
        frames = np.arange(0, seq.num_frames, stride)
        dist = hand_object_distances(seq, hand_model, frames, sdf)
        depth = np.concatenate([np.maximum(-d.min(axis=1), 0.0) for d in dist.values()])
        near = np.mean([(np.abs(d) < CONTACT_DISTANCE_M).mean() for d in dist.values()])
        label, fraction = active_hands(seq, hand_model, stride=stride, sdf=sdf)
        rows.append({
            "mean_penetration_mm": round(float(depth.mean()) * 1000, 3),
            "max_penetration_mm": round(float(depth.max()) * 1000, 3),
            "near_surface_vertex_ratio": round(float(near), 4),
            "active_hands": label,
            "holding_frame_fraction": {k: round(v, 3) for k, v in fraction.items()},
        })  # fmt: skip
    return rows
