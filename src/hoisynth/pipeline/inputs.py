"""The pipeline's inputs: the prompt check, the object (a mesh, a mesh file or a built-in name)
placed on the table, and the pipeline's errors and warnings."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoisynth.errors import HoisynthError
from hoisynth.geometry.mesh import SUPPORTED_SUFFIXES, ObjectMesh, rest_on_table

MAX_PROMPT_CHARS = 1000


class PromptWarning(UserWarning):
    """A prompt the model may not follow (e.g. not English)."""


class PipelineError(HoisynthError):
    """Bad input to the generation pipeline (text, object, grasp reference, checkpoint)."""


def check_prompt(text: str) -> str:
    """``text`` stripped; raises on an empty or overlong prompt."""
    if not isinstance(text, str) or not text.strip():
        raise PipelineError(
            "the prompt is empty; describe the motion, e.g. 'The person lifts the mug.'"
        )
    if len(text) > MAX_PROMPT_CHARS:
        raise PipelineError(
            f"the prompt has {len(text)} characters; keep it under {MAX_PROMPT_CHARS} (one or two sentences)"
        )
    return text.strip()


def load_object(obj: ObjectMesh | str | Path) -> ObjectMesh:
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


def placed_object(obj: ObjectMesh | str | Path) -> ObjectMesh:
    """The object as the pipeline places it: resting on the table at the origin."""
    return rest_on_table(load_object(obj))


def mesh_key(mesh: ObjectMesh) -> str:
    """The fingerprint of a mesh rounded to float32 (what a saved sequence holds), so the mesh a
    sample was generated for and the mesh read back from the sample share their SDF grid."""
    return ObjectMesh(mesh.vertices.astype(np.float32), mesh.faces, mesh.name).fingerprint
