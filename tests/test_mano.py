"""The chumpy-free MANO loader, wrist closing and MANOModel, on fake MANO-format pickles."""

from __future__ import annotations

import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from hoisynth.errors import HoisynthError, MissingAssetError
from hoisynth.hands.mano import (
    MANO_DIR_ENV,
    AssetFormatError,
    MANOModel,
    boundary_loops,
    close_boundary_loops,
    load_mano_side,
    mano_data_from_dict,
    read_mano_pickle,
)
from hoisynth.hands.mirror import mirror_pose
from hoisynth.hands.model_data import MANO_PARENTS, MANO_TIP_VERTEX_IDS, HandModelData
from mano_fixture import fake_mano_dict, write_fake_mano_dir, write_fake_mano_pickle

F64 = torch.float64


@pytest.fixture(scope="module")
def mano_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_fake_mano_dir(tmp_path_factory.mktemp("mano"), seed=7)


@pytest.fixture(scope="module")
def mano(mano_dir: Path) -> MANOModel:
    return MANOModel.from_dir(mano_dir, dtype=F64)


# --------------------------------------------------------------------------------- reading
@pytest.mark.parametrize(
    "opts",
    [
        {"protocol": 2},
        {"protocol": 0},
        {"protocol": 5, "legacy_names": False},
        {"protocol": 2, "chumpy": False},
    ],
)
def test_reader_returns_plain_arrays(tmp_path: Path, opts: dict) -> None:
    path = write_fake_mano_pickle(tmp_path / "MANO_RIGHT.pkl", "right", seed=1, **opts)
    assert "chumpy" not in sys.modules and "chumpy.ch" not in sys.modules
    raw = read_mano_pickle(path)
    ref = fake_mano_dict("right", seed=1)
    assert set(raw) == set(ref)
    for key, want in ref.items():
        got = raw[key]
        if key == "J_regressor":
            np.testing.assert_array_equal(got, want.toarray())
        elif isinstance(want, np.ndarray):
            assert isinstance(got, np.ndarray) and got.dtype == want.dtype, key
            np.testing.assert_array_equal(got, want)
        else:
            assert got == want
    assert raw["shapedirs"].shape == (778, 3, 10) and raw["f"].shape == (1538, 3)


def test_fixture_mimics_python2_module_names(tmp_path: Path) -> None:
    blob = (write_fake_mano_pickle(tmp_path / "m.pkl", "left", seed=0)).read_bytes()
    for name in (b"chumpy.ch\nCh\n", b"scipy.sparse.csc\ncsc_matrix\n", b"numpy.core.multiarray\n"):
        assert name in blob


def test_loaded_side_is_watertight_and_consistent(mano_dir: Path) -> None:
    raw = fake_mano_dict("right", seed=7)
    data = load_mano_side(mano_dir / "MANO_RIGHT.pkl", "right")
    assert data.num_vertices == 779 and data.faces.shape == (1554, 3)
    assert tuple(data.parents) == MANO_PARENTS and tuple(data.tip_vertex_ids) == MANO_TIP_VERTEX_IDS
    np.testing.assert_array_equal(data.v_template[:778], raw["v_template"])
    np.testing.assert_allclose(data.j_regressor @ data.v_template, raw["J"], atol=1e-15)
    np.testing.assert_allclose(data.skin_weights.sum(1), 1.0)
    mesh = trimesh.Trimesh(data.v_template, data.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    # The wrist cap is the only change: the centre is the mean of the 16-vertex rim.
    rim = [a for a, _ in boundary_loops(raw["f"].astype(np.int64))[0]]
    assert len(rim) == 16
    np.testing.assert_allclose(data.v_template[778], raw["v_template"][rim].mean(0))
    np.testing.assert_allclose(data.skin_weights[778], raw["weights"][rim].mean(0))
    np.testing.assert_allclose(data.posedirs[778], raw["posedirs"][rim].mean(0))


def test_close_boundary_loops_on_open_box() -> None:
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    faces = np.asarray(box.faces)[1:]  # drop one triangle: a 3-vertex hole
    nv = len(box.vertices)
    rng = np.random.default_rng(0)
    w = rng.random((nv, 16))
    w /= w.sum(1, keepdims=True)
    data = HandModelData(
        side="right",
        v_template=np.asarray(box.vertices),
        faces=faces,
        j_regressor=np.full((16, nv), 1.0 / nv),
        skin_weights=w,
        shapedirs=np.zeros((nv, 3, 2)),
        posedirs=np.zeros((nv, 3, 135)),
        parents=np.array(MANO_PARENTS),
        pca_components=np.eye(45),
        pca_mean=np.zeros(45),
        tip_vertex_ids=np.arange(5),
    )
    assert not trimesh.Trimesh(data.v_template, faces, process=False).is_watertight
    closed = close_boundary_loops(data)
    mesh = trimesh.Trimesh(closed.v_template, closed.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    np.testing.assert_allclose(mesh.volume, 6.0)  # the fan is flat, so the box volume is exact
    np.testing.assert_allclose(
        closed.j_regressor @ closed.v_template, data.j_regressor @ data.v_template
    )
    assert close_boundary_loops(closed) is closed  # nothing left to close


# --------------------------------------------------------------------------------- refusals
def test_malicious_pickle_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "MANO_RIGHT.pkl"
    evil.write_bytes(b"cos\nsystem\n(S'touch " + str(marker).encode() + b"'\ntR.")
    with pytest.raises(AssetFormatError, match="refusing to load global os.system"):
        read_mano_pickle(evil)
    assert not marker.exists()
    # Only inert stand-ins may go through copyreg._reconstructor.
    sneaky = b"ccopy_reg\n_reconstructor\n(cnumpy\nndarray\ncnumpy\nndarray\nNtR."
    evil.write_bytes(sneaky)
    with pytest.raises(AssetFormatError, match="unsafe content"):
        read_mano_pickle(evil)
    evil.write_bytes(pickle.dumps({"v": print}, protocol=2))  # builtins.print
    with pytest.raises(AssetFormatError, match="refusing"):
        read_mano_pickle(evil)


def test_corrupt_and_incomplete_files(tmp_path: Path) -> None:
    good = write_fake_mano_pickle(tmp_path / "MANO_RIGHT.pkl", "right").read_bytes()
    path = tmp_path / "bad.pkl"
    for blob in (good[: len(good) // 2], b"not a pickle at all", b""):
        path.write_bytes(blob)
        with pytest.raises(AssetFormatError) as info:
            read_mano_pickle(path)
        assert "\n" not in str(info.value) and "re-download" in str(info.value)
    path.write_bytes(pickle.dumps([1, 2, 3], protocol=2))
    with pytest.raises(AssetFormatError, match="not a dict"):
        read_mano_pickle(path)
    raw = fake_mano_dict("right")
    del raw["posedirs"]
    with pytest.raises(AssetFormatError, match="posedirs"):
        mano_data_from_dict(raw, "right")
    raw = fake_mano_dict("right")
    raw["kintree_table"] = raw["kintree_table"][:, ::-1]
    with pytest.raises(AssetFormatError, match="parents"):
        mano_data_from_dict(raw, "right")


def test_missing_files_name_the_fix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MANO_DIR_ENV, raising=False)
    with pytest.raises(MissingAssetError, match="no MANO directory"):
        MANOModel.from_dir()
    write_fake_mano_pickle(tmp_path / "MANO_RIGHT.pkl", "right")
    with pytest.raises(MissingAssetError) as info:
        MANOModel.from_dir(tmp_path)
    msg = str(info.value)
    assert isinstance(info.value, HoisynthError) and "\n" not in msg
    for part in (
        "MANO_LEFT.pkl",
        str(tmp_path),
        "https://mano.is.tue.mpg.de",
        "--mano-dir",
        MANO_DIR_ENV,
    ):
        assert part in msg
    # The environment variable and the official download's models/ subfolder both work.
    write_fake_mano_dir(tmp_path / "mano_v1_2" / "models")
    monkeypatch.setenv(MANO_DIR_ENV, str(tmp_path / "mano_v1_2"))
    hand = MANOModel.from_dir(use_pca=True, num_pca_comps=6)
    assert hand.name == "mano" and hand.use_pca and hand.num_pca_comps == 6


# --------------------------------------------------------------------------------- the model
def test_mano_posing_keeps_bone_lengths(mano: MANOModel) -> None:
    gen = torch.Generator().manual_seed(0)
    betas = torch.randn(5, 10, generator=gen, dtype=F64)
    rest = mano.rest_joints("right", betas)
    out = mano(
        torch.randn(5, 3, generator=gen, dtype=F64),
        torch.randn(5, 45, generator=gen, dtype=F64),
        betas=betas,
    )
    child = torch.arange(1, 16)
    parent = torch.tensor(MANO_PARENTS[1:])
    bone = lambda j: (j[:, child] - j[:, parent]).norm(dim=-1)  # noqa: E731
    torch.testing.assert_close(bone(out.skeleton_joints), bone(rest))
    torch.testing.assert_close(out.skeleton_joints[:, 0], rest[:, 0])
    assert out.faces.shape == (1554, 3) and out.joints.shape == (5, 21, 3)


def test_left_shapedirs_copied_from_right_are_fixed(tmp_path: Path) -> None:
    bugged = MANOModel.from_dir(
        write_fake_mano_dir(tmp_path, seed=2, copy_right_shapedirs=True), dtype=F64
    )
    assert bugged.model_data("left").extra.get("shapedirs_x_fixed") == "true"
    gen = torch.Generator().manual_seed(1)
    go = torch.randn(2, 3, generator=gen, dtype=F64)
    hp = torch.randn(2, 45, generator=gen, dtype=F64) * 0.5
    transl = torch.randn(2, 3, generator=gen, dtype=F64) * 0.1
    betas = torch.randn(2, 10, generator=gen, dtype=F64) * 2.0
    right = bugged(go, hp, transl, betas)
    lgo, lhp, ltr = mirror_pose(go, hp, transl, model=bugged, betas=betas)
    left = bugged(lgo, lhp, ltr, betas, side="left")
    reflect = torch.tensor([-1.0, 1.0, 1.0], dtype=F64)
    torch.testing.assert_close(left.vertices, right.vertices * reflect, atol=1e-12, rtol=0)


def test_intact_left_file_is_untouched(mano: MANOModel) -> None:
    assert "shapedirs_x_fixed" not in mano.model_data("left").extra
    np.testing.assert_allclose(
        mano.model_data("left").shapedirs[:, 0], -mano.model_data("right").shapedirs[:, 0]
    )
