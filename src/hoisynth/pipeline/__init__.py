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

The package, one job per module: :mod:`.inputs` (the prompt check, the object placed on the
table, the errors), :mod:`.config` (:class:`GenerationConfig`), :mod:`.grasp_reference`
(:class:`GraspReference`), :mod:`.stages` (:class:`StageModel`, the sampler and steps a stage
runs), :mod:`.join` (the table of joining strategies), :mod:`.core` (:class:`HOIPipeline`),
:mod:`.cleanup` (post-processing) and :mod:`.summary` (:func:`summarize`). Every public name is
importable from ``hoisynth.pipeline``.
"""

from hoisynth.geometry.mesh import rest_on_table
from hoisynth.pipeline.cleanup import postprocess
from hoisynth.pipeline.config import GenerationConfig
from hoisynth.pipeline.core import (
    DEFAULT_GUIDANCE_SCALE,
    DEFAULT_MODEL_DIR,
    MIN_INTERACTION_FRAMES,
    HOIPipeline,
)
from hoisynth.pipeline.grasp_reference import GraspReference
from hoisynth.pipeline.inputs import (
    MAX_PROMPT_CHARS,
    PipelineError,
    PromptWarning,
    check_prompt,
    load_object,
    mesh_key,
    placed_object,
)
from hoisynth.pipeline.join import JOINS, Join, choose_join
from hoisynth.pipeline.stages import (
    SamplingPlan,
    StageModel,
    StageOutputs,
    detect_grasp_frames,
    sampled_window,
)
from hoisynth.pipeline.summary import CONTACT_DISTANCE_M, summarize

__all__ = [
    "CONTACT_DISTANCE_M",
    "DEFAULT_GUIDANCE_SCALE",
    "DEFAULT_MODEL_DIR",
    "JOINS",
    "MAX_PROMPT_CHARS",
    "MIN_INTERACTION_FRAMES",
    "GenerationConfig",
    "GraspReference",
    "HOIPipeline",
    "Join",
    "PipelineError",
    "PromptWarning",
    "SamplingPlan",
    "StageModel",
    "StageOutputs",
    "check_prompt",
    "choose_join",
    "detect_grasp_frames",
    "load_object",
    "mesh_key",
    "placed_object",
    "postprocess",
    "rest_on_table",
    "sampled_window",
    "summarize",
]
