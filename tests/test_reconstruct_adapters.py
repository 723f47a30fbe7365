"""Reconstruction adapters: EgoDex HDF5 and HOT3D clips, on small files the tests write.

The files follow the formats' public descriptions (EgoDex: transforms/<joint> (N, 4, 4),
confidences/<joint>, transforms/camera, llm_description attributes; HOT3D-Clips: a tar of
<frame>.hands.json / objects.json / cameras.json and __hand_shapes.json__). The scene is built in
hoisynth's frame (object at the origin on the table, camera behind and above at negative y),
moved into the dataset's world by a known rigid motion; the adapters must bring it back.
"""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from hoisynth import hands
from hoisynth.reconstruct.adapters import (
    AdapterError,
    egodex_joint_names,
    load_egodex,
    load_hot3d_clip,
)
from hoisynth.reconstruct.tracks import load_tracks, save_tracks
from mano_fixture import write_fake_mano_dir

torch.set_num_threads(1)

BOX = trimesh.creation.box(extents=(0.06, 0.06, 0.1))
BOX_V = np.asarray(BOX.vertices) + [0.0, 0.0, 0.05]  # base centre at the origin
BOX_F = np.asarray(BOX.faces)


def _world(up: str) -> tuple[np.ndarray, np.ndarray]:
    """A rigid motion hoisynth frame -> a dataset world (``up``: which world axis is up)."""
    yaw = Rotation.from_euler("z", 0.7).as_matrix()
    to_up = np.eye(3) if up == "z" else Rotation.from_euler("x", -90, degrees=True).as_matrix()
    rot = to_up @ yaw  # hoisynth z -> world y for ARKit-style worlds
    return rot, np.array([0.3, -1.1, 0.8])


def _scene(T: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Hand keypoints near the object, camera above/behind, in hoisynth's frame."""
    rng = np.random.default_rng(seed)
    hand = hands.create("openhand", flat_hand_mean=True)
    go = np.tile([0.0, 0.0, 0.0], (T, 1)) + rng.normal(0, 0.1, (T, 3))
    tr = np.stack([np.linspace(0.2, 0.05, T), np.full(T, -0.05), np.full(T, 0.08)], 1)
    with torch.no_grad():
        kp = hand(torch.as_tensor(go, dtype=torch.float32), torch.zeros(T, 45),
                  torch.as_tensor(tr, dtype=torch.float32), side="right",
                  keypoints_only=True).joints.double().numpy()  # fmt: skip
    camera = np.tile([0.0, -0.45, 0.5], (T, 1))
    return kp, camera


def _h5(
    path: Path,
    kp_world: np.ndarray,
    cam_world: np.ndarray,
    drop: str | None = None,
    text: str = "pick up the box",
) -> None:
    T = len(kp_world)
    with h5py.File(path, "w") as f:
        for i, name in enumerate(egodex_joint_names("right")):
            m = np.tile(np.eye(4), (T, 1, 1))
            m[:, :3, 3] = kp_world[:, i]
            f[f"transforms/{name}"] = m
            c = np.ones(T)
            if name == drop:
                c[3] = 0.0
            f[f"confidences/{name}"] = c
        for name in ("rightIndexFingerMetacarpal", "rightLittleFingerMetacarpal", "rightForearm"):
            f[f"transforms/{name}"] = np.tile(np.eye(4), (T, 1, 1))  # ignored joints
        cam = np.tile(np.eye(4), (T, 1, 1))
        cam[:, :3, 3] = cam_world
        f["transforms/camera"] = cam
        f["camera/intrinsic"] = np.eye(3)
        f.attrs["llm_description"] = text
        f.attrs["llm_description2"] = "put down the box"
        f.attrs["which_llm_description"] = 1


@pytest.mark.parametrize("up", ["y", "auto"])
def test_egodex_keypoints_come_back_in_hoisynth_frame(tmp_path: Path, up: str) -> None:
    kp, cam = _scene()
    rot, t = _world("y")
    path = tmp_path / "basic_pick_place" / "3.hdf5"
    path.parent.mkdir()
    _h5(path, kp @ rot.T + t, cam @ rot.T + t, drop="rightThumbTip")
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, t  # the object at hoisynth's origin, in the world
    seq = load_egodex(path, BOX_V, BOX_F, pose, up=up)
    got = seq.hands["right"]
    ok = got.confidence > 0
    np.testing.assert_allclose(got.keypoints[ok], kp[ok], atol=1e-9)
    assert got.confidence[3, 4] == 0 and (got.confidence > 0).sum() == got.confidence.size - 1
    np.testing.assert_allclose(seq.object_initial_transl, 0.0, atol=1e-9)
    np.testing.assert_allclose(Rotation.from_rotvec(seq.object_initial_orient).as_matrix(),
                               np.eye(3), atol=1e-9)  # fmt: skip
    assert seq.text == "pick up the box" and seq.fps == 30.0 and "left" not in seq.hands
    save_tracks(tmp_path / "t.npz", seq)  # a valid track file for hoisynth data reconstruct
    back = load_tracks(tmp_path / "t.npz")
    np.testing.assert_allclose(back.hands["right"].keypoints[ok], kp[ok], atol=1e-5)


def test_egodex_bad_files_are_refused_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "x.hdf5"
    with h5py.File(bad, "w") as f:
        f["something"] = np.zeros(3)
    with pytest.raises(AdapterError, match="no 'transforms' group") as e:
        load_egodex(bad, BOX_V, BOX_F, np.eye(4))
    assert "\n" not in str(e.value)
    (tmp_path / "y.hdf5").write_bytes(b"not hdf5")
    with pytest.raises(AdapterError, match="not a readable HDF5"):
        load_egodex(tmp_path / "y.hdf5", BOX_V, BOX_F, np.eye(4))
    kp, cam = _scene()
    part = tmp_path / "z.hdf5"
    _h5(part, kp, cam)
    with h5py.File(part, "a") as f:
        del f["transforms/rightRingFingerTip"]
    with pytest.raises(AdapterError, match="rightRingFingerTip is missing"):
        load_egodex(part, BOX_V, BOX_F, np.eye(4), up="z")


def _clip(
    path: Path,
    frames: int,
    rot: np.ndarray,
    t: np.ndarray,
    betas: np.ndarray,
    thetas: np.ndarray,
    xforms: np.ndarray,
    obj_world: np.ndarray,
) -> None:
    """Write a HOT3D-Clips-style tar: right hand MANO poses, one object, one camera stream."""

    def add(tar: tarfile.TarFile, name: str, obj: object) -> None:
        data = json.dumps(obj).encode()
        info = tarfile.TarInfo(name)
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))

    with tarfile.open(path, "w") as tar:
        add(tar, "__hand_shapes.json__", {"mano": betas.tolist(), "umetrack": {}})
        for k in range(frames):
            key = f"{k:06d}"
            add(tar, f"{key}.hands.json", {"right": {
                "mano_pose": {"thetas": thetas[k].tolist(), "wrist_xform": xforms[k].tolist()},
                "umetrack_pose": {"joint_angles": [0.0] * 20, "wrist_xform": np.eye(4).tolist()},
            }})  # fmt: skip
            q = Rotation.from_matrix(obj_world[k][:3, :3]).as_quat()  # x, y, z, w
            add(tar, f"{key}.objects.json", {"5": [{"object_bop_id": 5, "T_world_from_object": {
                "translation_xyz": obj_world[k][:3, 3].tolist(),
                "quaternion_wxyz": [q[3], q[0], q[1], q[2]]}}]})  # fmt: skip
            cam = np.array([0.0, -0.45, 0.5]) @ rot.T + t
            add(tar, f"{key}.cameras.json", {"214-1": {"calibration": {}, "T_world_from_camera": {
                "translation_xyz": cam.tolist(), "quaternion_wxyz": [1, 0, 0, 0]}}})  # fmt: skip
            add(tar, f"{key}.info.json", {})


def test_hot3d_clip_mano_keypoints_and_object_poses(tmp_path: Path) -> None:
    mano = hands.create("mano", write_fake_mano_dir(tmp_path / "mano", seed=3), use_pca=True,
                        num_pca_comps=15, flat_hand_mean=False, dtype=torch.float64)  # fmt: skip
    T = 6
    rng = np.random.default_rng(0)
    rot, t = _world("z")
    thetas = rng.normal(0, 0.5, (T, 15))
    betas = rng.normal(0, 0.5, 10)
    # object: rests at hoisynth's origin, then lifts 5 cm
    obj_h = np.tile(np.eye(4), (T, 1, 1))
    obj_h[:, 2, 3] = np.linspace(0, 0.05, T)
    obj_world = np.einsum("ij,tjk->tik", np.block([[rot, t[:, None]], [np.zeros((1, 3)), 1]]),
                          obj_h)  # fmt: skip
    # the wrist in the world: its hoisynth pose moved by the same rigid motion
    go_h = rng.normal(0, 0.2, (T, 3))
    tr_h = np.stack([np.full(T, 0.1), np.full(T, -0.05), np.linspace(0.05, 0.1, T)], 1)
    go_w = Rotation.from_matrix(rot @ Rotation.from_rotvec(go_h).as_matrix()).as_rotvec()
    with torch.no_grad():  # MANO rotates about its rest wrist joint j0: find the world transl
        j0 = mano.rest_joints("right", torch.as_tensor(betas[None]))[0, 0].double().numpy()
    tr_w = (tr_h + j0) @ rot.T + t - j0
    xforms = np.concatenate([go_w, tr_w], 1)
    path = tmp_path / "clip-001234.tar"
    _clip(path, T, rot, t, betas, thetas, xforms, obj_world)
    seq = load_hot3d_clip(path, {5: (BOX_V, BOX_F)}, hand=mano)
    with torch.no_grad():
        want = mano(torch.as_tensor(go_h), torch.as_tensor(thetas), torch.as_tensor(tr_h),
                    betas=torch.as_tensor(np.tile(betas, (T, 1))), side="right",
                    keypoints_only=True).joints.double().numpy()  # fmt: skip
    np.testing.assert_allclose(seq.hands["right"].keypoints, want, atol=1e-6)
    np.testing.assert_allclose(seq.object_transl[:, 2], np.linspace(0, 0.05, T), atol=1e-9)
    np.testing.assert_allclose(seq.object_transl[:, :2], 0.0, atol=1e-9)
    assert seq.has_object_poses and seq.metadata["object_bop_id"] == 5
    with pytest.raises(AdapterError, match="no mesh for object 5"):
        load_hot3d_clip(path, {}, hand=mano)
    with pytest.raises(AdapterError, match="object 9 has no pose"):
        load_hot3d_clip(path, {5: (BOX_V, BOX_F)}, object_id=9, hand=mano)


def test_cli_data_tracks_from_egodex(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from hoisynth.cli import app

    kp, cam = _scene()
    rot, t = _world("y")
    src = tmp_path / "egodex" / "pour"
    src.mkdir(parents=True)
    _h5(src / "0.hdf5", kp @ rot.T + t, cam @ rot.T + t)
    mesh = tmp_path / "box.obj"
    trimesh.Trimesh(BOX_V, BOX_F).export(mesh)
    pose = ",".join(f"{v:.12f}" for v in [*t, *Rotation.from_matrix(rot).as_rotvec()])
    out = tmp_path / "tracks"
    res = CliRunner().invoke(app, ["data", "tracks", str(tmp_path / "egodex"), "--out", str(out),
                                   "--object", str(mesh), "--object-pose", pose])  # fmt: skip
    assert res.exit_code == 0, res.output
    back = load_tracks(out / "egodex_pour_0.npz")
    np.testing.assert_allclose(back.hands["right"].keypoints, kp, atol=1e-5)
    assert back.text == "pick up the box" and back.object_vertices is not None
    bad = CliRunner().invoke(app, ["data", "tracks", str(tmp_path / "egodex"), "--out",
                                   str(tmp_path / "t2")])  # fmt: skip
    assert bad.exit_code != 0 and "--object-pose" in bad.output
    assert not (tmp_path / "t2").exists()
