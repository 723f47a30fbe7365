"""The two-stage pipeline: text + object mesh in, decoded :class:`HOISequence` samples out."""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from hoisynth.data.features import FeatureCodec, FeatureConfig
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import HoisynthError
from hoisynth.generative import sampling as gs
from hoisynth.generative._common import randn
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.base import HandModel
from hoisynth.models.conditioning import Condition
from hoisynth.pipeline.cleanup import postprocess
from hoisynth.pipeline.config import GenerationConfig
from hoisynth.pipeline.grasp_reference import GraspReference
from hoisynth.pipeline.inputs import (
    PipelineError,
    PromptWarning,
    check_prompt,
    mesh_key,
    placed_object,
)
from hoisynth.pipeline.join import choose_join
from hoisynth.pipeline.stages import (
    SamplingPlan,
    StageModel,
    StageOutputs,
    detect_grasp_frames,
    sampled_window,
)
from hoisynth.pipeline.summary import summarize

if TYPE_CHECKING:
    from hoisynth.geometry.bps import BPSBasis
    from hoisynth.geometry.sdf_grid import SDFGrid
    from hoisynth.text.encoders import TextEncoder

#: Classifier-free guidance scale of a model whose model.json names none (FlowHOI's).
DEFAULT_GUIDANCE_SCALE = 2.5
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent.parent / "assets" / "models" / "default"
#: Frames after the grasp that a requested length should at least leave (half a second at 20 fps).
MIN_INTERACTION_FRAMES = 10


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
        bps: BPSBasis,
        hand_model: HandModel | None = None,
        text_encoder: TextEncoder | None = None,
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
        self._sdf_cache: dict[str, SDFGrid] = {}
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
    def text_encoder(self) -> TextEncoder:
        if self._text_encoder is None:
            from hoisynth.text import get_text_encoder

            self._text_encoder = get_text_encoder(self.full.config.data.text_encoder)
        return self._text_encoder

    # ------------------------------------------------------------------ conditions
    def condition(
        self,
        text: str,
        mesh: ObjectMesh,
        num: int,
        frames: int,
        stage: StageModel,
        encoded: tuple[Any, torch.Tensor] | None = None,
    ) -> Condition:
        """The condition of ``num`` samples of ``frames`` frames; ``encoded`` is an earlier
        ``(text embedding, object code)`` of the same text and mesh (both stages share it)."""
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
        scene: Any = None,
    ) -> StageOutputs:
        """Run both stages; return raw (de-normalised) features of each (see :class:`StageOutputs`).

        ``scene``: the encoder input of one scene (a ``hoisynth.scene`` ``SceneBatch``) for a
        model whose interaction stage takes a scene; refused for a model without one."""
        cfg = config or GenerationConfig()
        text = check_prompt(text)
        if not 1 <= num_samples <= 256:
            raise PipelineError(f"num_samples must be between 1 and 256, got {num_samples}")
        if scene is not None and not self.full.has_scene_input:
            raise PipelineError(
                "this model has no scene input (its interaction stage was trained without a "
                "scene); run it without a scene or use a scene-conditioned model"
            )
        # Everything the request chooses is checked before any sampling.
        if grasp_reference is not None:
            if self.grasp is None:
                raise PipelineError(
                    "grasp guidance needs a two-stage model; this one is single-stage"
                )
            grasp_reference.validate()
        join = None if self.grasp is None else choose_join(cfg.join, self.full.kind)
        plans = {"full": self.full.plan(cfg.sampler, cfg.steps)}
        if self.grasp is not None:
            plans["grasp"] = self.grasp.plan(cfg.sampler, cfg.steps)
        mesh = placed_object(object_mesh)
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
        f_win = sampled_window(self.full, f_len, n)
        if join is None:  # single-stage model: the whole sequence in one pass
            cond_f = self.condition(text, mesh, num_samples, f_win, self.full, encoded)
            cond_f.frame_mask[:, n:] = False
            guide = self._guide_callback(cfg, text, mesh, n_g, n, f_win, num_samples, seed)
            full_raw = self._sample_stage(
                self.full, plans["full"], cond_f, f_len, cfg, gen, guide, f_win, scene
            )[:, :n]
            n_g = detect_grasp_frames(full_raw, self.codec.config, n_g)
            hands = torch.as_tensor(np.arange(self.codec.config.object_dim, self.codec.dim))
            grasp_raw = full_raw[:, :n_g, hands]
            return StageOutputs(grasp_raw.double(), full_raw.double(), mesh, n_g, "none", plans)
        # ---- stage 1: grasping (hands only, window of g_len with n_g real frames)
        g_win = sampled_window(self.grasp, g_len, n_g)
        cond_g = self.condition(text, mesh, num_samples, g_win, self.grasp, encoded)
        cond_g.frame_mask[:, n_g:] = False
        callback = None
        if grasp_reference is not None:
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
        grasp_raw = self._sample_stage(
            self.grasp, plans["grasp"], cond_g, g_len, cfg, gen, callback, g_win
        )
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
        cond_f = self.condition(text, mesh, num_samples, f_win, self.full, encoded)
        cond_f.frame_mask[:, n:] = False
        callback = join.callback(values, known, n_g)
        guide = self._guide_callback(
            cfg, text, mesh, n_g, n, f_win, num_samples, seed, prefix[:, :n_g]
        )
        if guide is not None:  # scene guidance after the join (it sees the prefix in place)
            callback = gs.compose(callback, guide)
        full_raw = self._sample_stage(
            self.full, plans["full"], cond_f, f_len, cfg, gen, callback, f_win, scene
        )
        full_raw = full_raw[:, :n]
        if join.exact_prefix:  # the prefix is exactly the grasp stage's output
            full_raw[:, :n_g] = prefix[:, :n_g]
        return StageOutputs(grasp_raw.double(), full_raw.double(), mesh, n_g, join.name, plans)

    def _guide_callback(
        self,
        cfg: GenerationConfig,
        text: str,
        mesh: ObjectMesh,
        n_g: int,
        n: int,
        window: int,
        num: int,
        seed: int,
        prefix: torch.Tensor | None = None,
    ) -> gs.StepCallback | None:
        """The scene guide's callback of the interaction stage (None without a guide);
        ``prefix``: the grasping stage's output (de-normalised, the interaction columns)."""
        if cfg.scene_guidance is None:
            return None
        from hoisynth.pipeline.scene_hooks import GuideContext

        ctx = GuideContext(
            text=text, features=self.codec.config, stage=self.full, grasp_frames=n_g, frames=n,
            window=window, num_samples=num, object_position=self.object_position.copy(),
            mesh=mesh, fps=self.fps, hand_model=self.hand_model, seed=int(seed), prefix=prefix,
        )  # fmt: skip
        return cfg.scene_guidance.sampling_callback(ctx)

    def _sample_stage(
        self,
        stage: StageModel,
        plan: SamplingPlan,
        cond: Condition,
        length: int,
        cfg: GenerationConfig,
        gen: torch.Generator,
        callback: gs.StepCallback | None,
        window: int | None = None,
        scene: Any = None,
    ) -> torch.Tensor:
        """De-normalised samples (B, window, D) of one stage model whose training window is
        ``length`` frames; only the first ``window`` (default ``length``) frames are sampled.
        With a ``scene`` the network is the stage's bound to it (encoded once)."""
        num = cond.frame_mask.shape[0]
        window = length if window is None else window
        # The noise of the whole training window, cut: a seed gives the same motion whether or
        # not the padding is sampled.
        dim = stage.mean.numel()
        x_init = randn((num, length, dim), torch.empty(0), gen)[:, :window]
        with torch.no_grad() if callback is None else torch.enable_grad():
            x = gs.sample(
                stage.process,
                stage.net if scene is None else stage.net.bind(scene),
                (num, window, dim),
                cond,
                sampler=plan.sampler,
                steps=plan.steps,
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
        scene: Any = None,
    ) -> list[HOISequence]:
        """Generate ``num_samples`` motions for ``text`` and ``object_mesh`` (deterministic per seed).

        ``scene``: see :meth:`generate_features` (``hoisynth.scene.generation`` prepares it).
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
        res = self.generate_features(
            text, object_mesh, num_samples, seed, cfg, grasp_reference, scene
        )
        seconds = time.perf_counter() - t0
        out = []
        sdf = None
        if cfg.postprocess and (cfg.refine_contacts or cfg.contact_track):  # one grid for all
            sdf = self.object_sdf(res.mesh)
        # A text naming both hands has both hold the object; else the nearest one does.
        holders = ("right", "left") if parse_prompt(text).hands == "both" else None
        # What was actually run: the interaction stage's sampler and steps (and the grasping
        # stage's, which may differ for a stage of the other kind).
        full_plan = res.plans["full"]
        used: dict[str, Any] = {"sampler": full_plan.sampler, "steps": full_plan.steps}
        if "grasp" in res.plans:
            used.update(
                grasp_sampler=res.plans["grasp"].sampler, grasp_steps=res.plans["grasp"].steps
            )
        used.update(
            guidance_scale=self.resolve_guidance(cfg),
            join=res.join,
            grasp_guidance=grasp_reference is not None,
            **(
                {"scene_guidance": cfg.scene_guidance.describe()}
                if cfg.scene_guidance is not None
                else {}
            ),
            postprocess={
                "light": cfg.postprocess,
                "refine_contacts": cfg.postprocess and cfg.refine_contacts,
                "contact_track": cfg.postprocess and cfg.contact_track,
            },
        )
        for b in range(num_samples):
            seq = self._decode(
                res.full[b].numpy(), res.mesh, text, res.grasp_frames, cfg, sdf, holders
            )
            velocity = self.transition_wrist_velocity(seq, res.grasp_frames - 1)
            seq.metadata.update(used)
            seq.metadata.update(
                seed=int(seed),
                sample=b,
                seconds=round(seconds / num_samples, 4),
                transition_wrist_velocity=velocity,
            )
            out.append(seq)
            if progress is not None:
                progress(b + 1)
        return out

    def summarize(self, seqs: list[HOISequence], stride: int = 2) -> list[dict[str, Any]]:
        """:func:`summarize` with this pipeline's hand model and SDF grids."""
        return summarize(seqs, self.hand_model, stride, sdf_for=self.object_sdf)

    def object_sdf(self, mesh: ObjectMesh) -> SDFGrid:
        """The refinement's signed-distance grid of ``mesh`` (in its own frame), kept for the
        last few meshes so that generation and :func:`summarize` build it once per object."""
        from hoisynth.refine import object_sdf

        key = mesh_key(mesh)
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
        sdf: SDFGrid | None = None,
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
        # A scene guide says what the object rests on (a shelf board instead of the table).
        support = None if cfg.scene_guidance is None else cfg.scene_guidance.support
        if cfg.postprocess:
            seq = postprocess(seq, mesh, n_g - 1)
            posed: dict[str, torch.Tensor] = {}  # the refined hands' vertices, posed once
            if cfg.refine_contacts:
                from hoisynth.refine import refine_contacts

                seq = refine_contacts(
                    seq, mesh, self.hand_model, n_g - 1, sdf=sdf, holders=holders,
                    support=support, posed=posed,
                )  # fmt: skip
            fixed = bool(getattr(cfg.scene_guidance, "fixes_object_track", False))
            if cfg.contact_track and not fixed:
                from hoisynth.refine_track import consistent_track

                seq = consistent_track(
                    seq, mesh, self.hand_model, n_g - 1, text, sdf, support=support,
                    vertices=posed,
                )  # fmt: skip
            elif cfg.contact_track:  # a guide set the object's track: only the hands' part
                from hoisynth.refine_track import lift_above_table

                given = {s: v.double().numpy() for s, v in posed.items()}
                if len(given) < len(seq.present_sides):
                    given = None
                seq = lift_above_table(seq, self.hand_model, vertices=given)
            finish = getattr(cfg.scene_guidance, "finish", None)
            if finish is not None:  # e.g. hands pushed out of the scene's parts
                seq = finish(seq, self.hand_model)
        seq.validate()
        return seq
