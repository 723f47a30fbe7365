"""Write a fake GRAB download with GRAB's real layout, key names, nesting and dtypes (tests only).

Layout (as unzipped from GRAB)::

    root/grab/s<N>/<object>_<intent>[_<k>].npz
    root/tools/object_meshes/contact_meshes/<object>.ply      (and table.ply)
    root/tools/subject_meshes/<gender>/s<N>_rhand.ply          (and _lhand.ply)

Each ``.npz`` holds 0-d arrays; ``body``, ``lhand``, ``rhand``, ``object``, ``table`` and
``contact`` are dicts inside 0-d object arrays (saved with numpy's pickling, like GRAB).

The scene is designed in hoisynth's frame (table top z = 0, person at -y facing +y) and then moved
to a GRAB-like world: rotated by 180 degrees about z (the subject faces -y) and shifted so the
table top is 0.8 m above the floor. Objects are boxes centred on their frame's origin. The right
hand approaches the object's front face, touches it from frame ``contact_frame`` on (1 mm deep)
and holds it rigidly while the object is lifted, moved sideways and turned from ``lift_frame`` on;
the left hand rests far away. Hands are the fake MANO of ``mano_fixture`` with per-subject
templates ``v_template + shapedirs @ betas`` (exactly in the shape space), so the ground truth in
hoisynth's frame is known: :class:`FakeSequence`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoisynth.hands.mano import MANOModel, close_boundary_loops, mano_data_from_dict
from mano_fixture import fake_mano_dict

GRAB_FPS = 120.0
#: hoisynth frame -> GRAB-like world: x_grab = GRAB_ROT @ x + GRAB_OFFSET.
GRAB_ROT = Rotation.from_rotvec([0.0, 0.0, np.pi])
GRAB_OFFSET = np.array([0.3, 0.1, 0.8])
#: SMPL-X body frame (y up, facing +z) -> hoisynth frame (z up, facing +y).
BODY_TO_OURS = Rotation.from_matrix([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
OBJECT_EXTENTS: dict[str, tuple[float, float, float]] = {
    "mug": (0.08, 0.08, 0.10),
    "stapler": (0.05, 0.16, 0.05),
    "apple": (0.075, 0.075, 0.075),
}
DEFAULT_EXTENTS = (0.07, 0.07, 0.09)
TABLE_EXTENTS = (1.2, 0.8, 0.04)
TABLE_CENTRE = np.array([0.0, 0.15, -0.02])  # table top at z = 0
NUM_BODY_VERTS = 10475
N_COMPS = 24


@dataclass
class FakeSequence:
    """Ground truth of one fake sequence in hoisynth's frame (T frames at 120 fps).

    ``hands[side]`` holds ``global_orient`` (T, 3), ``full_pose`` (T, 45), ``transl`` (T, 3) and
    ``betas`` (10,) such that ``mano.forward(..., betas=betas)`` gives the hand in our frame.
    """

    name: str
    path: Path
    object_name: str
    object_transl: np.ndarray
    object_orient: np.ndarray
    object_vertices: np.ndarray
    object_faces: np.ndarray
    hands: dict[str, dict[str, np.ndarray]]
    lift_frame: int
    contact_frame: int


@dataclass
class FakeGrab:
    root: Path
    seq_dir: Path
    sequences: dict[str, FakeSequence] = field(default_factory=dict)


def fixture_mano(seed: int = 0) -> MANOModel:
    """The model :func:`mano_fixture.write_fake_mano_dir` describes (float64, flat hand mean)."""
    right = close_boundary_loops(mano_data_from_dict(fake_mano_dict("right", seed), "right"))
    left = close_boundary_loops(mano_data_from_dict(fake_mano_dict("left", seed), "left"))
    return MANOModel(right, left, flat_hand_mean=True, dtype=torch.float64)


def subject_betas(subject: int, side: str) -> np.ndarray:
    rng = np.random.default_rng(1000 * subject + (side == "left"))
    return rng.normal(scale=0.3, size=10)


def subject_gender(subject: int) -> str:
    return "male" if subject in (1, 2, 8, 9, 10) else "female"


def _min_jerk(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return 10 * x**3 - 15 * x**4 + 6 * x**5


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(vertices=vertices, faces=faces, process=False).export(str(path))


def save_grab_npz(path: Path, data: dict[str, Any]) -> None:
    """Save like GRAB: every value becomes a 0-d array (dicts as pickled object arrays)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        **{k: np.asarray(v, dtype=object) if isinstance(v, dict) else v for k, v in data.items()},
    )


def _grab_stem(obj: str, action: str, take: int | None) -> str:
    return f"{obj}_{action}" + ("" if take is None else f"_{take}")


def write_fake_grab(
    root: str | Path,
    sequences: list[tuple[str | int, str, str, int | None]] | None = None,
    n_frames: int = 240,
    *,
    lift_frame: int = 100,
    contact_frame: int = 60,
    with_fullpose: bool = True,
    mano_seed: int = 0,
) -> FakeGrab:
    """Write fake GRAB sequences ``(subject, object, intent, take)`` (take None: no number).

    ``with_fullpose=False`` leaves out ``params.fullpose`` so readers must decode the 24 PCA
    coefficients of ``params.hand_pose``.
    """
    if sequences is None:
        sequences = [("s1", "mug", "drink", 1)]
    root = Path(root)
    seq_dir = root / "grab"
    mano = fixture_mano(mano_seed)
    out = FakeGrab(root=root, seq_dir=seq_dir)
    t_idx = np.arange(n_frames)
    tau = np.maximum(t_idx - lift_frame, 0) / GRAB_FPS
    ease = 1.0 - np.exp(-tau / 0.4)
    approach = _min_jerk(t_idx / max(contact_frame, 1))

    tmesh = trimesh.creation.box(extents=TABLE_EXTENTS)
    _write_ply(root / "tools/object_meshes/contact_meshes/table.ply", tmesh.vertices, tmesh.faces)
    templates_done: set[tuple[int, str]] = set()

    for n, (subject, obj, action, take) in enumerate(sequences):
        sbj = int(str(subject).lstrip("s"))
        gender = subject_gender(sbj)
        rng = np.random.default_rng(17 + n)
        ext = OBJECT_EXTENTS.get(obj, DEFAULT_EXTENTS)
        box = trimesh.creation.box(extents=ext)
        obj_rel = f"tools/object_meshes/contact_meshes/{obj}.ply"
        _write_ply(root / obj_rel, box.vertices, box.faces)

        # ---- object in our frame: rests, then lifted, moved in x and turned about z
        c0 = np.array([0.0, 0.0, ext[2] / 2])
        obj_transl = c0 + np.stack([0.08 * ease, 0.0 * ease, 0.2 * ease], axis=1)
        obj_rot = Rotation.from_rotvec(np.stack([0 * ease, 0 * ease, 0.4 * ease], axis=1))

        hands: dict[str, dict[str, np.ndarray]] = {}
        grab_hands: dict[str, dict[str, Any]] = {}
        for side, key in (("right", "rhand"), ("left", "lhand")):
            betas = subject_betas(sbj, side)
            data = mano.model_data(side)
            comps = data.pca_components[:N_COMPS]
            coeff0 = rng.normal(scale=0.01, size=N_COMPS)
            wrist_rest = data.j_regressor[0] @ (data.v_template + data.shapedirs @ betas)
            if side == "right":
                coeffs = (0.3 + 0.7 * approach)[:, None] * coeff0
                r_hand = Rotation.from_rotvec([0.1, 0.0, 0.0])
                posed = (
                    mano(
                        torch.tensor(r_hand.as_rotvec()[None]),
                        torch.tensor((coeffs[contact_frame] @ comps)[None]),
                        betas=torch.tensor(betas[None]),
                    )
                    .vertices[0]
                    .numpy()
                )
                shift = np.array([-posed[:, 0].mean(), 0.0, ext[2] / 2 - posed[:, 2].mean()])
                moved = posed + shift
                inside = (np.abs(moved[:, 0]) < ext[0] / 2 - 0.005) & (
                    np.abs(moved[:, 2] - ext[2] / 2) < ext[2] / 2 - 0.005
                )
                shift[1] = (-ext[1] / 2 + 0.001) - moved[inside, 1].max()
                wrist_contact = wrist_rest + shift
                wrist = wrist_contact + (1.0 - approach)[:, None] * np.array([0.0, -0.2, 0.08])
                # Held rigidly by the object once it moves.
                lifted = t_idx >= lift_frame
                rel = obj_rot[lifted]
                wrist[lifted] = rel.apply(wrist_contact - c0) + obj_transl[lifted]
                rotvec = np.tile(r_hand.as_rotvec(), (n_frames, 1))
                if lifted.any():
                    rotvec[lifted] = (rel * r_hand).as_rotvec()
            else:
                coeffs = np.tile(0.3 * coeff0, (n_frames, 1))
                wrist = np.tile([-0.3, -0.3, 0.06], (n_frames, 1)).astype(float)
                rotvec = np.zeros((n_frames, 3))
            full = coeffs @ comps
            hands[side] = {
                "global_orient": rotvec,
                "full_pose": full,
                "transl": wrist - wrist_rest,
                "betas": betas,
            }

            # ---- to GRAB: per-subject template instead of betas, GRAB world
            tmpl_rel = f"tools/subject_meshes/{gender}/s{sbj}_{key}.ply"
            if (sbj, side) not in templates_done:
                raw = fake_mano_dict(side, mano_seed)
                template = raw["v_template"] + raw["shapedirs"] @ betas
                _write_ply(root / tmpl_rel, template, raw["f"].astype(np.int64))
                templates_done.add((sbj, side))
            params = {
                "global_orient": (GRAB_ROT * Rotation.from_rotvec(rotvec)).as_rotvec(),
                "hand_pose": coeffs,
                "transl": GRAB_ROT.apply(wrist) + GRAB_OFFSET - wrist_rest,
            }
            if with_fullpose:
                params["fullpose"] = full
            grab_hands[key] = {
                "params": {k: v.astype(np.float32) for k, v in params.items()},
                "vtemp": tmpl_rel,
            }

        # GRAB's object model computes v @ R(go) + t, i.e. R(go) is the transposed rotation.
        obj_grab_rot = GRAB_ROT * obj_rot
        body_rot = GRAB_ROT * BODY_TO_OURS
        table_transl = GRAB_ROT.apply(TABLE_CENTRE) + GRAB_OFFSET
        data = {
            "gender": gender,
            "sbj_id": f"s{sbj}",
            "obj_name": obj,
            "motion_intent": action,
            "framerate": np.float64(GRAB_FPS),
            "n_frames": np.int64(n_frames),
            "n_comps": np.int64(N_COMPS),
            "body": {
                "params": {
                    "transl": np.tile(
                        GRAB_ROT.apply([0.0, -0.45, 0.1]) + GRAB_OFFSET, (n_frames, 1)
                    ).astype(np.float32),
                    "global_orient": np.tile(body_rot.as_rotvec(), (n_frames, 1)).astype(
                        np.float32
                    ),
                    "body_pose": np.zeros((n_frames, 63), np.float32),
                    "jaw_pose": np.zeros((n_frames, 3), np.float32),
                    "leye_pose": np.zeros((n_frames, 3), np.float32),
                    "reye_pose": np.zeros((n_frames, 3), np.float32),
                    "left_hand_pose": np.zeros((n_frames, 24), np.float32),
                    "right_hand_pose": np.zeros((n_frames, 24), np.float32),
                    "fullpose": np.zeros((n_frames, 165), np.float32),
                    "expression": np.zeros((n_frames, 10), np.float32),
                },
                "vtemp": f"tools/subject_meshes/{gender}/s{sbj}.ply",
            },
            "lhand": grab_hands["lhand"],
            "rhand": grab_hands["rhand"],
            "object": {
                "params": {
                    "transl": (GRAB_ROT.apply(obj_transl) + GRAB_OFFSET).astype(np.float32),
                    "global_orient": (-obj_grab_rot.as_rotvec()).astype(np.float32),
                },
                "object_mesh": obj_rel,
            },
            "table": {
                "params": {
                    "transl": np.tile(table_transl, (n_frames, 1)).astype(np.float32),
                    "global_orient": np.tile(-GRAB_ROT.as_rotvec(), (n_frames, 1)).astype(
                        np.float32
                    ),
                },
                "table_mesh": "tools/object_meshes/contact_meshes/table.ply",
            },
            "contact": {
                "body": np.zeros((n_frames, NUM_BODY_VERTS), np.int32),
                "object": np.zeros((n_frames, len(box.vertices)), np.int32),
            },
        }
        path = seq_dir / f"s{sbj}" / f"{_grab_stem(obj, action, take)}.npz"
        save_grab_npz(path, data)
        diffh2o_action = "pick_all" if action == "lift" else action
        name = "_".join([f"s{sbj}", obj, diffh2o_action] + ([] if take is None else [str(take)]))
        out.sequences[name] = FakeSequence(
            name=name,
            path=path,
            object_name=obj,
            object_transl=obj_transl,
            object_orient=obj_rot.as_rotvec(),
            object_vertices=np.asarray(box.vertices),
            object_faces=np.asarray(box.faces),
            hands=hands,
            lift_frame=lift_frame,
            contact_frame=contact_frame,
        )
    return out
