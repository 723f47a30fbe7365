"""Where OpenHand's asset lives and how its arrays become :class:`HandModelData`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hoisynth.hands.model_data import NUM_POSE_PARAMS, HandModelData

ASSET_VERSION = "openhand_v1"
DEFAULT_ASSET = Path(__file__).resolve().parents[2] / "assets" / "openhand_v1.npz"


def arrays_to_model_data(arrays: dict[str, np.ndarray]) -> HandModelData:
    """Right-hand :class:`HandModelData` from the asset arrays (posedirs are zeros: OpenHand
    has no pose-corrective blend shapes)."""
    v = arrays["v_template"].astype(np.float64)
    data = HandModelData(
        side="right",
        v_template=v,
        faces=arrays["faces"].astype(np.int64),
        j_regressor=arrays["j_regressor"].astype(np.float64),
        skin_weights=arrays["skin_weights"].astype(np.float64),
        shapedirs=arrays["shapedirs"].astype(np.float64),
        posedirs=np.zeros((v.shape[0], 3, 9 * 15)),
        parents=arrays["parents"].astype(np.int64),
        pca_components=arrays["pca_components"].astype(np.float64),
        pca_mean=arrays["pca_mean"].astype(np.float64),
        tip_vertex_ids=arrays["tip_vertex_ids"].astype(np.int64),
        joint_limits=arrays["joint_limits"].astype(np.float64),
        name="openhand",
        extra={"version": str(arrays["version"]), "license": "Apache-2.0 (procedural)"},
    )
    data.validate()
    assert data.pca_components.shape == (NUM_POSE_PARAMS, NUM_POSE_PARAMS)
    return data
