"""Render the viewer screenshots in docs/images with headless Chromium (not a test).

Builds a grasp-and-lift of a mug with the grasp synthesiser (a "ground truth" grasping the body,
a "generated" one, from another seed, at the handle), exports the viewer page and screenshots it:

- ``viewer_single.png``: one sequence, at a frame where the hand holds the mug (contacts red);
- ``viewer_compare.png``: ground truth and generated side by side.

Run from the repository root (takes a minute or two on two cores)::

    python tests/browser/make_screenshots.py --out docs/images
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from test_viewer_browser import CHROMIUM, CHROMIUM_ARGS
from viewer_scene import hand_model

from hoisynth.data.objects import builtin_object
from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.data.synth.grasp import GraspSynthesizer
from hoisynth.geometry.sdf_grid import SDFGrid
from hoisynth.hands.openhand import openhand_pose
from hoisynth.viz.web import export_html

TEXT = {
    "simple": ["pick up the mug with the right hand"],
    "detailed": ["The right hand reaches for the mug, wraps around it and lifts it off the table."],
    "grasp": [],
}


def _smooth(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def grasp_and_lift(region_index: int, grasp_type: str, seed: int, role: str) -> HOISequence:
    """A 60-frame (30 fps) approach, grasp and lift of ``mug_medium`` by the right hand."""
    obj = builtin_object("mug_medium")
    mesh = obj.to_object_mesh()
    sdf = SDFGrid.from_mesh(mesh, 64, 0.02)
    synth = GraspSynthesizer(hand_model(), openhand_pose)
    region = obj.grasp_regions[region_index]
    g = synth.synthesize(
        mesh, sdf, region, "right", np.array([0.05, -0.3, 0.1]), grasp_type, seed=seed
    )
    t = 60
    k = np.arange(t, dtype=np.float64)
    reach = _smooth(k / 24.0)  # frames 0..24: reach
    close = _smooth((k - 12.0) / 12.0)  # frames 12..24: fingers close
    lift = _smooth((k - 30.0) / 26.0)  # frames 30..56: lift and bring closer
    obj_transl = np.stack([0.0 * k, -0.06 * lift, 0.13 * lift], axis=1)
    start = g.transl - 0.11 * g.approach + np.array([0.0, 0.0, 0.03])
    r_transl = start * (1 - reach[:, None]) + g.transl * reach[:, None] + obj_transl
    r_pose = g.open_pose * (1 - close[:, None]) + g.hand_pose * close[:, None]

    # The left hand rests open, palm down, on the table to the left.
    l_pose = np.tile(openhand_pose("relaxed", "left"), (t, 1))
    l_orient = np.tile([-np.pi / 2, 0.0, 0.0], (t, 1))
    l_transl = np.tile([-0.20, -0.16, 0.035], (t, 1))
    return HOISequence(
        fps=30.0,
        object_name="mug_medium",
        object_transl=obj_transl,
        object_orient=np.zeros((t, 3)),
        hands={
            "right": HandTrack(np.tile(g.global_orient, (t, 1)), r_pose, r_transl),
            "left": HandTrack(l_orient, l_pose, l_transl),
        },
        object_vertices=np.asarray(obj.mesh.vertices),
        object_faces=np.asarray(obj.mesh.faces),
        texts=TEXT,
        labels={"action": "lift", "active_hands": "right", "object_family": "mug"},
        metadata={"role": role},
    )


def screenshot(
    html: Path, png: Path, frame: int, camera: dict | None, size: tuple[int, int]
) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": size[0], "height": size[1]})
        page.goto(html.as_uri())
        page.evaluate("window.hoisynthViewer.ready")
        page.evaluate(f"window.hoisynthViewer.setFrame({frame})")
        if camera:
            page.evaluate("c => window.hoisynthViewer.setCamera(c)", camera)
        page.wait_for_timeout(300)
        png.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(png))
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--frame", type=int, default=40)
    parser.add_argument("--cache", type=Path, help="folder to keep the synthesised sequences in")
    parser.add_argument("--azimuth", type=float, default=150.0, help="camera azimuth (degrees)")
    parser.add_argument("--elevation", type=float, default=28.0, help="camera elevation (degrees)")
    parser.add_argument("--distance", type=float, default=0.55, help="camera distance (metres)")
    args = parser.parse_args()
    seqs = []
    specs = (("gt", 1, "power", 0, "ground_truth"), ("gen", 0, "power", 1, "generated"))
    for name, region, kind, seed, role in specs:
        path = args.cache / f"{name}.npz" if args.cache else None
        if path is not None and path.is_file():
            seqs.append(HOISequence.load(path))
            continue
        seqs.append(grasp_and_lift(region, kind, seed, role))
        if path is not None:
            seqs[-1].save(path)
    gt, gen = seqs
    # Aim between the lifted mug and the resting hand.
    mug = gt.object_transl[args.frame] + gt.object_vertices.mean(axis=0)
    target = 0.6 * mug + 0.4 * np.array([-0.12, -0.12, 0.0])
    camera = {
        "azimuth": float(np.deg2rad(args.azimuth)),
        "elevation": float(np.deg2rad(args.elevation)),
        "distance": args.distance,
        "target": target.tolist(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        single = export_html(gt, Path(tmp) / "single.html", hand_model(), labels=["ground truth"])
        screenshot(single, args.out / "viewer_single.png", args.frame, camera, (1100, 700))
        both = export_html([gt, gen], Path(tmp) / "compare.html", hand_model())
        camera["distance"] = args.distance * 1.25  # narrower panels: step back a little
        screenshot(both, args.out / "viewer_compare.png", args.frame, camera, (1400, 640))
    print(f"wrote {args.out / 'viewer_single.png'} and {args.out / 'viewer_compare.png'}")


if __name__ == "__main__":
    main()
