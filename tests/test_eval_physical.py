"""Physical metrics against closed-form answers, brute force and exact mesh booleans.

Tolerances: IV within 5% of the closed form at the 1 mm pitch (measured: 0.1% for the sphere
lens), within 15% at the default 5 mm pitch; axis-aligned boxes on the lattice are exact; depths
and contact counts of a hand on a plane-like box match the brute-force values to 1e-6 m; the
ray-crossing voxel counts equal per-voxel libigl winding numbers exactly.
"""

from __future__ import annotations

import math

import manifold3d
import numpy as np
import pytest
import torch
import trimesh

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import EvaluationError, HoisynthError
from hoisynth.eval import physical as P
from hoisynth.eval._scanline import Lattice, winding_grid
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.openhand import OpenHand

I3 = np.eye(3)[None]
Z3 = np.zeros((1, 3))


def lens_volume(r1: float, r2: float, d: float) -> float:
    """Closed-form volume of the intersection of two balls at centre distance d."""
    return (
        math.pi
        * (r1 + r2 - d) ** 2
        * (d * d + 2 * d * r2 - 3 * r2 * r2 + 2 * d * r1 + 6 * r2 * r1 - 3 * r1 * r1)
        / (12 * d)
    )


def box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents).apply_translation(centre)


def run(hand_v, hand_f, obj, pitch=0.005, **kw):
    v = np.asarray(hand_v, np.float64)
    v = v[None] if v.ndim == 2 else v
    n = v.shape[0]
    cfg = P.PhysicalConfig(pitch_m=pitch, **{"prefilter_resolution": 24, **kw})
    return P.hand_physical_metrics(v, hand_f, obj, np.repeat(I3, n, 0), np.zeros((n, 3)), cfg)


def manifold_intersection_volume(v1, f1, v2, f2) -> float:
    def man(v, f):
        mesh = manifold3d.Mesh(
            vert_properties=np.asarray(v, np.float32), tri_verts=np.asarray(f, np.uint32)
        )
        return manifold3d.Manifold(mesh)

    return float((man(v1, f1) ^ man(v2, f2)).volume())


@pytest.fixture(scope="module")
def spheres():
    big = trimesh.creation.icosphere(4, radius=0.04)
    small = trimesh.creation.icosphere(4, radius=0.03)
    return ObjectMesh.from_trimesh(big), np.asarray(small.vertices), np.asarray(small.faces)


@pytest.fixture(scope="module")
def hand():
    return OpenHand(flat_hand_mean=True)


def test_sphere_lens_volume(spheres):
    obj, sv, sf = spheres
    d = 0.05
    hand_v = sv + [d, 0.0, 0.0]
    exact = lens_volume(0.04, 0.03, d) * 1e6
    mesh_exact = manifold_intersection_volume(obj.vertices, obj.faces, hand_v, sf) * 1e6
    fine = run(hand_v, sf, obj, pitch=0.001)
    assert fine.iv_cm3[0] == pytest.approx(exact, rel=0.05)
    assert fine.iv_cm3[0] == pytest.approx(mesh_exact, rel=0.02)
    coarse = run(hand_v, sf, obj, pitch=0.005)
    assert coarse.iv_cm3[0] == pytest.approx(exact, rel=0.15)
    # Deepest vertex: the small sphere's point nearest the big centre, 2 cm inside.
    assert fine.depth_max_mm[0] == pytest.approx(20.0, abs=0.05)


def test_separated_meshes_give_zero(spheres):
    obj, sv, sf = spheres
    r = run(sv + [0.0, 0.2, 0.0], sf, obj, pitch=0.005)
    assert r.iv_cm3[0] == 0.0
    assert r.penetrating_vertices[0] == 0
    assert r.depth_max_mm[0] == 0.0 and r.depth_mean_mm[0] == 0.0
    assert r.contact_ratio[0] == 0.0 and not r.in_contact[0]
    assert np.isnan(r.ivu_cm[0])


def test_enclosing_shell_contact_ratio_one(spheres):
    obj, _, _ = spheres
    shell = trimesh.creation.icosphere(4, radius=0.043)  # every vertex 3 mm outside the object
    r = run(shell.vertices, shell.faces, obj, pitch=0.001)
    assert r.contact_ratio[0] == 1.0 and r.in_contact[0]
    assert r.penetrating_vertices[0] == 0
    # The shell contains the whole object: IV is the object's volume.
    assert r.iv_cm3[0] == pytest.approx(obj.volume * 1e6, rel=0.02)
    assert r.ivu_cm[0] == pytest.approx(r.iv_cm3[0] / r.hand_area_cm2)


def test_box_pushed_into_box_exact():
    slab = ObjectMesh.from_trimesh(
        trimesh.creation.box((0.1, 0.1, 0.04)).apply_translation([0, 0, -0.02])
    )
    d = 0.007
    cube = trimesh.creation.box((0.04, 0.04, 0.04)).apply_translation([0, 0, 0.02 - d])
    r = run(cube.vertices, cube.faces, slab, pitch=0.001)
    assert r.depth_max_mm[0] == pytest.approx(d * 1000, abs=1e-6)
    assert r.depth_mean_mm[0] == pytest.approx(d * 1000, abs=1e-6)  # the 4 bottom corners
    assert r.penetrating_vertices[0] == 4
    assert r.contact_ratio[0] == pytest.approx(0.5)  # bottom 4 of the 8 corners
    # Faces on lattice planes: 40 x 40 x 7 voxel centres of 1 mm^3 each.
    assert r.iv_cm3[0] == pytest.approx(40 * 40 * 7 * 1e-3, rel=1e-9)
    # Off the lattice: the count of 1 mm voxel centres (k + 0.5) mm inside the overlap box
    # x in [-18.7, 21.3], y in [-22.1, 17.9], z in [-7.4, 0] mm is 40 x 40 x 7.
    off = run(cube.vertices + [0.0013, -0.0021, -0.0004], cube.faces, slab, pitch=0.001)
    assert off.iv_cm3[0] == pytest.approx(40 * 40 * 7 * 1e-3, rel=1e-9)
    assert off.depth_max_mm[0] == pytest.approx(7.4, abs=1e-6)
    # At 0.5 mm the centres (k + 0.5) / 2 mm give 80 x 80 x 15: 12.0 cm^3 (true: 11.84).
    half = run(cube.vertices + [0.0013, -0.0021, -0.0004], cube.faces, slab, pitch=0.0005)
    assert half.iv_cm3[0] == pytest.approx(80 * 80 * 15 * 0.125e-3, rel=1e-9)


def test_openhand_pushed_into_plane(hand):
    d = 0.004
    slab_tm = trimesh.creation.box((0.5, 0.5, 0.05)).apply_translation([0.05, 0, -0.025])
    slab = ObjectMesh.from_trimesh(slab_tm)
    g = torch.Generator().manual_seed(0)
    pose = torch.randn(3, 45, generator=g) * 0.15
    orient = torch.tensor([[math.pi / 2, 0, 0], [-math.pi / 2, 0, 0], [math.pi / 2, 0.3, 0.2]])
    out = hand.forward(orient, pose, torch.zeros(3, 3))
    v = out.vertices.double().numpy()
    f = out.faces.numpy()
    v = v - (v[:, :, 2].min(axis=1) + d)[:, None, None] * [0, 0, 1]  # lowest vertex at -d
    r = run(v, f, slab, pitch=0.002)
    z = v[..., 2]
    # Brute force: above the wide slab the signed distance is the height z.
    np.testing.assert_allclose(r.depth_max_mm, d * 1000, atol=1e-6)
    assert np.abs(r.depth_max_mm - d * 1000).max() < 1.0  # the brief's 1 mm
    np.testing.assert_array_equal(r.penetrating_vertices, (z < 0).sum(axis=1))
    np.testing.assert_array_equal(r.contact_vertices, (z <= 0.005).sum(axis=1))
    np.testing.assert_allclose(r.depth_mean_mm, [-zz[zz < 0].mean() * 1000 for zz in z], atol=1e-6)
    ref = [manifold_intersection_volume(slab.vertices, slab.faces, vv, f) * 1e6 for vv in v]
    np.testing.assert_allclose(r.iv_cm3, ref, rtol=0.1)
    winding = run(v, f, slab, pitch=0.002, iv_method="winding")
    np.testing.assert_array_equal(r.iv_cm3, winding.iv_cm3)


def test_scanline_occupancy_matches_contains():
    torus = ObjectMesh.from_trimesh(trimesh.creation.torus(0.05, 0.015))
    lat = Lattice.covering(torus.bounds, 0.003)
    w = winding_grid(torus.vertices, torus.faces, lat)
    ref = torus.contains(lat.centres().reshape(-1, 3)).reshape(lat.shape)
    np.testing.assert_array_equal(w >= 1, ref)
    assert set(np.unique(w)) <= {0, 1}


def test_prefilter_keeps_every_near_point():
    torus = ObjectMesh.from_trimesh(trimesh.creation.torus(0.05, 0.015))
    prep = P.prepare_object(torus, P.PhysicalConfig(prefilter_resolution=12))
    rng = np.random.default_rng(0)
    q = rng.uniform(torus.bounds[0] - 0.03, torus.bounds[1] + 0.03, (20000, 3))
    exact = torus.signed_distance(q)
    got = prep.signed_distance_near(q, 0.005)
    near = exact <= 0.005
    np.testing.assert_allclose(got[near], exact[near], atol=1e-9)
    assert np.all(exact[np.isinf(got)] > 0.005)
    assert np.isinf(got).mean() > 0.5  # it does discard most far points


def test_physical_metrics_sequence_invariance_and_stride(hand):
    # A slab standing on the table (bottom at z = 0, top at 4 cm).
    slab_tm = trimesh.creation.box((0.3, 0.3, 0.04)).apply_translation([0.05, 0, 0.02])
    t = 8
    g = torch.Generator().manual_seed(1)
    pose = (torch.randn(t, 45, generator=g) * 0.1).numpy()
    orient = np.tile([math.pi / 2, 0.0, 0.0], (t, 1))
    transl = np.zeros((t, 3))
    transl[:, 2] = np.linspace(0.09, 0.038, t)  # the hand sinks onto the slab
    base = dict(
        fps=30.0,
        object_name="slab",
        object_vertices=np.asarray(slab_tm.vertices, np.float32),
        object_faces=np.asarray(slab_tm.faces),
        hand_model="openhand",
    )
    seq = HOISequence(
        object_transl=np.zeros((t, 3), np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands={"right": HandTrack(orient, pose, transl)},
        **base,
    )
    cfg = P.PhysicalConfig(pitch_m=0.003)
    m = P.physical_metrics(seq, hand, config=cfg)
    with torch.no_grad():
        out = seq.hand_outputs(hand)["right"]
    direct = P.hand_physical_metrics(
        out.vertices.double().numpy(),
        out.faces.numpy(),
        P.object_mesh_of(seq),
        np.repeat(I3, t, 0),
        np.zeros((t, 3)),
        cfg,
    )
    np.testing.assert_allclose(m.hands["right"].iv_cm3, direct.iv_cm3)
    np.testing.assert_allclose(m.hands["right"].depth_max_mm, direct.depth_max_mm)
    assert m.hands["right"].iv_cm3[-1] > 0 and m.hands["right"].iv_cm3[0] == 0

    # Move object and hand together by one rigid motion: nothing changes.
    rot = trimesh.transformations.rotation_matrix(0.7, [0.3, -0.5, 0.8])[:3, :3]
    shift = np.array([0.1, -0.2, 0.3])
    from scipy.spatial.transform import Rotation

    r_obj = Rotation.from_matrix(rot)
    wrist = hand.rest_joints("right")[0].double().numpy()
    new_orient = (r_obj * Rotation.from_rotvec(orient)).as_rotvec()
    new_transl = (rot @ (wrist + transl).T).T + shift - wrist
    moved = HOISequence(
        object_transl=np.tile(shift, (t, 1)).astype(np.float32),
        object_orient=np.tile(r_obj.as_rotvec(), (t, 1)).astype(np.float32),
        hands={"right": HandTrack(new_orient, pose, new_transl)},
        **base,
    )
    m2 = P.physical_metrics(moved, hand, config=cfg)
    np.testing.assert_allclose(m2.hands["right"].iv_cm3, m.hands["right"].iv_cm3, atol=1e-3)
    np.testing.assert_allclose(
        m2.hands["right"].depth_max_mm, m.hands["right"].depth_max_mm, atol=1e-3
    )
    np.testing.assert_array_equal(
        m2.hands["right"].contact_vertices, m.hands["right"].contact_vertices
    )

    strided = P.physical_metrics(seq, hand, config=P.PhysicalConfig(pitch_m=0.003, frame_stride=3))
    np.testing.assert_array_equal(strided.frames, [0, 3, 6])
    np.testing.assert_allclose(strided.hands["right"].iv_cm3, direct.iv_cm3[[0, 3, 6]])

    s = m.summary()
    assert s["iv_cm3"] == pytest.approx(direct.iv_cm3.mean())
    assert s["right_iv_cm3"] == s["iv_cm3"]  # one hand: the hand average is that hand
    # Phy, literal phase (every frame from the interaction start): the slab stands on the
    # ground; the hand only reaches it at the end, so from frame 0 the contact test fails.
    literal = P.PhysicalConfig(pitch_m=0.003, phy_phase="after_grasp")
    m_lit = P.physical_metrics(seq, hand, config=literal)
    assert m_lit.phy_above_ground and not m_lit.phy_contact and m_lit.summary()["phy"] == 0.0
    late = P.physical_metrics(seq, hand, config=literal, interaction_start=t - 1)
    assert late.phy_contact and late.phy and late.interaction_start_source == "argument"
    # Default "held" phase: the slab never leaves the table, so no frame needs a hand.
    assert m.phy and s["phy"] == 1.0
    # Lift the slab while the hand is still away: those frames need a hand and fail; from the
    # last frame on (hand touching) it passes, with joints or with vertices.
    lifted = HOISequence(
        object_transl=np.stack(
            [np.zeros(t), np.zeros(t), np.r_[0, 0, 0.01 * np.ones(t - 2)]], 1
        ).astype(np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands={"right": HandTrack(orient, pose, transl + [0, 0, 0.01])},
        **base,
    )
    assert not P.physical_metrics(lifted, hand, config=cfg).phy_contact
    assert P.physical_metrics(lifted, hand, config=cfg, interaction_start=t - 1).phy_contact
    by_vertex = P.PhysicalConfig(pitch_m=0.003, phy_points="vertices")
    assert P.physical_metrics(lifted, hand, config=by_vertex, interaction_start=t - 1).phy
    assert not P.physical_metrics(lifted, hand, config=by_vertex).phy
    sunk = HOISequence(
        object_transl=np.tile([0, 0, -0.01], (t, 1)).astype(np.float32),
        object_orient=np.zeros((t, 3), np.float32),
        hands={"right": HandTrack(orient, pose, transl)},
        **base,
    )
    assert not P.physical_metrics(sunk, hand, config=cfg).phy_above_ground


def test_config_and_input_errors(spheres):
    obj, sv, sf = spheres
    with pytest.raises(EvaluationError):
        P.PhysicalConfig(pitch_m=0.0).validate()
    with pytest.raises(EvaluationError):
        P.PhysicalConfig(frame_stride=0).validate()
    with pytest.raises(EvaluationError):
        P.PhysicalConfig(iv_method="magic").validate()  # type: ignore[arg-type]
    with pytest.raises(HoisynthError):
        P.hand_physical_metrics(sv, sf, obj, I3, Z3)  # (V, 3) instead of (F, V, 3)
    with pytest.raises(HoisynthError):
        P.hand_physical_metrics(sv[None], sf, obj, I3, np.zeros((2, 3)))


def test_benchmark_smoke():
    b = P.benchmark_physical(num_frames=12, repeats=1, target_faces=800)
    assert b.seconds_per_sequence > 0 and b.cold_seconds > 0
    assert b.num_hands == 2 and b.vertices_per_hand > 3000
    assert b.summary_values["cr"] > 0  # the hands do touch the torus
    assert "s per 12-frame" in b.summary()


def _pyramid_and_box() -> tuple[np.ndarray, np.ndarray]:
    """A pyramid whose apex lies exactly on a lattice column centre (where four faces meet),
    plus a separate box above it in the same column, as one mesh."""
    apex = [0.005, 0.005, 0.0375]
    base = [[-0.0287, -0.0293, 0.0], [0.0313, -0.0293, 0.0], [0.0313, 0.0307, 0.0]]
    base.append([-0.0287, 0.0307, 0.0])
    v = np.array([apex, *base])
    f = [[1, 2, 0], [2, 3, 0], [3, 4, 0], [4, 1, 0], [1, 3, 2], [1, 4, 3]]
    box = trimesh.creation.box((0.05, 0.05, 0.03)).apply_translation([0.005, 0.005, 0.065])
    pyr = trimesh.Trimesh(v, f, process=False)
    assert pyr.is_watertight and pyr.volume > 0
    both = trimesh.util.concatenate([pyr, box])
    return np.asarray(both.vertices), np.asarray(both.faces)


def test_ray_ties_on_shared_vertices_count_once():
    v, f = _pyramid_and_box()
    lat = Lattice(np.array([-0.05, -0.05, -0.01]), 0.01, (10, 10, 10))
    w = winding_grid(v, f, lat)
    ref = ObjectMesh.from_arrays(v, f).contains(lat.centres().reshape(-1, 3)).reshape(lat.shape)
    np.testing.assert_array_equal(w >= 1, ref)
    # The apex column (index 5, 5) is inside the pyramid below the apex and inside the box.
    assert ref[5, 5].sum() == 4 + 3  # centres at 0.5..3.5 cm and 5.5..7.5 cm
    # The same through the hand path: against a big box object every voxel of the mesh counts.
    big = ObjectMesh.from_trimesh(
        trimesh.creation.box((0.1, 0.1, 0.1)).apply_translation([0, 0, 0.04])
    )
    r = run(v, f, big, pitch=0.01)
    lat_big = P.prepare_object(big, P.PhysicalConfig(pitch_m=0.01)).lattice
    ref_big = ObjectMesh.from_arrays(v, f).contains(lat_big.centres().reshape(-1, 3))
    assert r.iv_cm3[0] == pytest.approx(ref_big.sum() * 1e-6 * 1e6)


def test_signed_distance_with_overlapping_parts():
    both = trimesh.util.concatenate(
        [box((0.06, 0.06, 0.06), (0, 0, 0)), box((0.06, 0.06, 0.06), (0.03, 0.01, 0.0))]
    )
    mesh = ObjectMesh.from_arrays(both.vertices, both.faces)
    prep = P.prepare_object(mesh, P.PhysicalConfig(pitch_m=0.002))
    assert prep.overlapping
    q = np.random.default_rng(0).uniform(mesh.bounds[0] - 0.01, mesh.bounds[1] + 0.01, (5000, 3))
    np.testing.assert_allclose(prep.signed_distance(q), mesh.signed_distance(q), atol=1e-12)
    # A single closed part: pseudonormal signs equal the winding-number signs.
    torus = ObjectMesh.from_trimesh(trimesh.creation.torus(0.05, 0.015))
    prep = P.prepare_object(torus, P.PhysicalConfig(pitch_m=0.002))
    assert not prep.overlapping
    q = torus.sample_surface(3000, seed=1)[0] + np.random.default_rng(1).normal(0, 0.004, (3000, 3))
    np.testing.assert_allclose(prep.signed_distance(q), torus.signed_distance(q), atol=1e-12)
