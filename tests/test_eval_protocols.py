"""Named evaluation protocols (hoisynth / diffh2o / flowhoi) on cases with known answers.

Closed forms: DiffH2O's 15-frame selection; two sphere "hands" in a sphere object (lens
volumes, depth ``r1 + r2 - d``, the zone of a sphere within a distance band of another sphere's
centre for CR) summed or averaged over hands; a box pushed into a slab on 1 mm voxels. The
independent computation: exact intersection volumes (manifold3d booleans of the watertight
OpenHand and object meshes) and trimesh's signed distances on a two-hand fixture, within 5 %.
The surface-shell voxels match trimesh's ``voxelized`` voxel set.
"""

from __future__ import annotations

import math

import manifold3d
import numpy as np
import pytest
import torch
import trimesh
from typer.testing import CliRunner

from hoisynth.errors import EvaluationError
from hoisynth.eval import physical as P
from hoisynth.eval import protocols as Q
from hoisynth.eval.benchmark import table_metrics
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.openhand import OpenHand


def fibonacci_sphere(n: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points on a sphere (golden spiral) and their convex-hull triangles."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    v = radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    hull = trimesh.Trimesh(v, process=False).convex_hull
    order = np.argsort(np.linalg.norm(hull.vertices[:, None] - v[None], axis=2), axis=1)[:, 0]
    faces = order[np.asarray(hull.faces)]
    return v, faces


def lens_volume(r1: float, r2: float, d: float) -> float:
    return (
        math.pi
        * (r1 + r2 - d) ** 2
        * (d * d + 2 * d * r2 - 3 * r2 * r2 + 2 * d * r1 + 6 * r2 * r1 - 3 * r1 * r1)
        / (12 * d)
    )


def zone_fraction(rho_lo: float, rho_hi: float, d: float, r2: float) -> float:
    """Share of a sphere (radius r2, centre at distance d) whose points lie at distance
    rho_lo..rho_hi from the origin (Archimedes: area is proportional to the axial height)."""
    lo, hi = max(rho_lo, d - r2), min(rho_hi, d + r2)
    return max(0.0, (hi * hi - lo * lo) / (4.0 * d * r2))


def sequence_of(hands: dict[str, P.HandPhysicalMetrics]) -> P.SequencePhysicalMetrics:
    first = next(iter(hands.values()))
    return P.SequencePhysicalMetrics(
        hands=hands,
        frames=first.frames,
        pitch_m=0.001,
        interaction_start=0,
        interaction_start_source="argument",
        phy_contact=True,
        phy_above_ground=True,
        object_min_z_m=0.0,
    )


def test_diffh2o_frame_selection():
    # 200 frames, interaction from 50: L = min(150, 150), step 10, first after the grasp frame.
    np.testing.assert_array_equal(Q.diffh2o_frames(200, 50), 51 + 10 * np.arange(15))
    # A long interaction is capped at 150 frames (step 10), not spread over all 400.
    np.testing.assert_array_equal(Q.diffh2o_frames(500, 100), 101 + 10 * np.arange(15))
    np.testing.assert_array_equal(Q.diffh2o_frames(100, 40), 41 + 4 * np.arange(15))
    np.testing.assert_array_equal(Q.diffh2o_frames(60, 50), np.arange(51, 60))  # L < 15: all
    np.testing.assert_array_equal(Q.diffh2o_frames(60, 59), [59])  # nothing after the grasp
    assert len(Q.diffh2o_frames(31, 0)) == 15  # step 2 over 31 frames
    with pytest.raises(EvaluationError, match="outside"):
        Q.diffh2o_frames(60, 60)


def test_two_sphere_hands_sum_vs_mean_and_cr_definitions():
    r1, r2, pitch = 0.04, 0.03, 0.001
    obj = ObjectMesh.from_trimesh(trimesh.creation.icosphere(4, radius=r1))
    hv, hf = fibonacci_sphere(3000, r2)
    cfg = P.PhysicalConfig(pitch_m=pitch, prefilter_resolution=24)
    # Right "hand": 20 mm deep on frame 0, 2 mm clear of the surface on frame 1 (touching,
    # no penetration). Left: 10 mm deep on both frames.
    d_right, d_left = 0.05, 0.06
    frames_r = np.stack([hv + [d_right, 0, 0], hv + [r1 + r2 + 0.002, 0, 0]])
    frames_l = np.stack([hv - [d_left, 0, 0], hv - [d_left, 0, 0]])
    eye, zero = np.repeat(np.eye(3)[None], 2, 0), np.zeros((2, 3))
    right = P.hand_physical_metrics(frames_r, hf, obj, eye, zero, cfg, side="right")
    left = P.hand_physical_metrics(frames_l, hf, obj, eye, zero, cfg, side="left")
    seq = sequence_of({"right": right, "left": left})
    iv = {"right": right.iv_cm3, "left": left.iv_cm3}
    d2 = Q.protocol_values(Q.get_protocol("diffh2o"), seq, iv)
    fh = Q.protocol_values(Q.get_protocol("flowhoi"), seq, iv)

    lens_r, lens_l = lens_volume(r1, r2, d_right) * 1e6, lens_volume(r1, r2, d_left) * 1e6
    # IV: per-hand frame means, summed (DiffH2O) or averaged (FlowHOI) over the two hands.
    expect_sum = lens_r / 2 + lens_l
    assert d2["diffh2o_iv_cm3"] == pytest.approx(expect_sum, rel=0.05)
    assert fh["flowhoi_iv_cm3"] == pytest.approx(expect_sum / 2, rel=0.05)
    assert d2["diffh2o_iv_cm3"] == pytest.approx(2 * fh["flowhoi_iv_cm3"], rel=1e-12)
    # ID (DiffH2O): deepest point r1 + r2 - d per frame, frame mean, summed over hands.
    depth_r, depth_l = (r1 + r2 - d_right) * 1e3, (r1 + r2 - d_left) * 1e3
    assert d2["diffh2o_id_mm"] == pytest.approx(depth_r / 2 + depth_l, abs=0.25)
    # CR (DiffH2O): |d| < 5 mm, only on penetrating frames (right: frame 0 only).
    cr_r = zone_fraction(r1 - 0.005, r1 + 0.005, d_right, r2)
    cr_l = zone_fraction(r1 - 0.005, r1 + 0.005, d_left, r2)
    assert d2["diffh2o_cr"] == pytest.approx((cr_r + cr_l) / 2, rel=0.05)
    # CR (FlowHOI): signed d <= 5 mm (deep vertices count), over contact frames, in %.
    touch = zone_fraction(0.0, r1 + 0.005, r1 + r2 + 0.002, r2)
    cr_r_fh = (zone_fraction(0.0, r1 + 0.005, d_right, r2) + touch) / 2
    cr_l_fh = zone_fraction(0.0, r1 + 0.005, d_left, r2)
    assert fh["flowhoi_cr_pct"] == pytest.approx(100 * (cr_r_fh + cr_l_fh) / 2, rel=0.05)
    # ID (FlowHOI): per-frame mean depth of the penetrating vertices, 0 on frame 1, in cm.
    mean_depth = [h.depth_mean_mm.mean() / 10 for h in (right, left)]
    assert fh["flowhoi_id_cm"] == pytest.approx(np.mean(mean_depth))
    assert right.depth_mean_mm[1] == 0.0 and right.penetrating_vertices[1] == 0


def test_box_in_slab_exact_and_two_identical_hands():
    slab = ObjectMesh.from_trimesh(
        trimesh.creation.box((0.1, 0.1, 0.04)).apply_translation([0, 0, -0.02])
    )
    cube = trimesh.creation.box((0.04, 0.04, 0.04)).apply_translation([0, 0, 0.02 - 0.007])
    cfg = P.PhysicalConfig(pitch_m=0.001, prefilter_resolution=24)
    v = np.asarray(cube.vertices)[None]
    h = P.hand_physical_metrics(v, cube.faces, slab, np.eye(3)[None], np.zeros((1, 3)), cfg)
    one = sequence_of({"right": h})
    d2 = Q.protocol_values(Q.get_protocol("diffh2o"), one, {"right": h.iv_cm3})
    assert d2["diffh2o_iv_cm3"] == pytest.approx(40 * 40 * 7 * 1e-3, rel=1e-9)
    assert d2["diffh2o_id_mm"] == pytest.approx(7.0, abs=1e-6)
    # The 4 bottom corners are 7 mm deep (|d| >= 5 mm: not counted); the top 4 are 33 mm out.
    assert d2["diffh2o_cr"] == 0.0
    fh = Q.protocol_values(Q.get_protocol("flowhoi"), one, {"right": h.iv_cm3})
    assert fh["flowhoi_cr_pct"] == pytest.approx(50.0)  # signed: the 4 deep corners count
    # Two identical hands: sum doubles, mean does not.
    two = sequence_of({"right": h, "left": h})
    d2b = Q.protocol_values(Q.get_protocol("diffh2o"), two, {"right": h.iv_cm3, "left": h.iv_cm3})
    assert d2b["diffh2o_iv_cm3"] == pytest.approx(2 * d2["diffh2o_iv_cm3"])
    assert d2b["diffh2o_id_mm"] == pytest.approx(14.0, abs=1e-6)


def test_registry_and_parsing():
    assert Q.parse_protocols(None) == ("hoisynth",)
    assert Q.parse_protocols(["diffh2o,flowhoi", "DiffH2O"]) == ("diffh2o", "flowhoi")
    with pytest.raises(EvaluationError, match="unknown protocol 'grab'.*hoisynth, diffh2o"):
        Q.parse_protocols(["grab"])
    with pytest.raises(EvaluationError, match="--protocol diffh2o"):
        Q.check_shell_voxels(("hoisynth",), True)
    cols = table_metrics(("hoisynth", "diffh2o"))
    at = cols.index("iv_cm3")  # the physical block, after the evaluator's columns
    assert cols[at : at + 6] == (
        "iv_cm3",
        "id_max_mm",
        "cr",
        "diffh2o_iv_cm3",
        "diffh2o_id_mm",
        "diffh2o_cr",
    )
    assert "iv_cm3" not in table_metrics(("flowhoi",))


def test_shell_voxels_match_trimesh_voxelized():
    pitch = 0.005
    for tm in (trimesh.creation.icosphere(3, radius=0.04), trimesh.creation.box((0.1, 0.06, 0.03))):
        mesh = ObjectMesh.from_trimesh(tm)
        ours = {tuple(i) for i in np.round(Q.shell_points(mesh, pitch) / pitch).astype(int)}
        ref = tm.voxelized(pitch)
        theirs = {tuple(i) for i in np.round(np.asarray(ref.points) / pitch).astype(int)}
        assert len(ours ^ theirs) <= 0.01 * len(theirs)
    # Enclosing "hand": every shell centre is inside, IV = shell voxel count x pitch^3.
    sphere_tm = trimesh.creation.icosphere(3, radius=0.04)
    sphere = ObjectMesh.from_trimesh(sphere_tm)
    big = trimesh.creation.icosphere(3, radius=0.06)
    shell = Q.shell_points(sphere, pitch)
    count = len(np.unique(np.round(shell / pitch).astype(int), axis=0))
    iv = Q.shell_voxel_iv(
        np.asarray(big.vertices)[None], big.faces, shell, np.eye(3)[None], np.zeros((1, 3)), pitch
    )
    assert iv[0] == pytest.approx(count * pitch**3 * 1e6)
    # Counting trimesh's voxel centres inside the hand with trimesh's own contains test.
    small = trimesh.creation.icosphere(3, radius=0.03).apply_translation([0.05, 0, 0])
    ours = Q.shell_voxel_iv(
        np.asarray(small.vertices)[None], small.faces, shell, np.eye(3)[None], np.zeros((1, 3))
    )[0]
    ref_pts = np.asarray(sphere_tm.voxelized(pitch).points)
    ref = small.contains(ref_pts).sum() * pitch**3 * 1e6
    assert ours == pytest.approx(ref, rel=0.05)


@pytest.fixture(scope="module")
def two_hand_fixture():
    seq = P.benchmark_sequence(num_frames=48, seed=0, target_faces=2000)
    return seq, OpenHand(flat_hand_mean=True)


def _manifold(v: np.ndarray, f: np.ndarray) -> manifold3d.Manifold:
    mesh = manifold3d.Mesh(
        vert_properties=np.asarray(v, np.float32), tri_verts=np.asarray(f, np.uint32)
    )
    return manifold3d.Manifold(mesh)


def test_diffh2o_protocol_within_5_percent_of_exact_on_fixture(two_hand_fixture):
    seq, hand = two_hand_fixture
    cfg = P.PhysicalConfig(pitch_m=0.0015)
    values = Q.protocol_metrics(seq, hand, ["diffh2o"], cfg)
    g = int(seq.labels["grasp_frame"])
    frames = Q.diffh2o_frames(seq.num_frames, g)
    np.testing.assert_array_equal(frames, g + 1 + 2 * np.arange(15))  # L = 34, step 2
    # Independent: manifold3d boolean volume and trimesh signed distance, world frame.
    tm = seq.object_mesh_trimesh()
    rot, transl = seq.object_rotations()[frames], np.asarray(seq.object_transl)[frames]
    with torch.no_grad():
        outs = seq.hand_outputs(hand, frames=frames)
    iv_sum, id_sum, cr_hands = 0.0, 0.0, []
    for out in outs.values():
        hv, hf = out.vertices.double().numpy(), out.faces.numpy()
        vols, depths, ratios = [], [], []
        for k in range(len(frames)):
            ov = np.asarray(tm.vertices) @ rot[k].T + transl[k]
            vols.append((_manifold(hv[k], hf) ^ _manifold(ov, tm.faces)).volume() * 1e6)
            # Vertices outside the object's box grown by 6 mm are farther than 5 mm.
            near = np.all((hv[k] >= ov.min(0) - 0.006) & (hv[k] <= ov.max(0) + 0.006), axis=1)
            sd = trimesh.proximity.signed_distance(trimesh.Trimesh(ov, tm.faces), hv[k][near])
            depths.append(max(0.0, float(sd.max(initial=0.0))) * 1e3)  # positive inside
            # CR: unsigned distance < 5 mm, counted on the frames with a penetrating vertex.
            if (sd > 0).any():
                ratios.append(float((np.abs(sd) < 0.005).sum()) / hv.shape[1])
        iv_sum += np.mean(vols)
        id_sum += np.mean(depths)
        cr_hands.append(float(np.mean(ratios)) if ratios else 0.0)
    assert iv_sum > 0.5 and id_sum > 1.0 and min(cr_hands) > 0.01  # the fixture does penetrate
    assert values["diffh2o_iv_cm3"] == pytest.approx(iv_sum, rel=0.05)
    assert values["diffh2o_id_mm"] == pytest.approx(id_sum, rel=0.05)
    assert values["diffh2o_cr"] == pytest.approx(np.mean(cr_hands), rel=0.05)
    # FlowHOI = hoisynth's per-hand definitions on every frame, in its units, mean over hands.
    cfg = P.PhysicalConfig()
    values = Q.protocol_metrics(seq, hand, ["flowhoi"], cfg)
    s = P.physical_metrics(seq, hand, config=cfg).summary()
    assert values["flowhoi_iv_cm3"] == pytest.approx(s["iv_cm3"])
    assert values["flowhoi_id_cm"] == pytest.approx(s["id_mean_mm"] / 10)
    assert values["flowhoi_cr_pct"] == pytest.approx(100 * s["cr_contact"])
    assert values["flowhoi_ivu"] == pytest.approx(s["ivu_cm"])


def test_eval_cli_protocols(two_hand_fixture, tmp_path):
    from hoisynth.cli import app

    seq, _ = two_hand_fixture
    folder = tmp_path / "gen"
    folder.mkdir()
    seq.save(folder / "a.npz")
    runner = CliRunner()
    out = tmp_path / "report"
    res = runner.invoke(
        app,
        ["eval", "--generated", str(folder), "--out", str(out), "--protocol", "diffh2o,flowhoi"],
    )
    assert res.exit_code == 0, res.output
    text = (tmp_path / "report.md").read_text()
    assert "IV DiffH2O [cm^3]" in text and "CR FlowHOI [%]" in text and "IV [cm^3]" in text
    import json

    meta = json.loads((tmp_path / "report.json").read_text())["metadata"]
    assert meta["protocols"] == ["diffh2o", "flowhoi"] and meta["shell_voxels"] is False
    bad = runner.invoke(
        app, ["eval", "--generated", str(folder), "--out", str(out), "--protocol", "grab"]
    )
    assert bad.exit_code == 2 and "unknown protocol 'grab'" in bad.output
    assert len(bad.output.strip().splitlines()) == 1


def test_flowhoi_protocol_within_5_percent_of_exact_on_fixture(two_hand_fixture):
    """FlowHOI's IV / ID / CR / IVU on every 6th frame of the fixture against an independent
    computation: manifold3d boolean volumes, trimesh signed distances and mesh areas, with
    FlowHOI's aggregation written out here (per hand over frames, mean over the hands)."""
    seq, hand = two_hand_fixture
    cfg = P.PhysicalConfig(pitch_m=0.0015, frame_stride=6)
    values = Q.protocol_metrics(seq, hand, ["flowhoi"], cfg)
    frames = np.arange(0, seq.num_frames, 6)
    tm = seq.object_mesh_trimesh()
    rot, transl = seq.object_rotations()[frames], np.asarray(seq.object_transl)[frames]
    with torch.no_grad():
        outs = seq.hand_outputs(hand, frames=frames)
    per_hand = {"iv": [], "id": [], "cr": [], "ivu": []}
    for out in outs.values():
        hv, hf = out.vertices.double().numpy(), out.faces.numpy()
        vols, depth_cm, ratio, area = [], [], [], []
        for k in range(len(frames)):
            ov = np.asarray(tm.vertices) @ rot[k].T + transl[k]
            vols.append((_manifold(hv[k], hf) ^ _manifold(ov, tm.faces)).volume() * 1e6)
            near = np.all((hv[k] >= ov.min(0) - 0.006) & (hv[k] <= ov.max(0) + 0.006), axis=1)
            sd = (
                trimesh.proximity.signed_distance(trimesh.Trimesh(ov, tm.faces), hv[k][near])
                if near.any()
                else np.zeros(0)
            )  # vertices outside the box grown by 6 mm are farther than 5 mm
            inside = sd[sd > 0]  # trimesh: positive inside
            depth_cm.append(float(inside.mean()) * 100 if inside.size else 0.0)
            ratio.append(float((sd >= -0.005).sum()) / hv.shape[1])
            area.append(trimesh.Trimesh(hv[k], hf, process=False).area * 1e4)
        vols, ratio = np.array(vols), np.array(ratio)
        c = ratio > 0
        per_hand["iv"].append(vols.mean())
        per_hand["id"].append(np.mean(depth_cm))
        per_hand["cr"].append(100 * ratio[c].mean())
        per_hand["ivu"].append(np.mean(vols[c] / (ratio[c] * np.mean(area[:8]))))
    expect = {k: float(np.mean(v)) for k, v in per_hand.items()}
    assert expect["iv"] > 0.5 and expect["id"] > 0.05 and expect["cr"] > 1  # it does penetrate
    assert values["flowhoi_iv_cm3"] == pytest.approx(expect["iv"], rel=0.05)
    assert values["flowhoi_id_cm"] == pytest.approx(expect["id"], rel=0.05)
    assert values["flowhoi_cr_pct"] == pytest.approx(expect["cr"], rel=0.05)
    assert values["flowhoi_ivu"] == pytest.approx(expect["ivu"], rel=0.05)
