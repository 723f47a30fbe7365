"""Build OpenHand's shipped asset: ``python -m hoisynth.hands.openhand.build [OUT.npz]``.

The build is deterministic (no randomness except the seeded PCA sampling, no time stamps): two
runs give identical arrays. It takes about 5-10 s on one CPU core with the default 1 mm grid
(field sampling and marching cubes ~2 s, surface projection ~2 s, pose solves ~2 s).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoisynth._io import atomic_save_npz
from hoisynth.hands.openhand import mesh_build, poses, skinning
from hoisynth.hands.openhand.asset import ASSET_VERSION, DEFAULT_ASSET
from hoisynth.hands.openhand.skeleton import build_skeleton, palm_frame


@dataclass(frozen=True)
class BuildConfig:
    """Settings of one build (the shipped asset uses the defaults)."""

    mesh: mesh_build.MeshConfig = field(default_factory=mesh_build.MeshConfig)
    pca_samples: int = 4000
    seed: int = 0


def build_arrays(config: BuildConfig = BuildConfig()) -> dict[str, np.ndarray]:
    """Everything the asset stores, as plain arrays (right hand, canonical frame, metres)."""
    sk = build_skeleton()
    v, f = mesh_build.extract_mesh(sk, config.mesh)
    w = skinning.skin_weights(v, f, sk)
    reg = skinning.joint_regressor(v, sk, w)
    tips = skinning.tip_vertex_ids(v, w, sk)
    shapedirs = skinning.shape_blendshapes(v, w, sk)
    library = poses.build_pose_library(sk)
    comps, mean, var = poses.pca_basis(library, sk, config.pca_samples, config.seed)
    names = list(library)
    pf = palm_frame("right")
    return {
        "version": np.array(ASSET_VERSION),
        "v_template": v.astype(np.float32),
        "faces": f.astype(np.int32),
        "j_regressor": reg.astype(np.float32),
        "skin_weights": w.astype(np.float32),
        "shapedirs": shapedirs.astype(np.float32),
        "parents": sk.parents.astype(np.int64),
        "pca_components": comps.astype(np.float32),
        "pca_mean": mean.astype(np.float32),
        "pca_variance": var.astype(np.float32),
        "tip_vertex_ids": tips.astype(np.int64),
        "joint_limits": poses.joint_limits(sk).astype(np.float32),
        "anatomical_ranges": poses.anatomical_ranges().astype(np.float32),
        "joint_frames": sk.frames.astype(np.float32),
        "rest_joints": sk.joints.astype(np.float32),
        "pose_names": np.array(names),
        "poses": np.stack([library[n] for n in names]).astype(np.float32),
        "palm_center": pf.center.astype(np.float32),
        "palm_normal": pf.normal.astype(np.float32),
        "finger_dir": pf.finger_dir.astype(np.float32),
        "thumb_dir": pf.thumb_dir.astype(np.float32),
        "shape_names": np.array(skinning.SHAPE_NAMES),
    }


def build_asset(path: str | Path = DEFAULT_ASSET, config: BuildConfig = BuildConfig()) -> Path:
    """Build and atomically write the asset to ``path``; returns the path."""
    arrays = build_arrays(config)
    atomic_save_npz(path, **arrays)
    return Path(path)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    out = build_asset(args[0] if args else DEFAULT_ASSET)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
