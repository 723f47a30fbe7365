"""Light post-processing of a decoded sample: the object exactly static until the grasp and
never below the table, smoothed translations. (The contact refinement is
:func:`hoisynth.refine.refine_contacts`.)"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from hoisynth.data.sequence import HOISequence
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.rotations import axis_angle_to_matrix
from hoisynth.geometry.smoothing import gaussian_smooth


def postprocess(
    seq: HOISequence, mesh: ObjectMesh, grasp_frame: int, sigma: float = 1.0
) -> HOISequence:
    """Light clean-up: object exactly static until the grasp, never below the table, and
    Gaussian-smoothed translations (``sigma`` frames)."""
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
        hands[side] = replace(track, transl=transl.astype(np.float32))
    return replace(
        seq,
        object_transl=obj_t.astype(np.float32),
        object_orient=obj_r.astype(np.float32),
        hands=hands,
    )
