"""Meshes made by others (tests/fixtures/meshes, see PROVENANCE.md): units, size, up axis,
watertightness and repair, from the library and from `hoisynth mesh check` / `generate`.

The expected numbers are the files' own bounding boxes (largest extent in file units) and the
documented rules: graspable is 3-60 cm largest extent, a suggested --scale aims at 12 cm (two
significant digits), --up y maps the file's y axis to z."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from hoisynth.cli import app
from hoisynth.errors import HoisynthError, MeshError
from hoisynth.geometry.mesh import ObjectMesh, _remesh, import_mesh
from hoisynth.geometry.mesh_import import (
    GRASPABLE_MAX_M,
    GRASPABLE_MIN_M,
    MeshImportOptions,
    suggest_scale,
)

FIXTURES = Path(__file__).parent / "fixtures" / "meshes"
MESH_FILES = sorted(p for p in FIXTURES.iterdir() if p.suffix in (".obj", ".stl", ".glb"))


def _raw_extents(name: str) -> np.ndarray:
    """Bounding-box side lengths of the file, in file units, read by trimesh directly."""
    tm = trimesh.load(FIXTURES / name, force="mesh", process=False)
    return np.ptp(np.asarray(tm.vertices), axis=0)


def _error(name: str, **options) -> str:
    with pytest.raises(MeshError) as e:
        import_mesh(FIXTURES / name, MeshImportOptions(**options))
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 400
    return msg


def test_fixtures_are_small_documented_and_more_than_ten() -> None:
    provenance = (FIXTURES / "PROVENANCE.md").read_text()
    assert len(MESH_FILES) >= 10
    for p in MESH_FILES:
        assert f"`{p.name}`" in provenance, f"{p.name} is not listed in PROVENANCE.md"
        assert p.stat().st_size < 100_000
    assert sum(p.stat().st_size for p in MESH_FILES) < 1_000_000


def test_suggested_scale_gives_a_twelve_centimetre_object() -> None:
    assert suggest_scale(1.655) == 0.073  # the 1.65 m duck
    assert suggest_scale(8.0) == 0.015  # an 8 m mesh
    assert suggest_scale(0.93, 1.0) == 0.13
    assert suggest_scale(0.08, 0.01) == 0.015  # relative to the scale already applied


# (file, options, units chosen, auto, largest extent in file units) of files that import as-is
OK = [
    ("bullet_banana.obj", {}, "m", True, 0.2277),
    ("bullet_cone.obj", {}, "m", True, 0.17),
    ("bullet_prism.obj", {}, "m", True, 0.118),
    ("trimesh_fuze.obj", {}, "m", True, 0.2151),
    ("trimesh_cylinder.stl", {}, "cm", True, 8.0),  # 8 m, 8 cm or 8 mm: only cm is graspable
    ("trimesh_20mm_cube.stl", {}, "cm", True, 20.0),  # mm would be a 2 cm cube: not graspable
    ("trimesh_round.stl", {}, "mm", True, 60.96),  # 61 m, 61 cm (too large) or 6.1 cm
    ("bullet_teddy.obj", {"units": "cm"}, "cm", False, 41.79),
    ("bullet_teddy.obj", {"units": "mm"}, "mm", False, 41.79),
    ("bullet_duck_vhacd.obj", {"scale": 0.05, "up": "y"}, "m", False, 1.655),
]


@pytest.mark.parametrize(("name", "options", "units", "auto", "largest"), OK)
def test_real_meshes_that_import(name, options, units, auto, largest) -> None:
    raw = _raw_extents(name)
    np.testing.assert_allclose(raw.max(), largest, rtol=1e-3)
    imported = import_mesh(FIXTURES / name, MeshImportOptions(**options))
    mesh, report = imported.mesh, imported.report
    assert (report.units, report.units_auto) == (units, auto)
    factor = {"m": 1.0, "cm": 0.01, "mm": 0.001}[units] * options.get("scale", 1.0)
    expected = raw[[0, 2, 1]] if options.get("up") == "y" else raw
    np.testing.assert_allclose(mesh.extents, expected * factor, rtol=1e-6)
    assert GRASPABLE_MIN_M <= mesh.extents.max() <= GRASPABLE_MAX_M
    assert mesh.trimesh.is_watertight and mesh.volume > 0
    assert report.repair is None  # nothing was open
    centre = mesh.sample_surface(64, seed=0)[0]
    assert np.isfinite(mesh.signed_distance(centre)).all()


# (file, options, substrings the one-line error must hold, substrings it must not hold)
REFUSED = [
    # 1.65 m duck: no unit gives a graspable size; never "units='cm'" (1.65 cm).
    (
        "bullet_duck_vhacd.obj",
        {},
        ["1.65 file units", "none graspable", "--scale 0.073"],
        ["--units"],
    ),
    ("bullet_bunny.obj", {}, ["1.97 file units", "--scale 0.061"], ["--units"]),
    ("bullet_torus.obj", {}, ["2.5 file units", "--scale 0.048"], ["--units"]),
    # 93 cm teddy (the file is in metres): too large, not a unit problem.
    ("bullet_teddy_vhacd.obj", {}, ["93.2 cm", "--scale 0.13"], ["--units"]),
    # 41.8 units: 41.8 cm or 4.18 cm are both graspable, so auto does not guess.
    ("bullet_teddy.obj", {}, ["41.8 cm in cm or 4.18 cm in mm", "--units cm or --units mm"], []),
    ("trimesh_7_8ths_cube.stl", {}, ["40 cm in cm or 4 cm in mm", "--units cm or --units mm"], []),
    # 8 units read as metres: 8 m; cm would be graspable, as would x0.015.
    (
        "trimesh_cylinder.stl",
        {"units": "m"},
        ["8 m across", "--units cm (8 cm) or --scale 0.015"],
        [],
    ),
    ("trimesh_cylinder.stl", {"units": "mm"}, ["8 mm across", "less than", "--scale 15"], []),
    (
        "trimesh_20mm_cube.stl",
        {"units": "mm"},
        ["2 cm across", "--units cm (20 cm) or --scale 6"],
        [],
    ),
    ("bullet_banana.obj", {"scale": 10.0}, ["2.28 m across", "--scale 0.53"], ["--units"]),
    # Open meshes: the size and the holes are reported together, then the holes alone.
    ("bullet_sphere8.obj", {}, ["--scale 0.12", "24 open", "add --repair"], []),
    ("bullet_sphere8.obj", {"scale": 0.1}, ["not watertight: 24 open", "pass --repair"], []),
    ("trimesh_monkey.glb", {}, ["2.73 file units", "--scale 0.044", "42 open", "--repair"], []),
    ("trimesh_teapot.stl", {}, ["not watertight: 64 open", "pass --repair"], []),
    ("trimesh_wallhole.obj", {}, ["not watertight: 24 open", "pass --repair"], []),
    ("bullet_lego.obj", {}, ["8 open (boundary) edges and 25 non-manifold edges", "--repair"], []),
]


@pytest.mark.parametrize(("name", "options", "has", "lacks"), REFUSED)
def test_real_meshes_that_are_refused_with_the_fix(name, options, has, lacks) -> None:
    msg = _error(name, **options)
    for text in has:
        assert text in msg, msg
    for text in lacks:
        assert text not in msg, msg


def test_every_suggested_fix_works() -> None:
    """The --scale an error suggests gives a 12 cm object, a suggested --units a graspable one."""
    tried = 0
    for name, options, _, _ in REFUSED:
        fixes = re.split(r"; (?:pass|say which with) ", _error(name, **options), maxsplit=1)[1]
        tries = [{**options, "units": u} for u in re.findall(r"--units (\w+)", fixes)]
        fix = re.search(r"--scale ([0-9.e-]+)", fixes)
        if fix:
            tries.append({**options, "scale": float(fix.group(1))})
        for opts in tries:
            mesh = import_mesh(FIXTURES / name, MeshImportOptions(**opts, repair=True)).mesh
            largest = mesh.extents.max()
            assert GRASPABLE_MIN_M <= largest <= GRASPABLE_MAX_M, (name, opts, largest)
            if "scale" in opts and opts["scale"] != options.get("scale"):
                assert abs(largest - 0.12) < 0.005, (name, opts, largest)
            tried += 1
    assert tried >= 15


def test_y_up_files_stand_up() -> None:
    # The teddy (y-up, 0.63 m deep in z) lies on its back read z-up; --up y stands it up.
    raw = _raw_extents("bullet_teddy_vhacd.obj")
    lying = ObjectMesh.load(FIXTURES / "bullet_teddy_vhacd.obj", scale=0.2)
    standing = ObjectMesh.load(FIXTURES / "bullet_teddy_vhacd.obj", scale=0.2, up="y")
    np.testing.assert_allclose(lying.extents[2], raw[2] * 0.2, rtol=1e-6)
    np.testing.assert_allclose(standing.extents[2], raw[1] * 0.2, rtol=1e-6)
    assert standing.extents.argmax() == 2  # taller than wide: a standing teddy
    # +z of the file (glTF's front) faces the person at -y: a rotation, not a mirror.
    np.testing.assert_allclose(standing.volume, lying.volume, rtol=1e-9)
    np.testing.assert_allclose(standing.bounds[:, 1], -lying.bounds[::-1, 2], rtol=1e-9)
    # A glTF file read z-up gets a note about its y-up convention; read y-up it does not.
    z = import_mesh(FIXTURES / "trimesh_monkey.glb", MeshImportOptions(scale=0.044, repair=True))
    y = import_mesh(
        FIXTURES / "trimesh_monkey.glb", MeshImportOptions(scale=0.044, up="y", repair=True)
    )
    assert any("y-up by specification" in n for n in z.report.notes)
    assert not any("y-up" in n for n in y.report.notes)


def test_repair_fills_the_holes_of_open_real_meshes() -> None:
    sphere = import_mesh(FIXTURES / "bullet_sphere8.obj", MeshImportOptions(scale=0.1, repair=True))
    assert sphere.report.repair.startswith("filled 2 holes (24 boundary edges), +24 faces")
    tm = sphere.mesh.trimesh
    assert tm.is_watertight and tm.is_winding_consistent
    # A 10 cm faceted sphere: volume a little under 4/3 pi r^3, centre inside, far point outside.
    assert 0.9 * (4 / 3) * np.pi * 0.05**3 < sphere.mesh.volume < (4 / 3) * np.pi * 0.05**3
    sd = sphere.mesh.signed_distance(np.array([sphere.mesh.bbox_center, [0.0, 0.0, 1.0]]))
    assert sd[0] < -0.045 and sd[1] > 0.5
    teapot = import_mesh(FIXTURES / "trimesh_teapot.stl", MeshImportOptions(repair=True))
    assert teapot.report.units == "mm"
    assert teapot.report.repair.startswith("filled 6 holes (64 boundary edges), +64 faces")
    np.testing.assert_allclose(teapot.mesh.extents.max(), 0.06317, rtol=1e-3)
    monkey = import_mesh(
        FIXTURES / "trimesh_monkey.glb", MeshImportOptions(scale=0.044, up="y", repair=True)
    )
    assert monkey.report.repair.startswith("filled 4 holes (42 boundary edges)")  # eyes, etc.
    assert monkey.mesh.trimesh.is_watertight
    # A watertight mesh passes through --repair unchanged.
    banana = import_mesh(FIXTURES / "bullet_banana.obj", MeshImportOptions(repair=True))
    plain = ObjectMesh.load(FIXTURES / "bullet_banana.obj")
    assert banana.report.repair.startswith("nothing to repair")
    np.testing.assert_array_equal(banana.mesh.vertices, plain.vertices)


def test_repair_remeshes_what_hole_filling_cannot_close() -> None:
    # wallhole.obj: a wall with a window, 24 boundary edges in two pinched loops.
    wall = import_mesh(FIXTURES / "trimesh_wallhole.obj", MeshImportOptions(repair=True))
    assert wall.report.repair.startswith("remeshed (24 open and 0 non-manifold edges)")
    tm = wall.mesh.trimesh
    assert tm.is_watertight and tm.is_winding_consistent and wall.mesh.volume > 0
    # The remeshed wall keeps the file's box (in cm) to within a grid cell (3.1 mm).
    raw = _raw_extents("trimesh_wallhole.obj") * 0.01
    np.testing.assert_allclose(wall.mesh.extents, raw, atol=0.0035)


def test_remeshing_keeps_the_shape_of_a_closed_real_mesh() -> None:
    """The remesher's output is close to its input: volume and surface distances (fuze bottle)."""
    bottle = ObjectMesh.load(FIXTURES / "trimesh_fuze.obj")
    out, pitch = _remesh(bottle.trimesh, "fuze")
    assert out.is_watertight and out.volume > 0
    np.testing.assert_allclose(out.volume, bottle.volume, rtol=0.03)
    # Points of the new surface lie on the old one to within a fraction of a cell.
    d = bottle.unsigned_distance(np.asarray(out.vertices))
    assert np.quantile(d, 0.95) < 0.5 * pitch


def test_bad_import_options_are_one_line_errors() -> None:
    for bad in ({"units": "inch"}, {"scale": -1.0}, {"scale": 0.0}, {"up": "x"}, {"repair": "yes"}):
        with pytest.raises(HoisynthError) as e:
            MeshImportOptions(**bad)
        assert "\n" not in str(e.value)


# ---------------------------------------------------------------------- CLI
def test_cli_mesh_check_diagnoses_and_repairs() -> None:
    runner = CliRunner()
    duck = str(FIXTURES / "bullet_duck_vhacd.obj")
    res = runner.invoke(app, ["mesh", "check", duck])
    assert res.exit_code == 2
    assert "--scale 0.073" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["mesh", "check", duck, "--scale", "0.073", "--up", "y"])
    assert res.exit_code == 0, res.output
    assert "ok: bullet_duck_vhacd.obj" in res.output and "up y" in res.output
    assert "extents (12.1, 8.5, 11.3) cm" in res.output  # 1.655 x 1.160 x 1.547 file units
    sphere = str(FIXTURES / "bullet_sphere8.obj")
    res = runner.invoke(app, ["mesh", "check", sphere, "--scale", "0.1"])
    assert res.exit_code == 2 and "pass --repair" in res.output
    res = runner.invoke(app, ["mesh", "check", sphere, "--scale", "0.1", "--repair"])
    assert res.exit_code == 0, res.output
    assert "repaired: filled 2 holes (24 boundary edges), +24 faces; volume 0.49" in res.output
    res = runner.invoke(app, ["mesh", "check", str(FIXTURES / "trimesh_cylinder.stl")])
    assert res.exit_code == 0 and "units cm (auto" in res.output
    res = runner.invoke(app, ["mesh", "check", sphere, "--up", "x"])
    assert res.exit_code == 2 and "unknown up axis 'x'" in res.output


def test_cli_generate_on_a_repaired_real_mesh(tmp_path) -> None:
    runner = CliRunner()
    teapot = str(FIXTURES / "trimesh_teapot.stl")
    out = tmp_path / "open"
    prompt = "The person picks up the teapot with their right hand."
    # Open: refused before any model is loaded, nothing written.
    res = runner.invoke(app, ["generate", prompt, "--object", teapot, "--out", str(out)])
    assert res.exit_code == 2 and "pass --repair" in res.output
    assert not out.exists()
    # Options are for mesh files only.
    res = runner.invoke(app, ["generate", prompt, "--object", "mug_medium", "--scale", "0.5",
                              "--out", str(out)])  # fmt: skip
    assert res.exit_code == 2 and "apply to mesh files" in res.output
    out = tmp_path / "repaired"
    args = ["generate", prompt, "--object", teapot, "--repair", "--up", "y", "--steps", "2",
            "--out", str(out), "--no-html"]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "repaired: filled 6 holes (64 boundary edges)" in res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["prompts"][0]["object"] == teapot
    data = np.load(out / "sample_00.npz", allow_pickle=False)
    verts, faces = data["object_vertices"], data["object_faces"]
    assert len(faces) == 958  # 894 faces of the file + 64 filling its 6 holes
    assert trimesh.Trimesh(verts, faces, process=False).is_watertight
    assert np.isfinite(data["hand_right_transl"]).all()
    # The object is the file read in mm, y-up: 63 x 29 x 39 mm (x, y, z).
    np.testing.assert_allclose(np.ptp(verts, axis=0), [0.06317, 0.02948, 0.03931], rtol=2e-3)
