"""HOISequence: file round trip, validation, atomic saves, slicing, resampling, posing."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation, Slerp

from hoisynth.data.sequence import SCHEMA_VERSION, HandTrack, HOISequence
from hoisynth.errors import HoisynthError, MeshError, SequenceFormatError
from hoisynth.geometry.rotations import axis_angle_to_matrix
from hoisynth.hands.base import HandModel, HandOutput
from hoisynth.hands.model_data import HandModelData

# ---------------------------------------------------------------- fixtures and helpers


def _rotvecs(rng: np.random.Generator, shape: tuple[int, ...], max_angle: float) -> np.ndarray:
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0, max_angle, size=shape + (1,))


def make_sequence(
    num_frames: int = 24, fps: float = 120.0, seed: int = 0, left_present: bool = True
) -> HOISequence:
    rng = np.random.default_rng(seed)
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.04))

    def track(present: bool) -> HandTrack:
        return HandTrack(
            global_orient=_rotvecs(rng, (num_frames,), 2.5),
            hand_pose=_rotvecs(rng, (num_frames, 15), 1.0).reshape(num_frames, 45),
            transl=rng.normal(scale=0.2, size=(num_frames, 3)),
            betas=rng.normal(size=10),
            scale=1.1,
            present=present,
        )

    return HOISequence(
        fps=fps,
        object_name="box",
        object_transl=rng.normal(scale=0.3, size=(num_frames, 3)),
        object_orient=_rotvecs(rng, (num_frames,), 2.5),
        hands={"right": track(True), "left": track(left_present)},
        hand_model="openhand",
        object_vertices=box.vertices,
        object_faces=box.faces,
        texts={"simple": ["pick up the box"], "detailed": ["lift it", "raise it"], "grasp": []},
        labels={
            "action": "pick",
            "active_hands": "both" if left_present else "right",
            "object_family": "box",
            "grasp_frame": num_frames // 2,
            "extra_note": [1, 2],
        },
        metadata={"source": "unit test", "subject": 3, "nested": {"a": [1.5, None]}},
    )


@pytest.fixture
def seq() -> HOISequence:
    return make_sequence()


def assert_same(a: HOISequence, b: HOISequence) -> None:
    """Exact equality of every field, dtypes included."""
    assert a.fps == b.fps and type(a.fps) is type(b.fps)
    for key in ("object_name", "object_path", "hand_model", "texts", "labels", "metadata"):
        assert getattr(a, key) == getattr(b, key), key
    for key in ("object_transl", "object_orient", "object_vertices", "object_faces"):
        x, y = getattr(a, key), getattr(b, key)
        if x is None or y is None:
            assert x is None and y is None, key
            continue
        assert x.dtype == y.dtype, key
        np.testing.assert_array_equal(x, y, err_msg=key)
    assert a.hands.keys() == b.hands.keys()
    for side in a.hands:
        ta, tb = a.hands[side], b.hands[side]
        for key in ("global_orient", "hand_pose", "transl", "betas"):
            assert getattr(ta, key).dtype == getattr(tb, key).dtype == np.float32
            np.testing.assert_array_equal(getattr(ta, key), getattr(tb, key), err_msg=key)
        assert ta.scale == tb.scale and ta.present == tb.present


# ---------------------------------------------------------------- construction and round trip


def test_fields_are_coerced_and_basic_properties(seq: HOISequence) -> None:
    assert seq.object_transl.dtype == np.float32
    assert seq.object_faces.dtype == np.int64
    assert seq.hands["right"].hand_pose.shape == (24, 45)
    assert seq.num_frames == 24
    assert seq.duration == pytest.approx(24 / 120.0)
    assert seq.present_sides == ["right", "left"]
    seq.validate()
    # Torch tensors and numpy integer scalars are accepted.
    s2 = HOISequence(
        fps=np.int64(30),
        object_name="x",
        object_transl=torch.zeros(3, 3, requires_grad=True),
        object_orient=torch.zeros(3, 3, dtype=torch.float64),
        hands={"right": HandTrack.absent(3)},
        object_path="mesh.obj",
        labels={"grasp_frame": np.int32(1)},
    )
    s2.validate()
    assert s2.fps == 30.0 and isinstance(s2.fps, float)
    assert s2.labels["grasp_frame"] == 1 and type(s2.labels["grasp_frame"]) is int
    assert s2.texts == {"simple": [], "detailed": [], "grasp": []}
    assert s2.hands["right"].present is False and s2.present_sides == []


def test_save_load_round_trip_exact(seq: HOISequence, tmp_path: Path) -> None:
    path = tmp_path / "seq.npz"
    seq.save(path)
    loaded = HOISequence.load(path)
    assert_same(seq, loaded)
    # The file is plain arrays: readable without pickles, with the documented keys.
    with np.load(path, allow_pickle=False) as data:
        assert int(data["schema_version"]) == SCHEMA_VERSION == 1
        assert data["texts"].dtype.kind == "U" and data["texts"].ndim == 0
        assert json.loads(str(data["labels"]))["grasp_frame"] == 12
        assert "object_path" not in data.files
        assert data["hand_left_hand_pose"].shape == (24, 45)


def test_round_trip_variants(tmp_path: Path) -> None:
    # Absent hand, empty betas, path instead of embedded mesh, single hand, float64 input.
    s = make_sequence(num_frames=5, left_present=False)
    s.hands["right"].betas = np.zeros(0, np.float32)
    s.object_vertices = None
    s.object_faces = None
    s.object_path = "meshes/box.obj"
    s.hand_model = "mano"
    s.texts = {"simple": [], "detailed": [], "grasp": ["whole-hand grasp"]}
    s.save(tmp_path / "a.npz")
    assert_same(s, HOISequence.load(tmp_path / "a.npz"))
    del s.hands["left"]
    s.save(tmp_path / "b.npz")
    loaded = HOISequence.load(tmp_path / "b.npz")
    assert list(loaded.hands) == ["right"]
    assert_same(s, loaded)


# ---------------------------------------------------------------- validation


def _mutations() -> list[tuple[str, Callable[[HOISequence], None], str]]:
    def setattr_(name: str, value: object) -> Callable[[HOISequence], None]:
        return lambda s: setattr(s, name, value)

    def hand(field: str, fn: Callable[[np.ndarray], object], side: str = "right"):
        return lambda s: setattr(s.hands[side], field, fn(getattr(s.hands[side], field)))

    def nan_at(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a.flat[3] = np.nan
        return a

    def inf_at(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a.flat[7] = np.inf
        return a

    def labels(**kw: object) -> Callable[[HOISequence], None]:
        return lambda s: s.labels.update(kw)

    return [
        ("negative fps", setattr_("fps", -30.0), "fps"),
        ("zero fps", setattr_("fps", 0.0), "fps"),
        ("nan fps", setattr_("fps", float("nan")), "fps"),
        ("str fps", setattr_("fps", "30"), "fps"),
        ("object_transl shape", lambda s: setattr(s, "object_transl", s.object_transl[:, :2]),
         "object_transl"),
        ("object_orient frames", lambda s: setattr(s, "object_orient", s.object_orient[:-1]),
         "object_orient"),
        ("zero frames", lambda s: setattr(s, "object_transl", np.zeros((0, 3), np.float32)),
         "object_transl"),
        ("nan transl", lambda s: setattr(s, "object_transl", nan_at(s.object_transl)),
         "object_transl"),
        ("object_transl not array", setattr_("object_transl", [[0.0, 0.0, 0.0]]), "object_transl"),
        ("hand_pose width", hand("hand_pose", lambda a: a[:, :40]), "hand_pose"),
        ("hand frames", hand("global_orient", lambda a: a[:-2], "left"), "global_orient"),
        ("hand transl frames", hand("transl", lambda a: a[1:]), "transl"),
        ("inf hand_pose", hand("hand_pose", inf_at), "hand_pose"),
        ("nan global_orient", hand("global_orient", nan_at, "left"), "global_orient"),
        ("betas 2-D", hand("betas", lambda a: a[None]), "betas"),
        ("scale zero", hand("scale", lambda a: 0.0), "scale"),
        ("scale nan", hand("scale", lambda a: float("nan")), "scale"),
        ("present not bool", hand("present", lambda a: "yes"), "present"),
        ("nan vertices", lambda s: setattr(s, "object_vertices", nan_at(s.object_vertices)),
         "object_vertices"),
        ("faces out of range", lambda s: s.object_faces.__setitem__((0, 0), 99), "object_faces"),
        ("faces negative", lambda s: s.object_faces.__setitem__((0, 0), -1), "object_faces"),
        ("faces float", lambda s: setattr(s, "object_faces", s.object_faces.astype(float)),
         "object_faces"),
        ("faces shape", lambda s: setattr(s, "object_faces", s.object_faces[:, :2]),
         "object_faces"),
        ("vertices without faces", setattr_("object_faces", None), "object_faces"),
        ("no mesh no path", lambda s: (setattr(s, "object_faces", None),
                                       setattr(s, "object_vertices", None)), "object_path"),
        ("unknown side", lambda s: s.hands.update(middle=s.hands["right"]), "side"),
        ("empty hands", setattr_("hands", {}), "hands"),
        ("hand not HandTrack", lambda s: s.hands.update(left={"x": 1}), "hands['left']"),
        ("bad hand_model", setattr_("hand_model", "smplx"), "hand_model"),
        ("unknown text level", lambda s: s.texts.update(fancy=["x"]), "texts"),
        ("text not str", lambda s: s.texts.update(simple=["ok", 3]), "texts['simple']"),
        ("text not list", lambda s: s.texts.update(simple="pick"), "texts['simple']"),
        ("active_hands value", labels(active_hands="three"), "active_hands"),
        ("active hand absent", lambda s: (setattr(s.hands["left"], "present", False)),
         "active_hands"),
        ("grasp_frame range", labels(grasp_frame=24), "grasp_frame"),
        ("grasp_frame negative", labels(grasp_frame=-1), "grasp_frame"),
        ("grasp_frame float", labels(grasp_frame=3.0), "grasp_frame"),
        ("action not str", labels(action=5), "action"),
        ("labels not json", labels(extra={1, 2}), "labels"),
        ("metadata not json", lambda s: s.metadata.update(x=np.zeros(2)), "metadata"),
        ("metadata nan", lambda s: s.metadata.update(x=float("nan")), "metadata"),
        ("object_name type", setattr_("object_name", 3), "object_name"),
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("mutate", "key"),
    [(m, k) for _, m, k in _mutations()],
    ids=[name for name, _, _ in _mutations()],
)
def test_validate_errors(
    mutate: Callable[[HOISequence], None], key: str, seq: HOISequence, tmp_path: Path
) -> None:
    mutate(seq)
    with pytest.raises(SequenceFormatError) as info:
        seq.validate()
    message = str(info.value)
    assert key in message and "\n" not in message
    assert isinstance(info.value, HoisynthError)
    # save() validates first and leaves no file behind.
    with pytest.raises(SequenceFormatError):
        seq.save(tmp_path / "bad.npz")
    assert list(tmp_path.iterdir()) == []


def _resave(src: Path, dst: Path, drop: str | None = None, **changes: np.ndarray) -> None:
    with np.load(src, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k != drop}
    arrays.update(changes)
    np.savez(dst, **arrays)


@pytest.mark.parametrize(
    "key",
    ["object_transl", "fps", "texts", "hand_model", "hand_right_hand_pose", "hand_left_present"],
)
def test_load_missing_key(key: str, seq: HOISequence, tmp_path: Path) -> None:
    seq.save(tmp_path / "ok.npz")
    _resave(tmp_path / "ok.npz", tmp_path / "bad.npz", drop=key)
    with pytest.raises(SequenceFormatError, match=f"{key}: missing key"):
        HOISequence.load(tmp_path / "bad.npz")


def test_load_file_level_errors(seq: HOISequence, tmp_path: Path) -> None:
    seq.save(tmp_path / "ok.npz")

    _resave(tmp_path / "ok.npz", tmp_path / "v2.npz", schema_version=np.array(2))
    with pytest.raises(SequenceFormatError, match="re-export it with this version"):
        HOISequence.load(tmp_path / "v2.npz")

    _resave(tmp_path / "ok.npz", tmp_path / "nov.npz", drop="schema_version")
    with pytest.raises(SequenceFormatError, match="schema_version"):
        HOISequence.load(tmp_path / "nov.npz")

    (tmp_path / "text.npz").write_text("hello, not a zip")
    with pytest.raises(SequenceFormatError, match="not an .npz file"):
        HOISequence.load(tmp_path / "text.npz")

    np.save(tmp_path / "arr.npy", np.zeros(3))
    with pytest.raises(SequenceFormatError, match="not an .npz file"):
        HOISequence.load(tmp_path / "arr.npy")

    with pytest.raises(SequenceFormatError, match="does not exist"):
        HOISequence.load(tmp_path / "missing.npz")

    # A pickled object array is refused, never unpickled.
    _resave(tmp_path / "ok.npz", tmp_path / "pickle.npz", metadata=np.array({"a": 1}, dtype=object))
    with pytest.raises(SequenceFormatError, match="pickled"):
        HOISequence.load(tmp_path / "pickle.npz")

    _resave(tmp_path / "ok.npz", tmp_path / "json.npz", labels=np.array("{not json"))
    with pytest.raises(SequenceFormatError, match="labels: is not valid JSON"):
        HOISequence.load(tmp_path / "json.npz")

    _resave(tmp_path / "ok.npz", tmp_path / "fps.npz", fps=np.array(-1.0))
    with pytest.raises(SequenceFormatError, match="fps"):
        HOISequence.load(tmp_path / "fps.npz")

    bad_pose = np.zeros((24, 44), np.float32)
    _resave(tmp_path / "ok.npz", tmp_path / "shape.npz", hand_left_hand_pose=bad_pose)
    with pytest.raises(SequenceFormatError, match=r"hands\['left'\].hand_pose: has shape"):
        HOISequence.load(tmp_path / "shape.npz")

    with pytest.raises(SequenceFormatError, match=r"\.npz"):
        seq.save(tmp_path / "seq.bin")


# ---------------------------------------------------------------- atomicity


def test_failing_save_leaves_no_file(
    seq: HOISequence, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken_savez(handle, **arrays):  # type: ignore[no-untyped-def]
        handle.write(b"PK partial bytes")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        seq.save(tmp_path / "new.npz")
    assert list(tmp_path.iterdir()) == []

    # An existing file survives a failed overwrite untouched.
    monkeypatch.undo()
    seq.save(tmp_path / "old.npz")
    before = (tmp_path / "old.npz").read_bytes()
    monkeypatch.setattr(np, "savez_compressed", broken_savez)
    with pytest.raises(OSError):
        make_sequence(seed=5).save(tmp_path / "old.npz")
    assert (tmp_path / "old.npz").read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["old.npz"]


# ---------------------------------------------------------------- slicing


def test_slice(seq: HOISequence) -> None:
    part = seq.slice(5, 15)
    assert part.num_frames == 10 and part.fps == seq.fps
    np.testing.assert_array_equal(part.object_transl, seq.object_transl[5:15])
    np.testing.assert_array_equal(part.hands["left"].hand_pose, seq.hands["left"].hand_pose[5:15])
    np.testing.assert_array_equal(part.hands["right"].betas, seq.hands["right"].betas)
    assert part.labels["grasp_frame"] == 12 - 5
    assert seq.labels["grasp_frame"] == 12  # the original is untouched
    part.validate()
    # Copies, not views.
    part.object_transl[0] = 100.0
    part.texts["simple"].append("changed")
    assert seq.object_transl[5, 0] != 100.0 and seq.texts["simple"] == ["pick up the box"]

    tail = seq.slice(-4)
    np.testing.assert_array_equal(tail.object_orient, seq.object_orient[-4:])
    assert "grasp_frame" not in tail.labels  # grasp frame 12 is outside [20, 24)
    tail.validate()
    assert seq.slice(0, 100).num_frames == 24
    for start, stop in [(10, 10), (30, 40), (5, 2)]:
        with pytest.raises(SequenceFormatError, match="selects no frames"):
            seq.slice(start, stop)


# ---------------------------------------------------------------- resampling


@pytest.mark.parametrize(("target", "stride"), [(30.0, 4), (20.0, 6), (120.0, 1)])
def test_downsample_by_stride(seq: HOISequence, target: float, stride: int) -> None:
    out = seq.downsample(target)
    assert out.fps == target
    np.testing.assert_array_equal(out.object_transl, seq.object_transl[::stride])
    np.testing.assert_array_equal(out.object_orient, seq.object_orient[::stride])
    for side in ("right", "left"):
        for key in ("global_orient", "hand_pose", "transl"):
            np.testing.assert_array_equal(
                getattr(out.hands[side], key), getattr(seq.hands[side], key)[::stride]
            )
    assert out.num_frames == len(range(0, 24, stride))
    assert out.labels["grasp_frame"] == round(12 / stride)
    out.validate()


def test_downsample_interpolates_and_slerps() -> None:
    src_fps, target = 100.0, 30.0
    seq = make_sequence(num_frames=31, fps=src_fps, seed=3)
    out = seq.downsample(target)
    # 31 frames span 0.3 s; new frames at k/30 s for k = 0..9.
    assert out.num_frames == 10 and out.fps == target
    t_src = np.arange(31) / src_fps
    t_new = np.arange(10) / target

    def check_rot(got: np.ndarray, src: np.ndarray) -> None:
        src = src.astype(np.float64).reshape(31, -1, 3)
        got = got.reshape(10, -1, 3)
        for j in range(src.shape[1]):
            ref = Slerp(t_src, Rotation.from_rotvec(src[:, j]))(np.clip(t_new, 0, t_src[-1]))
            err = (Rotation.from_rotvec(got[:, j].astype(np.float64)).inv() * ref).magnitude()
            assert err.max() < 2e-6, j
            # Same axis-angle too (angles < pi): the stored representation is canonical.
            np.testing.assert_allclose(got[:, j], ref.as_rotvec(), atol=5e-6)

    check_rot(out.object_orient, seq.object_orient)
    np.testing.assert_allclose(
        out.object_transl,
        np.stack([np.interp(t_new, t_src, seq.object_transl[:, i]) for i in range(3)], -1),
        atol=1e-6,
    )
    for side in ("right", "left"):
        check_rot(out.hands[side].global_orient, seq.hands[side].global_orient)
        check_rot(out.hands[side].hand_pose, seq.hands[side].hand_pose)
        ref_t = np.stack(
            [np.interp(t_new, t_src, seq.hands[side].transl[:, i]) for i in range(3)], -1
        )
        np.testing.assert_allclose(out.hands[side].transl, ref_t, atol=1e-6)
        np.testing.assert_array_equal(out.hands[side].betas, seq.hands[side].betas)
    # Frame 0 is exact; grasp frame 15 (0.15 s) maps to the nearest new frame, round(4.5) = 4.
    np.testing.assert_allclose(out.object_transl[0], seq.object_transl[0])
    assert out.labels["grasp_frame"] == round(15 * target / src_fps)
    assert out.texts == seq.texts and out.metadata == seq.metadata
    out.validate()


@pytest.mark.parametrize("target", [0.0, -5.0, 240.0, float("nan")])
def test_downsample_rejects_bad_targets(seq: HOISequence, target: float) -> None:
    with pytest.raises(SequenceFormatError, match="target_fps"):
        seq.downsample(target)


# ---------------------------------------------------------------- geometry


def test_object_vertices_world(seq: HOISequence) -> None:
    world = seq.object_vertices_world()
    assert world.shape == (24, 8, 3) and world.dtype == np.float32
    for t in (0, 7, 23):
        ref = Rotation.from_rotvec(seq.object_orient[t].astype(np.float64)).apply(
            seq.object_vertices.astype(np.float64)
        ) + seq.object_transl[t].astype(np.float64)
        np.testing.assert_allclose(world[t], ref, atol=1e-6)


def test_object_mesh_from_embedded_and_path(seq: HOISequence, tmp_path: Path) -> None:
    mesh = seq.object_mesh_trimesh()
    assert isinstance(mesh, trimesh.Trimesh)
    np.testing.assert_array_equal(mesh.faces, seq.object_faces)
    assert mesh.volume == pytest.approx(0.1 * 0.06 * 0.04)

    (tmp_path / "meshes").mkdir()
    trimesh.Trimesh(seq.object_vertices, seq.object_faces).export(tmp_path / "meshes" / "box.ply")
    seq.object_vertices, seq.object_faces = None, None
    seq.object_path = "meshes/box.ply"
    seq.save(tmp_path / "seq.npz")
    loaded = HOISequence.load(tmp_path / "seq.npz")
    # The relative path resolves against the file's folder, not the working directory.
    from_path = loaded.object_mesh_trimesh()
    assert from_path.volume == pytest.approx(0.1 * 0.06 * 0.04)
    world = loaded.object_vertices_world()
    assert world.shape[:2] == (24, len(from_path.vertices))
    loaded.embed_object_mesh()
    assert loaded.object_vertices.shape == (8, 3) and loaded.object_faces.dtype == np.int64
    loaded.validate()

    seq.object_path = str(tmp_path / "nowhere.obj")
    with pytest.raises(MeshError, match="does not exist"):
        seq.object_mesh_trimesh()


# ---------------------------------------------------------------- hand outputs


class FakeHand(HandModel):
    """Puts 16 'vertices' at rest joints offset by the pose, then scales, rotates, translates.

    Independent of the real models: only the batching and argument plumbing is under test.
    """

    def __init__(
        self,
        name: str = "openhand",
        use_pca: bool = False,
        flat_hand_mean: bool = True,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        self.name = name
        self.use_pca = use_pca
        self.flat_hand_mean = flat_hand_mean
        rest = torch.arange(48, dtype=dtype).reshape(16, 3) * 0.01
        self.register_buffer("rest", rest)
        self.register_buffer("mean", torch.linspace(-0.3, 0.5, 45, dtype=dtype))
        self.calls: list[dict[str, object]] = []

    num_pca_comps = 24

    @property
    def dtype(self) -> torch.dtype:
        return self.rest.dtype

    @property
    def device(self) -> torch.device:
        return self.rest.device

    @property
    def num_betas(self) -> int:
        return 10

    def _unused(self, *args: object, **kwargs: object) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError("not used by hand_outputs")

    def model_data(self, side: str) -> HandModelData:  # pragma: no cover - unused by the test
        raise NotImplementedError("the fake hand has no model data")

    faces = rest_joints = decode_hand_pose = pose_from_pca = pca_from_pose = _unused
    has_joint_limits = clamp_to_limits = _unused

    def encode_hand_pose(self, full_pose: torch.Tensor, side: str = "right") -> torch.Tensor:
        return full_pose - (0.0 if self.flat_hand_mean else self.mean)

    def forward(
        self,
        global_orient: torch.Tensor,
        hand_pose: torch.Tensor,
        transl: torch.Tensor | None = None,
        betas: torch.Tensor | None = None,
        scale: torch.Tensor | float | None = None,
        side: str = "right",
        keypoints_only: bool = False,
    ) -> HandOutput:
        b = global_orient.shape[0]
        self.calls.append(
            {"batch": b, "side": side, "dtype": hand_pose.dtype, "betas": betas, "scale": scale,
             "keypoints_only": keypoints_only}
        )  # fmt: skip
        full = hand_pose if self.flat_hand_mean else hand_pose + self.mean
        local = self.rest.expand(b, 16, 3).clone()
        local[:, 1:] += 0.01 * full.reshape(b, 15, 3)
        if betas is not None:
            local[..., 0] += 0.001 * betas.sum()
        if side == "left":
            local[..., 0] = -local[..., 0]
        local = local * scale
        verts = local @ axis_angle_to_matrix(global_orient).transpose(1, 2) + transl[:, None]
        return HandOutput(
            vertices=verts,
            faces=torch.zeros(0, 3, dtype=torch.int64),
            joints=verts[:, [0] * 21],
            skeleton_joints=verts,
            full_pose=full,
            side=side,
        )


def _expected_fake(track: HandTrack, side: str, frames: np.ndarray) -> np.ndarray:
    rest = np.arange(48, dtype=np.float64).reshape(16, 3) * 0.01
    out = []
    for t in frames:
        local = rest.copy()
        local[1:] += 0.01 * track.hand_pose[t].astype(np.float64).reshape(15, 3)
        local[:, 0] += 0.001 * track.betas.astype(np.float64).sum()
        if side == "left":
            local[:, 0] *= -1
        local *= track.scale
        rotated = Rotation.from_rotvec(track.global_orient[t].astype(np.float64)).apply(local)
        out.append(rotated + track.transl[t])
    return np.stack(out)


def test_hand_outputs_one_batched_call_per_present_hand(seq: HOISequence) -> None:
    model = FakeHand()
    outs = seq.hand_outputs(model)
    assert set(outs) == {"right", "left"}
    assert [(c["batch"], c["side"]) for c in model.calls] == [(24, "right"), (24, "left")]
    assert all(c["scale"] == pytest.approx(1.1) for c in model.calls)
    for side in ("right", "left"):
        ref = _expected_fake(seq.hands[side], side, np.arange(24))
        np.testing.assert_allclose(outs[side].vertices.numpy(), ref, atol=2e-6)
        np.testing.assert_array_equal(outs[side].full_pose.numpy(), seq.hands[side].hand_pose)

    # Frame subsets, an absent hand, and the model's dtype are respected.
    seq.hands["left"].present = False
    seq.labels["active_hands"] = "right"
    model64 = FakeHand(dtype=torch.float64)
    frames = [3, 0, 17]
    outs = seq.hand_outputs(model64, frames=frames)
    assert list(outs) == ["right"] and len(model64.calls) == 1
    assert model64.calls[0]["dtype"] == torch.float64
    ref = _expected_fake(seq.hands["right"], "right", np.array(frames))
    np.testing.assert_allclose(outs["right"].vertices.numpy(), ref, atol=1e-6)
    assert seq.hand_outputs(FakeHand(), frames=slice(2, 6))["right"].vertices.shape[0] == 4

    # Empty betas are passed as None (the model's mean shape).
    seq.hands["right"].betas = np.zeros(0, np.float32)
    model = FakeHand()
    seq.hand_outputs(model, keypoints_only=True)
    assert model.calls[0]["betas"] is None and model.calls[0]["keypoints_only"] is True


def test_hand_outputs_rejects_incompatible_models(seq: HOISequence) -> None:
    with pytest.raises(HoisynthError, match="use_pca=False"):
        seq.hand_outputs(FakeHand(use_pca=True))
    with pytest.raises(HoisynthError, match="'openhand' hand model but got 'mano'"):
        seq.hand_outputs(FakeHand(name="mano"))
    assert set(seq.hand_outputs(FakeHand(name="mano"), check_model=False)) == {"right", "left"}


def test_hand_outputs_removes_model_mean_pose(seq: HOISequence) -> None:
    # A model that adds its mean pose gets (stored pose - mean), so the applied pose is the stored.
    model = FakeHand(flat_hand_mean=False)
    outs = seq.hand_outputs(model)
    for side in ("right", "left"):
        ref = _expected_fake(seq.hands[side], side, np.arange(24))
        np.testing.assert_allclose(outs[side].vertices.numpy(), ref, atol=2e-6)
        np.testing.assert_allclose(
            outs[side].full_pose.numpy(), seq.hands[side].hand_pose, atol=1e-6
        )


def test_take_is_deep_copy(seq: HOISequence) -> None:
    other = seq.take(np.array([0, 2, 4]))
    other.metadata["nested"]["a"].append(9)
    assert seq.metadata["nested"]["a"] == [1.5, None]
    assert copy.deepcopy(seq.labels) == seq.labels
