"""The sampling settings of one generation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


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
        contact_track: with ``postprocess``, make the object track consistent with contact:
            static until a hand holds it, carried rigidly by the holding hand(s), put down on
            the table, hands above the table and apart
            (:func:`hoisynth.refine_track.consistent_track`).
        scene_guidance: a scene guide (:class:`hoisynth.pipeline.scene_hooks.SceneGuide`, e.g.
            ``hoisynth.scene.guidance.SceneGuidance(scene, text)``): scene-aware sampling with
            the model's own weights (the object carried to the goal the prompt names, clear of
            the scene's parts, put down on the goal's support). None: no scene guidance.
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
    contact_track: bool = True
    scene_guidance: Any = None
