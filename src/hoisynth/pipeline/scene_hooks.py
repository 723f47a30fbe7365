"""How scene guidance plugs into a generation without the pipeline knowing about scenes.

A scene guide (``GenerationConfig.scene_guidance``; :class:`hoisynth.scene.guidance.SceneGuidance`
builds one from a scene and the prompt) is handed in from above, like the benchmark's physics
columns: the scene layer sits above the pipeline. The pipeline asks it for two things:

- ``sampling_callback(context)``: a step callback for the interaction stage's sampling (composed
  after the join's), given a :class:`GuideContext` (what the stage samples: columns,
  normalisation, frames, the object and where it stands), or None;
- ``support``: ``positions (T, 3) -> (T,)`` heights of the surface under the object (a shelf
  board instead of the table), which the post-processing puts a released object down on
  (:func:`hoisynth.refine.refine_contacts`, :func:`hoisynth.refine_track.consistent_track`), or
  None for the table;

and records ``describe()`` in every sample's ``metadata["scene_guidance"]``. A guide may also
have ``finish(seq, hand_model) -> seq``, run after the post-processing (with ``postprocess``),
and ``fixes_object_track = True`` when it sets the object's track itself (a planned path): the
contact-consistent track (:func:`hoisynth.refine_track.consistent_track`) is then not rebuilt
from the contacts, only the hands are lifted above the table.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import torch

if TYPE_CHECKING:
    from hoisynth.data.features import FeatureConfig
    from hoisynth.generative.sampling import StepCallback
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.hands.base import HandModel
    from hoisynth.pipeline.stages import StageModel


@dataclass
class GuideContext:
    """What the interaction stage samples, for a scene guide's callback.

    Attributes:
        text: the prompt.
        features: the feature layout (``features.slices()`` names the columns).
        stage: the interaction stage (``normalize`` / ``denormalize``, ``mean`` / ``std``).
        grasp_frames: frames of the grasping stage (the grasp frame is ``grasp_frames - 1``).
        frames: real frames of the sequence; the sampled window is ``window`` (>= ``frames``).
        window: frames sampled.
        num_samples: batch size.
        object_position: (3,) where the object stands at the grasp (world frame, the origin of
            the position features).
        mesh: the placed object (its frame origin is its base centre).
        fps: frame rate.
        hand_model: the pipeline's hand model.
        seed: the generation's seed (a guide's own random choices use it).
        prefix: (B, grasp_frames, D) the grasping stage's output in the interaction stage's
            columns, de-normalised (the hands' poses up to the grasp; the object columns are
            the object at rest), or None (a single-stage model has no grasp before sampling).
    """

    text: str
    features: FeatureConfig
    stage: StageModel
    grasp_frames: int
    frames: int
    window: int
    num_samples: int
    object_position: np.ndarray
    mesh: ObjectMesh
    fps: float
    hand_model: HandModel
    seed: int = 0
    prefix: torch.Tensor | None = None


@runtime_checkable
class SceneGuide(Protocol):
    """What ``GenerationConfig.scene_guidance`` must provide (see the module docstring)."""

    support: Callable[[np.ndarray], np.ndarray] | None

    def sampling_callback(self, context: GuideContext) -> StepCallback | None: ...

    def describe(self) -> dict[str, Any]: ...
