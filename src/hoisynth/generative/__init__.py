"""Generative processes, kept apart from the networks they train and sample.

- :mod:`.schedules`  beta schedules (cosine, linear) and derived arrays
- :mod:`.diffusion`  Gaussian diffusion: forward process, loss, DDPM / DDIM steps (DiffH2O)
- :mod:`.flow`       conditional flow matching on the OT path, x- or v-prediction (FlowHOI)
- :mod:`.solvers`    Euler / midpoint / Heun ODE steps
- :mod:`.guidance`   classifier-free guidance and training-time condition dropout
- :mod:`.sampling`   one ``sample()`` for both processes, with a per-step callback API
- :mod:`.alignment`  motion-text contrastive alignment loss (FlowHOI eq. 20)
- :mod:`.metrics`    sample-set distances (sliced Wasserstein, MMD)

Every network is a :class:`hoisynth.models.conditioning.Denoiser` called as
``net(x (B, T, D), t (B,), cond)``.
"""

from hoisynth.generative._common import TrainOutput, masked_mse
from hoisynth.generative.alignment import (
    AlignmentConfig,
    AlignmentOutput,
    MotionEncoder,
    MotionTextAlignment,
    TextProjector,
    info_nce,
)
from hoisynth.generative.diffusion import (
    DiffusionConfig,
    DiffusionStep,
    GaussianDiffusion,
    respaced_timesteps,
)
from hoisynth.generative.flow import FlowConfig, FlowMatching
from hoisynth.generative.guidance import (
    DEFAULT_COND_DROP_PROB,
    DEFAULT_GUIDANCE_SCALE,
    GuidedDenoiser,
    cfg_denoise,
    condition_dropout,
    drop_mask,
)
from hoisynth.generative.metrics import mmd_rbf, sliced_wasserstein, wasserstein_1d
from hoisynth.generative.sampling import (
    StepCallback,
    StepState,
    StepUpdate,
    compose,
    gradient_guidance,
    hard_clamp,
    impute_clean,
    sample,
    soft_inpaint,
)
from hoisynth.generative.schedules import NoiseSchedule, cosine_alpha_bar, make_betas
from hoisynth.generative.solvers import SOLVERS, solver_step

__all__ = [
    "DEFAULT_COND_DROP_PROB",
    "DEFAULT_GUIDANCE_SCALE",
    "SOLVERS",
    "AlignmentConfig",
    "AlignmentOutput",
    "DiffusionConfig",
    "DiffusionStep",
    "FlowConfig",
    "FlowMatching",
    "GaussianDiffusion",
    "GuidedDenoiser",
    "MotionEncoder",
    "MotionTextAlignment",
    "NoiseSchedule",
    "StepCallback",
    "StepState",
    "StepUpdate",
    "TextProjector",
    "TrainOutput",
    "cfg_denoise",
    "compose",
    "condition_dropout",
    "cosine_alpha_bar",
    "drop_mask",
    "gradient_guidance",
    "hard_clamp",
    "impute_clean",
    "info_nce",
    "make_betas",
    "masked_mse",
    "mmd_rbf",
    "respaced_timesteps",
    "sample",
    "sliced_wasserstein",
    "soft_inpaint",
    "solver_step",
    "wasserstein_1d",
]
