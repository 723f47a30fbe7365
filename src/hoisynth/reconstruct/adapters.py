"""Track sequences from public capture formats: HOT3D clips and EgoDex HDF5 files.

Both give 3D hands (and HOT3D the objects) in their own world frame; the adapters return a
:class:`~hoisynth.reconstruct.tracks.TrackSequence` in hoisynth's frame (metres, z up, the table
top at z = 0, the person at negative y facing +y, the object's initial position at x = y = 0):

- **up**: ``"auto"`` takes the world axis (+-x, +-y, +-z) along which the head-mounted camera
  sits highest above the wrists (egocentric capture: the head is above the hands), or give it
  (``"y"``, ``"-z"``, ...);
- **forward**: the horizontal direction from the camera (its mean position) to the object;
- **table**: the object's lowest point at its initial pose (it rests on the table until grasped).

The adapters only read the files the users bring (both datasets have non-commercial licences;
hoisynth ships none of their data).

**HOT3D-Clips** (``clip-<id>.tar``, 30 fps; format as documented in facebookresearch/hot3d,
``hot3d/clips/README.md``): per frame ``<frame>.hands.json`` (per side ``mano_pose``:
``thetas``, 15 MANO PCA coefficients, and ``wrist_xform``, axis-angle + translation as smplx
expects them), ``<frame>.objects.json`` (per object a list of instances with
``object_bop_id`` and ``T_world_from_object`` as ``translation_xyz`` + ``quaternion_wxyz``),
``<frame>.cameras.json`` (per stream ``T_world_from_camera``) and ``__hand_shapes.json__``
(``mano``: 10 betas shared by both hands). The hand keypoints come from MANO (the user's MANO
files, ``--mano-dir`` / ``$HOISYNTH_MANO_DIR``) with MANO's mean pose added, as smplx does by
default. Every frame has the object's pose, so the reconstruction uses them (no carrying).

**EgoDex** (``<task>/<n>.hdf5``, 30 fps, ARKit world with y up): ``transforms/<joint>`` (N, 4, 4)
joint poses in the world, ``confidences/<joint>`` (N,) in [0, 1], ``transforms/camera``, and the
text in the attributes ``llm_description`` (``llm_description2`` when ``which_llm_description``
is 2). Joints per side (``left`` / ``right`` prefix): ``Hand`` (the wrist), ``ThumbKnuckle``,
``ThumbIntermediateBase``, ``ThumbIntermediateTip``, ``ThumbTip``, and for ``IndexFinger``,
``MiddleFinger``, ``RingFinger``, ``LittleFinger``: ``Metacarpal`` (dropped), ``Knuckle``,
``IntermediateBase``, ``IntermediateTip``, ``Tip``. EgoDex has no objects: give the mesh and the
object's initial pose in EgoDex's world; the reconstruction carries it with the hands.
Reading HDF5 needs ``h5py`` (``pip install hoisynth[egodex]``).
"""

from __future__ import annotations

import json
import os
import tarfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.spatial.transform import Rotation

from hoisynth.errors import HoisynthError
from hoisynth.reconstruct.tracks import SIDES, HandKeypoints, TrackSequence

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

__all__ = [
    "EGODEX_JOINTS",
    "AdapterError",
    "canonical_frame",
    "egodex_joint_names",
    "convert_to_tracks",
    "load_egodex",
    "load_hot3d_clip",
]

#: EgoDex joint names (without the side prefix) in hoisynth's 21-keypoint order.
EGODEX_JOINTS: tuple[str, ...] = (
    "Hand",
    "ThumbKnuckle", "ThumbIntermediateBase", "ThumbIntermediateTip", "ThumbTip",
    *[f"{f}Finger{j}" for f in ("Index", "Middle", "Ring", "Little")
      for j in ("Knuckle", "IntermediateBase", "IntermediateTip", "Tip")],
)  # fmt: skip
assert len(EGODEX_JOINTS) == 21

HOT3D_FPS = 30.0
EGODEX_FPS = 30.0


class AdapterError(HoisynthError):
    """A capture file cannot be read or lacks what the reconstruction needs."""


def egodex_joint_names(side: str) -> list[str]:
    """The 21 EgoDex joint names of one side, in hoisynth's order."""
    return [side + j for j in EGODEX_JOINTS]


_AXES = {"x": 0, "y": 1, "z": 2}


def _up_vector(up: str, head: np.ndarray, wrists: np.ndarray) -> np.ndarray:
    if up == "auto":
        lift = (np.nanmean(head, axis=0) - np.nanmean(wrists, axis=0)) if len(wrists) else None
        if lift is None or not np.isfinite(lift).all():
            raise AdapterError("cannot tell the up axis without camera and wrist positions; "
                               "pass up='y' (or the axis that points up)")  # fmt: skip
        axis = int(np.argmax(np.abs(lift)))
        vec = np.zeros(3)
        vec[axis] = np.sign(lift[axis])
        return vec
    sign = -1.0 if up.startswith("-") else 1.0
    name = up.lstrip("+-")
    if name not in _AXES:
        raise AdapterError(f"up={up!r} is not an axis; use auto, x, y, z, -x, -y or -z")
    vec = np.zeros(3)
    vec[_AXES[name]] = sign
    return vec


def canonical_frame(
    up: np.ndarray, head: np.ndarray, object_position: np.ndarray, object_lowest: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) mapping source-world points p to hoisynth's frame, R @ p + t (module docstring).

    Args:
        up: (3,) unit up vector in the source world.
        head: (3,) mean camera position; object_position: (3,) the object's initial position.
        object_lowest: (3,) the object's lowest vertex at its initial pose (source world).
    """
    z = up / np.linalg.norm(up)
    fwd = object_position - head
    fwd = fwd - z * (fwd @ z)
    if np.linalg.norm(fwd) < 1e-6:  # the camera straight above: any horizontal direction
        fwd = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    y = fwd / np.linalg.norm(fwd)
    x = np.cross(y, z)
    rot = np.stack([x, y, z])  # rows: the new axes in source coordinates
    t = -rot @ object_position
    t[2] = -(rot @ object_lowest)[2]
    return rot, t


def _mesh_lowest(vertices: np.ndarray, rot: np.ndarray, pos: np.ndarray, up: np.ndarray):
    world = np.asarray(vertices, np.float64) @ rot.T + pos
    return world[int(np.argmin(world @ up))]


def _transform_tracks(
    hands: dict[str, HandKeypoints], rot: np.ndarray, t: np.ndarray
) -> dict[str, HandKeypoints]:
    return {s: HandKeypoints(h.keypoints @ rot.T + t, h.confidence) for s, h in hands.items()}


def _pose_to_frame(rot: np.ndarray, t: np.ndarray, r_obj: np.ndarray, p_obj: np.ndarray):
    """Object poses (T, 3, 3), (T, 3) in the source world -> axis-angle, position in hoisynth's."""
    return Rotation.from_matrix(rot @ r_obj).as_rotvec(), p_obj @ rot.T + t


# ---------------------------------------------------------------------------- EgoDex
def load_egodex(
    path: str | os.PathLike[str],
    object_vertices: np.ndarray,
    object_faces: np.ndarray,
    object_initial_pose: np.ndarray,
    *,
    object_name: str = "object",
    up: str = "y",
    fps: float = EGODEX_FPS,
) -> TrackSequence:
    """An EgoDex recording as tracks (module docstring).

    Args:
        path: the ``.hdf5`` file.
        object_vertices, object_faces: the object's mesh in its own frame (metres).
        object_initial_pose: (4, 4) object-to-world pose at the first frame, in EgoDex's world.
        up: the world's up axis (ARKit: ``"y"``), or ``"auto"``.
        fps: frame rate (EgoDex: 30).
    """
    try:
        import h5py
    except ImportError:  # pragma: no cover - the extra is installed where the tests run
        raise AdapterError("reading EgoDex needs h5py; pip install 'hoisynth[egodex]'") from None
    p = Path(path)
    if not p.is_file():
        raise AdapterError(f"EgoDex {p}: no such file; give an EgoDex .hdf5 file")
    pose = np.asarray(object_initial_pose, np.float64)
    if pose.shape != (4, 4):
        raise AdapterError(f"object_initial_pose has shape {pose.shape}; give a 4x4 matrix")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise AdapterError(
            f"EgoDex {p}: not a readable HDF5 file ({exc}); check the file"
        ) from None
    with f:
        if "transforms" not in f:
            raise AdapterError(f"EgoDex {p}: no 'transforms' group; is this an EgoDex file?")
        tr = f["transforms"]
        conf_group = f["confidences"] if "confidences" in f else None
        hands: dict[str, HandKeypoints] = {}
        frames = None
        for side in SIDES:
            names = egodex_joint_names(side)
            if names[0] not in tr:
                continue
            kp, conf = [], []
            for name in names:
                if name not in tr:
                    raise AdapterError(f"EgoDex {p}: transforms/{name} is missing; the file lacks "
                                       f"joints of the {side} hand")  # fmt: skip
                m = np.asarray(tr[name], np.float64)
                if m.ndim != 3 or m.shape[1:] != (4, 4):
                    raise AdapterError(f"EgoDex {p}: transforms/{name} has shape {m.shape}, "
                                       "expected (N, 4, 4)")  # fmt: skip
                kp.append(m[:, :3, 3])
                c = np.ones(len(m))
                if conf_group is not None and name in conf_group:
                    c = np.clip(np.nan_to_num(np.asarray(conf_group[name], np.float64)), 0, 1)
                conf.append(c)
            kp_a, conf_a = np.stack(kp, 1), np.stack(conf, 1)
            if frames is not None and len(kp_a) != frames:
                raise AdapterError(f"EgoDex {p}: the hands have {frames} and {len(kp_a)} frames")
            frames = len(kp_a)
            bad = ~np.isfinite(kp_a).all(-1)
            conf_a[bad] = 0.0
            kp_a[bad] = np.nan
            hands[side] = HandKeypoints(kp_a, conf_a)
        if not hands:
            raise AdapterError(f"EgoDex {p}: neither transforms/leftHand nor rightHand; is this "
                               "an EgoDex file?")  # fmt: skip
        head = np.asarray(tr["camera"], np.float64)[:, :3, 3] if "camera" in tr else None
        text = _egodex_text(f.attrs)
    wrists = np.concatenate([h.keypoints[:, 0] for h in hands.values()])
    if head is None:
        if up == "auto":
            raise AdapterError(f"EgoDex {p}: no transforms/camera to find the up axis; pass up")
        head = np.nanmean(wrists, axis=0) + 0.4 * _up_vector(up, wrists, wrists)
    upv = _up_vector(up, head, wrists)
    r0, p0 = pose[:3, :3], pose[:3, 3]
    lowest = _mesh_lowest(object_vertices, r0, p0, upv)
    rot, t = canonical_frame(upv, np.nanmean(head, axis=0), p0, lowest)
    orient, transl = _pose_to_frame(rot, t, r0[None], p0[None])
    return TrackSequence(
        fps=float(fps), hands=_transform_tracks(hands, rot, t),
        object_initial_transl=transl[0], object_initial_orient=orient[0],
        object_vertices=np.asarray(object_vertices, np.float64),
        object_faces=np.asarray(object_faces, np.int64), object_name=object_name, text=text,
        name=f"egodex_{p.parent.name}_{p.stem}",
        metadata={"source": "egodex", "file": str(p), "world_to_hoisynth": _affine(rot, t)},
    )  # fmt: skip


def _egodex_text(attrs: Mapping[str, Any]) -> str:  # an h5py AttributeManager
    def get(key: str) -> str:
        v = attrs.get(key, "")
        return v.decode("utf-8") if isinstance(v, bytes) else str(v)

    which = get("which_llm_description")
    if which.strip() == "2" and get("llm_description2"):
        return get("llm_description2")
    return get("llm_description")


def _affine(rot: np.ndarray, t: np.ndarray) -> list[list[float]]:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, t
    return m.round(9).tolist()


# ---------------------------------------------------------------------------- HOT3D clips
def _quat_wxyz_matrix(q: list[float]) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _read_json(tar: tarfile.TarFile, name: str, where: Path) -> Any:
    try:
        member = tar.extractfile(name)
    except KeyError:
        return None
    if member is None:
        return None
    try:
        return json.load(member)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise AdapterError(
            f"HOT3D {where}: {name} is not valid JSON ({exc}); re-download the clip"
        ) from None


def load_hot3d_clip(
    path: str | os.PathLike[str],
    object_meshes: Mapping[int, tuple[np.ndarray, np.ndarray]] | Callable,
    *,
    object_id: int | None = None,
    mano_dir: str | os.PathLike[str] | None = None,
    hand: HandModel | None = None,  # MANO, use_pca=True, 15 comps, flat_hand_mean=False
    up: str = "auto",
    fps: float = HOT3D_FPS,
) -> TrackSequence:
    """A HOT3D clip as tracks with the object's pose in every frame (module docstring).

    Args:
        path: the ``clip-<id>.tar`` file.
        object_meshes: BOP object id -> (vertices (V, 3) metres, faces (F, 3)) in the object's
            frame (HOT3D's ``object_models``), or a function of the id giving that (or None).
        object_id: which object (BOP id); default: the one that moves most in the clip.
        mano_dir: the MANO files (else ``$HOISYNTH_MANO_DIR``); or pass ``hand``.
        up: the world's up axis, or ``"auto"`` (from the camera above the wrists).
    """
    p = Path(path)
    if not p.is_file():
        raise AdapterError(f"HOT3D {p}: no such file; give a clip-<id>.tar")
    try:
        tar = tarfile.open(p, mode="r")
    except (tarfile.TarError, OSError) as exc:
        raise AdapterError(f"HOT3D {p}: not a readable tar ({exc}); re-download the clip") from None
    with tar:
        names = tar.getnames()
        frames = sorted({n.split(".")[0] for n in names if n.endswith(".hands.json")})
        if not frames:
            raise AdapterError(f"HOT3D {p}: no <frame>.hands.json; test clips without hand "
                               "annotations cannot be reconstructed")  # fmt: skip
        shapes = _read_json(tar, "__hand_shapes.json__", p) or {}
        betas = np.asarray(shapes.get("mano", np.zeros(10)), np.float64).reshape(-1)
        hands_json = [_read_json(tar, f"{k}.hands.json", p) or {} for k in frames]
        objects_json = [_read_json(tar, f"{k}.objects.json", p) for k in frames]
        cameras_json = [_read_json(tar, f"{k}.cameras.json", p) or {} for k in frames]
    if any(o is None for o in objects_json):
        raise AdapterError(f"HOT3D {p}: frames without objects.json (a test clip?); the "
                           "reconstruction needs the object's poses")  # fmt: skip
    T = len(frames)
    # object poses per BOP id
    poses: dict[int, list[np.ndarray | None]] = {}
    for t, objs in enumerate(objects_json):
        for instances in objs.values():
            for inst in instances if isinstance(instances, list) else [instances]:
                bop = int(inst["object_bop_id"])
                m = np.eye(4)
                m[:3, :3] = _quat_wxyz_matrix(inst["T_world_from_object"]["quaternion_wxyz"])
                m[:3, 3] = np.asarray(inst["T_world_from_object"]["translation_xyz"], float)
                poses.setdefault(bop, [None] * T)[t] = m
    complete = {b: np.stack(v) for b, v in poses.items() if all(m is not None for m in v)}
    if not complete:
        raise AdapterError(f"HOT3D {p}: no object has a pose in every frame")
    if object_id is None:
        object_id = max(complete, key=lambda b: np.ptp(complete[b][:, :3, 3], axis=0).sum())
    if object_id not in complete:
        raise AdapterError(f"HOT3D {p}: object {object_id} has no pose in every frame; objects "
                           f"with poses: {sorted(complete)}")  # fmt: skip
    found = (object_meshes(object_id) if callable(object_meshes)
             else object_meshes.get(object_id))  # fmt: skip
    if found is None:
        raise AdapterError(f"HOT3D {p}: no mesh for object {object_id}; load "
                           f"object_models/obj_{object_id:06d}.glb")  # fmt: skip
    obj = complete[object_id]
    verts, faces = found
    # hands: MANO keypoints
    if hand is None:
        from hoisynth import hands as hand_models

        hand = hand_models.create("mano", mano_dir, use_pca=True, num_pca_comps=15,
                                  flat_hand_mean=False)  # fmt: skip
    import torch

    tracks: dict[str, HandKeypoints] = {}
    for side in SIDES:
        present = [side in h and "mano_pose" in h[side] for h in hands_json]
        if not any(present):
            continue
        thetas = np.zeros((T, 15))
        xform = np.zeros((T, 6))
        for t, h in enumerate(hands_json):
            if present[t]:
                thetas[t] = np.asarray(h[side]["mano_pose"]["thetas"], float)[:15]
                xform[t] = np.asarray(h[side]["mano_pose"]["wrist_xform"], float)[:6]
        with torch.no_grad():
            out = hand(torch.as_tensor(xform[:, :3]), torch.as_tensor(thetas),
                       torch.as_tensor(xform[:, 3:]),
                       betas=torch.as_tensor(np.tile(betas[: hand.num_betas], (T, 1))),
                       side=side, keypoints_only=True)  # fmt: skip
        kp = out.joints.double().numpy()
        conf = np.repeat(np.asarray(present, float)[:, None], 21, axis=1)
        kp[~np.asarray(present)] = np.nan
        tracks[side] = HandKeypoints(kp, conf)
    if not tracks:
        raise AdapterError(f"HOT3D {p}: no frame has a hand's mano_pose")
    head = [
        np.asarray(c["T_world_from_camera"]["translation_xyz"], float)
        for cams in cameras_json for c in cams.values() if "T_world_from_camera" in c
    ]  # fmt: skip
    wrists = np.concatenate([h.keypoints[:, 0] for h in tracks.values()])
    wrists = wrists[np.isfinite(wrists).all(1)]
    head_a = np.asarray(head) if head else np.empty((0, 3))
    upv = _up_vector(up, head_a, wrists)
    head_mean = head_a.mean(0) if len(head_a) else wrists.mean(0) + 0.4 * upv
    lowest = _mesh_lowest(verts, obj[0, :3, :3], obj[0, :3, 3], upv)
    rot, t = canonical_frame(upv, head_mean, obj[0, :3, 3], lowest)
    orient, transl = _pose_to_frame(rot, t, obj[:, :3, :3], obj[:, :3, 3])
    return TrackSequence(
        fps=float(fps), hands=_transform_tracks(tracks, rot, t),
        object_initial_transl=transl[0], object_initial_orient=orient[0],
        object_transl=transl, object_orient=orient,
        object_vertices=np.asarray(verts, np.float64), object_faces=np.asarray(faces, np.int64),
        object_name=f"hot3d_obj_{object_id:06d}", name=p.stem,
        metadata={"source": "hot3d", "file": str(p), "object_bop_id": int(object_id),
                  "world_to_hoisynth": _affine(rot, t)},
    )  # fmt: skip


def convert_to_tracks(
    source: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    object_mesh: str | os.PathLike[str] | None = None,
    object_pose: np.ndarray | None = None,
    object_id: int | None = None,
    mano_dir: str | os.PathLike[str] | None = None,
    up: str = "auto",
) -> list[Path]:
    """Write one hoisynth track file per HOT3D clip (``*.tar``) or EgoDex file (``*.hdf5``).

    Args:
        source: a file or a folder (searched recursively).
        out_dir: folder for ``<name>.npz`` (``hoisynth data reconstruct --tracks out_dir``).
        object_mesh: EgoDex: the object's mesh file; HOT3D: the folder of its object models
            (``obj_<id>.glb`` / ``.ply``).
        object_pose: EgoDex: (4, 4) object-to-world pose at the first frame (EgoDex world).
        object_id: HOT3D: the object (BOP id; default: the one that moves most).
        up: the source world's up axis or ``"auto"`` (EgoDex's own default is ``"y"``).
    """
    from hoisynth.geometry.mesh import ObjectMesh
    from hoisynth.reconstruct.tracks import save_tracks

    src = Path(source)
    files = [src] if src.is_file() else sorted(
        [*src.rglob("*.tar"), *src.rglob("*.hdf5")]) if src.is_dir() else []  # fmt: skip
    if not files:
        raise AdapterError(f"{src}: no HOT3D clip (.tar) or EgoDex file (.hdf5) found")
    out = Path(out_dir)
    seqs: list[TrackSequence] = []
    hot3d_hand = None
    for f in files:
        if f.suffix == ".hdf5":
            if object_mesh is None or object_pose is None:
                raise AdapterError("EgoDex files have no objects: pass --object MESH and "
                                   "--object-pose (its pose at the first frame)")  # fmt: skip
            mesh = ObjectMesh.load(object_mesh)
            seq = load_egodex(f, mesh.vertices, mesh.faces, object_pose,
                              object_name=Path(object_mesh).stem, up="y" if up == "auto" else up)  # fmt: skip
        elif f.suffix == ".tar":
            if object_mesh is None or not Path(object_mesh).is_dir():
                raise AdapterError("HOT3D clips need --object DIR, the folder of HOT3D's "
                                   "object_models (obj_<id>.glb)")  # fmt: skip
            models = Path(object_mesh)

            def mesh_of(bop: int, models: Path = models) -> tuple[np.ndarray, np.ndarray] | None:
                for ext in (".glb", ".ply", ".obj"):
                    if (models / f"obj_{bop:06d}{ext}").is_file():
                        m = ObjectMesh.load(models / f"obj_{bop:06d}{ext}")
                        # HOT3D's models are in millimetres when their extent is > 3 m
                        scale = 0.001 if np.ptp(m.vertices, axis=0).max() > 3.0 else 1.0
                        return m.vertices * scale, m.faces
                return None

            if hot3d_hand is None:
                from hoisynth import hands as hand_models

                hot3d_hand = hand_models.create("mano", mano_dir, use_pca=True,
                                                num_pca_comps=15, flat_hand_mean=False)  # fmt: skip
            seq = load_hot3d_clip(f, mesh_of, object_id=object_id, hand=hot3d_hand, up=up)
        else:
            raise AdapterError(f"{f}: not a .tar (HOT3D clip) or .hdf5 (EgoDex) file")
        seqs.append(seq)
    written = []  # every file read before any is written
    for seq in seqs:
        path = out / f"{seq.name}.npz"
        save_tracks(path, seq)
        written.append(path)
    return written
