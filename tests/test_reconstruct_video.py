"""Reconstruction from video: the explicit-camera renderer, the metric lift of hand landmarks,
the side clean-up, the recording folder, and the MediaPipe landmarker end to end."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from hoisynth import hands
from hoisynth.cli import app
from hoisynth.hands.openhand import openhand_pose
from hoisynth.reconstruct.fit import PALM_KEYPOINTS, kabsch
from hoisynth.reconstruct.video import (
    Camera,
    Landmarks,
    VideoError,
    fix_sides,
    hand_size_of,
    landmark_palm_offsets,
    lift_landmarks,
    load_video_recording,
    look_at,
    model_hand_size,
    rest_keypoints,
)
from hoisynth.viz.render import RenderError, render_with_camera

if TYPE_CHECKING:
    from hoisynth.hands.base import HandModel

torch.set_num_threads(1)

W, H = 320, 240


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return hands.create("openhand", flat_hand_mean=True)


def _camera(
    eye: tuple[float, float, float] = (0.0, -0.4, 0.5),
    target: tuple[float, float, float] = (0.0, 0.0, 0.05),
    f: float = 300.0,
) -> Camera:
    k = np.array([[f, 0.0, W / 2 + 3.0], [0.0, f * 1.02, H / 2 - 5.0], [0.0, 0.0, 1.0]])
    return Camera(k, look_at(eye, target), W, H)


def test_render_with_camera_puts_a_sphere_where_the_camera_projects_it() -> None:
    cam = _camera()
    centre = np.array([[0.04, 0.03, 0.02]])
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.01)
    img = render_with_camera([(ball.vertices + centre, ball.faces, (0.2, 0.3, 0.9))],
                             cam.intrinsics, cam.world_to_camera[0], width=W, height=H,
                             background=(1.0, 1.0, 1.0))  # fmt: skip
    ys, xs = np.nonzero((img != 255).any(-1))
    # pixel (i, j) spans [i, i+1): its centre is i + 0.5
    got = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
    want = cam.project(centre[None])[0, 0]
    assert np.abs(got - want).max() < 0.3, (got, want)
    # the disc's area: radius f r / depth (a small sphere far away)
    depth = cam.to_camera(centre[None])[0, 0, 2]
    r_px = cam.intrinsics[0, 0] * 0.01 / depth
    assert abs(len(xs) / (np.pi * r_px**2 * 1.02) - 1) < 0.08
    # a static background image is drawn behind the meshes
    bg = np.zeros((H, W, 3), np.uint8)
    img2 = render_with_camera([(ball.vertices + centre, ball.faces, (0.2, 0.3, 0.9))],
                              cam.intrinsics, cam.world_to_camera[0], width=W, height=H,
                              background=bg)  # fmt: skip
    assert (img2[0, 0] == 0).all() and (img2[ys, xs] == img[ys, xs]).all()
    with pytest.raises(RenderError, match="rotation"):
        render_with_camera([], cam.intrinsics, np.diag([1.0, 1.0, -1.0, 1.0]), width=W, height=H)


def _gt_hand(hand: HandModel, T: int = 12) -> np.ndarray:
    """A right hand moving over the table and closing, (T, 21, 3) keypoints."""
    t = np.linspace(0, 1, T)[:, None]
    go = Rotation.from_euler("xyz", np.c_[0.3 * t, -0.4 + 0.8 * t, 0.2 * t]).as_rotvec()
    hp = np.outer(0.2 + 0.6 * t[:, 0], openhand_pose("fist"))
    tr = np.c_[0.05 - 0.1 * t, 0.05 * t, 0.08 + 0.05 * t]
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        out = hand(f32(go), f32(hp), f32(tr), side="right", keypoints_only=True)
    return out.joints.double().numpy()


def _synthetic_landmarks(cam: Camera, gt: np.ndarray, offset_deg: float, size: float,
                         pixel_noise: float = 0.0, seed: int = 0) -> Landmarks:  # fmt: skip
    """What a perfect landmarker would give: the projected keypoints and, as world landmarks,
    the keypoints in camera axes about their centre, turned by ``offset_deg`` about x and
    scaled to a hand of total bone length ``size`` (MediaPipe's are neither)."""
    rng = np.random.default_rng(seed)
    T = len(gt)
    lm = Landmarks.empty(T)
    q = cam.to_camera(gt)
    r = Rotation.from_euler("x", offset_deg, degrees=True).as_matrix()
    local = (q - q.mean(1, keepdims=True)) @ r.T
    local *= size / hand_size_of(local)[:, None, None]
    lm.image["right"] = cam.project(gt) + rng.normal(0, pixel_noise, (T, 21, 2))
    lm.world["right"] = local
    lm.score["right"] = np.full(T, 0.9)
    return lm


def test_lift_recovers_metric_keypoints_from_exact_landmarks(hand: HandModel) -> None:
    cam = _camera()
    gt = _gt_hand(hand)
    size = float(hand_size_of(gt).mean())
    # world landmarks turned 25 deg away from the camera's axes and 15 % too small: the PnP
    # rotation and the known hand size undo both; the result is exact
    lm = _synthetic_landmarks(cam, gt, offset_deg=25.0, size=0.85 * size)
    kp, dropped = lift_landmarks(lm, cam, hand_size=size, smooth=1)
    assert not dropped and set(kp) == {"right"}
    err = np.linalg.norm(kp["right"].keypoints - gt, axis=-1)
    assert err.max() < 1e-4, err.max()
    assert (kp["right"].confidence == 0.9).all()
    # the landmarks' own orientation is right only when they are camera-aligned
    aligned = _synthetic_landmarks(cam, gt, offset_deg=0.0, size=size)
    kp2, _ = lift_landmarks(aligned, cam, hand_size=size, smooth=1, rotation="landmarks")
    assert np.linalg.norm(kp2["right"].keypoints - gt, axis=-1).max() < 1e-4
    kp3, _ = lift_landmarks(lm, cam, hand_size=size, smooth=1, rotation="landmarks")
    assert np.linalg.norm(kp3["right"].keypoints - gt, axis=-1).mean() > 0.01
    # a wrong hand size moves the hand along the rays: depth scales with it
    kp4, _ = lift_landmarks(lm, cam, hand_size=1.1 * size, smooth=1)
    depth = cam.to_camera(kp4["right"].keypoints)[..., 2].mean(1)
    true = cam.to_camera(gt)[..., 2].mean(1)
    np.testing.assert_allclose(depth / true, 1.1, rtol=0.01)
    # world landmarks whose fingers are 30 % too long (a shape the PnP depth believes): the
    # palm's centre from the model's rigid palm is still exact
    long = lm.world["right"].copy()
    palm_ids = [0, 1, 5, 9, 13, 17]
    fingers = [i for i in range(21) if i not in palm_ids]
    base = long[:, palm_ids].mean(1, keepdims=True)
    long[:, fingers] = base + 1.3 * (long[:, fingers] - base)
    distorted = Landmarks(lm.image, {"right": long, "left": lm.world["left"]}, lm.score)
    kp6, _ = lift_landmarks(distorted, cam, size, smooth=1)
    kp7, _ = lift_landmarks(distorted, cam, size, smooth=1,
                            palm={"right": rest_keypoints(hand, "right", size)})  # fmt: skip
    centre = {n: np.linalg.norm(k["right"].keypoints[:, palm_ids].mean(1)
                                - gt[:, palm_ids].mean(1), axis=-1)
              for n, k in (("shape", kp6), ("palm", kp7))}  # fmt: skip
    assert centre["palm"].max() < 1e-3 and centre["shape"].mean() > 0.01, centre
    # world landmarks whose wrist sits 3 cm off in depth (as MediaPipe's do on rendered hands,
    # its image landmark right): the model's rigid palm, posed on the image, puts the wrist
    # and the other palm keypoints where they are; the fingers follow their bases
    off = lm.world["right"].copy()
    off[:, 0, 2] += 0.03
    shifted = Landmarks(lm.image, {"right": off, "left": lm.world["left"]}, lm.score)
    palm = {"right": rest_keypoints(hand, "right", size)}
    wrist = {n: np.linalg.norm(lift_landmarks(shifted, cam, size, smooth=1, palm=pm)[0]["right"]
                               .keypoints[:, palm_ids] - gt[:, palm_ids], axis=-1).max(1)
             for n, pm in (("shape", None), ("palm", palm))}  # fmt: skip
    assert wrist["palm"].max() < 1e-3 and wrist["shape"].mean() > 0.01, wrist
    # 2 px landmark noise: a few mm laterally, more in depth; the running median helps
    noisy = _synthetic_landmarks(cam, gt, offset_deg=25.0, size=size, pixel_noise=2.0)
    e = {s: np.linalg.norm(lift_landmarks(noisy, cam, size, smooth=s)[0]["right"].keypoints - gt,
                           axis=-1).mean() for s in (1, 5)}  # fmt: skip
    assert e[5] < e[1] < 0.03, e


def test_palm_landmark_offsets_are_undone_by_the_lift(hand: HandModel) -> None:
    """Image landmarks of the palm that sit off the model's joints (as MediaPipe's do on
    rendered OpenHand hands: the wrist toward the fingers, the palm smaller): posed with the
    offsets, the lifted palm is the model's, exactly; without them it is too far."""
    cam = _camera()
    gt = _gt_hand(hand)
    size = float(hand_size_of(gt).mean())
    rest = rest_keypoints(hand, "right", size)
    off = landmark_palm_offsets(hand, "right", size)
    assert off.shape == (6, 3) and 0.004 < np.abs(off).max() < 0.01
    # mirrored for the left hand, scaled with the hand, zeros for a model not measured
    np.testing.assert_allclose(landmark_palm_offsets(hand, "left", size), off * [-1, 1, 1])
    np.testing.assert_allclose(landmark_palm_offsets(hand, "right", 2 * size), 2 * off)
    assert size == pytest.approx(model_hand_size(hand), rel=1e-3)
    other = type("Other", (), {"name": "mano"})()
    assert not landmark_palm_offsets(other, "right").any()  # type: ignore[arg-type]
    ids = list(PALM_KEYPOINTS)
    lm = _synthetic_landmarks(cam, gt, offset_deg=10.0, size=size)
    marked = gt.copy()
    for t in range(len(gt)):  # the offsets turned with the hand
        r = kabsch(rest[ids] - rest[ids].mean(0), gt[t, ids] - gt[t, ids].mean(0))
        marked[t, ids] = gt[t, ids] + off @ r.T
    lm.image["right"][:, ids] = cam.project(marked)[:, ids]
    palm = {"right": rest}
    err = {}
    for name, po in (("with", {"right": off}), ("without", None)):
        kp = lift_landmarks(lm, cam, size, smooth=1, palm=palm, palm_offsets=po)[0]["right"]
        q, g = cam.to_camera(kp.keypoints[:, ids]), cam.to_camera(gt[:, ids])
        err[name] = (np.abs(q - g).max(), (q[..., 2] - g[..., 2]).mean())
    assert err["with"][0] < 1e-3, err
    assert err["without"][1] > 0.005, err  # the smaller-looking palm is put too far away


def test_missing_frames_sides_and_stray_detections(hand: HandModel) -> None:
    cam = _camera()
    gt = _gt_hand(hand)
    size = float(hand_size_of(gt).mean())
    lm = _synthetic_landmarks(cam, gt, 0.0, size)
    lm.score["right"][3] = 0.0  # not found in frame 3
    lm.image["right"][3] = np.nan
    lm.world["right"][3] = np.nan
    # frames 6-7 labelled "left" (a handedness flip), frame 9 a stray left detection far away
    for t in (6, 7):
        for key in ("image", "world", "score"):
            d = getattr(lm, key)
            d["left"][t], d["right"][t] = d["right"][t].copy(), np.nan if key != "score" else 0.0
    lm.image["left"][9], lm.world["left"][9], lm.score["left"][9] = (
        lm.image["right"][9] + 150.0, lm.world["right"][9], 0.5)  # fmt: skip
    assert fix_sides(lm) == 2
    assert (lm.score["right"][[6, 7]] > 0).all() and lm.score["left"][9] == 0.5
    kp, dropped = lift_landmarks(lm, cam, size, smooth=1)
    assert set(kp) == {"right"} and "left" in dropped  # found in 1 of 12 frames
    k = kp["right"]
    assert np.isnan(k.keypoints[3]).all() and (k.confidence[3] == 0).all()
    ok = np.arange(12) != 3
    assert np.linalg.norm(k.keypoints[ok] - gt[ok], axis=-1).max() < 1e-4


def _write_recording(root: Path, hand: HandModel, frames: int = 2, **change: object) -> Path:
    cam = _camera()
    (root / "frames").mkdir(parents=True)
    for t in range(frames):
        from hoisynth.viz.render import save_png

        save_png(np.full((H, W, 3), 255, np.uint8), root / "frames" / f"{t:03d}.png")
    meta = {"fps": 20.0, **cam.to_json(), "object_initial_transl": [0.0, 0.0, 0.03],
            "object_initial_orient": [0.0, 0.0, 0.0], "text": "a box"}  # fmt: skip
    meta.update(change)
    meta = {k: v for k, v in meta.items() if v is not None}
    (root / "recording.json").write_text(json.dumps(meta))
    return root


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"fps": -1}, "fps"),
        ({"intrinsics": [[1, 0], [0, 1]]}, "intrinsics"),
        ({"world_to_camera": np.diag([1.0, 1.0, -1.0, 1.0]).tolist()}, "rotation"),
        ({"world_to_camera": [np.eye(4).tolist()] * 3}, "3 extrinsics for 2 frames"),
        ({"object_initial_transl": None}, "object_initial_transl is missing"),
        ({"object_mesh": "nothere.obj"}, "object_mesh"),
        ({"hand_size": 0}, "hand_size"),
    ],
)
def test_bad_recordings_are_refused_in_one_line(
    tmp_path: Path, hand: HandModel, change: dict[str, object], message: str
) -> None:
    root = _write_recording(tmp_path / "rec", hand, **change)
    with pytest.raises(VideoError, match=message) as err:
        load_video_recording(root)
    assert "\n" not in str(err.value)


def test_cli_video_end_to_end_with_the_landmarker(tmp_path: Path, hand: HandModel) -> None:
    """Rendered frames of a hand seen by a known camera -> MediaPipe -> lifted 3D keypoints,
    through ``data reconstruct --video``. Measured here: 2D landmarks 5-11 px from the true
    keypoints' projections, the lifted hand's shape (centred) 14-24 mm and its position 3 mm
    across the view but 6-15 % off in depth (world MPJPE 67 mm; docs/reconstruction.md)."""
    from hoisynth.reconstruct.video import detect_landmarks, recording_tracks
    from hoisynth.viz.render import save_png

    T = 4
    gt_pose = _gt_hand(hand, T)
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    t = np.linspace(0, 1, T)[:, None]
    go = Rotation.from_euler("xyz", np.c_[0.3 * t, -0.4 + 0.8 * t, 0.2 * t]).as_rotvec()
    hp = np.outer(0.2 + 0.6 * t[:, 0], openhand_pose("fist"))
    tr = np.c_[0.05 - 0.1 * t, 0.05 * t, 0.08 + 0.05 * t]
    with torch.no_grad():
        out = hand(f32(go), f32(hp), f32(tr), side="right")
    verts, faces = out.vertices.double().numpy(), out.faces.numpy()
    np.testing.assert_allclose(out.joints.double().numpy(), gt_pose, atol=1e-6)
    cam = Camera(np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
                 look_at((0.0, -0.3, 0.45), (0.0, 0.0, 0.1)), 640, 480)  # fmt: skip
    root = tmp_path / "videos" / "rec_a"
    (root / "frames").mkdir(parents=True)
    for i in range(T):
        img = render_with_camera([(verts[i], faces, (0.93, 0.75, 0.65))], cam.intrinsics,
                                 cam.world_to_camera[0], width=640, height=480,
                                 background=(0.35, 0.4, 0.45))  # fmt: skip
        save_png(img, root / "frames" / f"{i:03d}.png")
    box = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    box.export(root / "box.obj")
    meta = {"fps": 20.0, **cam.to_json(), "object_initial_transl": [0.2, 0.2, 0.03],
            "object_initial_orient": [0, 0, 0], "object_mesh": "box.obj", "text": "a hand"}  # fmt: skip
    (root / "recording.json").write_text(json.dumps(meta))
    rec = load_video_recording(root)
    lm = detect_landmarks(rec.frames(), rec.fps, len(rec.frame_files))
    assert (lm.score["right"] > 0).mean() >= 3 / 4 and not (lm.score["left"] > 0).any()
    found = lm.score["right"] > 0
    err_2d = np.linalg.norm(lm.image["right"][found] - cam.project(gt_pose)[found], axis=-1)
    assert np.median(err_2d) < 12.0, np.median(err_2d)
    tracks, _ = recording_tracks(rec, lm, hand)
    k = tracks.hands["right"].keypoints[found]
    g = gt_pose[found]
    centred = np.linalg.norm(
        (k - k.mean(1, keepdims=True)) - (g - g.mean(1, keepdims=True)), axis=-1
    )
    assert centred.mean() < 0.03, centred.mean()
    q_k, q_g = cam.to_camera(k).mean(1), cam.to_camera(g).mean(1)
    across = np.linalg.norm(q_k[:, :2] / q_k[:, 2:] - q_g[:, :2] / q_g[:, 2:], axis=-1) * q_g[:, 2]
    assert np.median(across) < 0.01, across
    assert np.abs(q_k[:, 2] / q_g[:, 2] - 1).mean() < 0.25  # depth: the weak point
    assert np.linalg.norm(k - g, axis=-1).mean() < 0.1
    # the command (frames without a hand: reported, not an error; the back end after the lift
    # is the tracks path's, tests/test_reconstruct.py)
    blank = tmp_path / "videos2" / "rec_b"
    (blank / "frames").mkdir(parents=True)
    for i in range(2):
        save_png(np.full((480, 640, 3), 90, np.uint8), blank / "frames" / f"{i:03d}.png")
    (blank / "recording.json").write_text(json.dumps({**meta, "object_mesh": None}))
    out_dir = tmp_path / "out"
    res = CliRunner().invoke(app, ["data", "reconstruct", "--video", str(tmp_path / "videos2"),
                                   "--out", str(out_dir), "--object", str(root / "box.obj")])  # fmt: skip
    assert res.exit_code == 0, res.output
    report = json.loads((out_dir / "report.json").read_text())
    assert [r["name"] for r in report] == ["rec_b"] and not report[0]["accepted"]
    assert "rec_b: rejected: video rec_b: no hand found in enough frames" in res.output
    assert json.loads((out_dir / "index.json").read_text())["source"] == "reconstruct"
    # bad input: one line, exit 2, nothing written
    res = CliRunner().invoke(app, ["data", "reconstruct", "--video", str(tmp_path / "nothing"),
                                   "--out", str(tmp_path / "out2")])  # fmt: skip
    assert res.exit_code == 2 and "is not a folder" in res.output
    assert not (tmp_path / "out2").exists()
    res = CliRunner().invoke(app, ["data", "reconstruct", "--out", str(tmp_path / "out3")])
    assert res.exit_code == 2 and "exactly one of --tracks" in res.output


def test_bench_camera_and_table() -> None:
    from types import SimpleNamespace

    from hoisynth.reconstruct.video_bench import VideoBenchRow, bench_camera, format_video_table

    seq = SimpleNamespace(object_transl=np.array([[0.1, 0.05, 0.0]]))
    cam = bench_camera(seq)
    target = np.array([[[0.1, 0.05, 0.08]]])
    np.testing.assert_allclose(cam.project(target)[0, 0], [320.0, 240.0], atol=1e-9)
    eye = -cam.world_to_camera[0, :3, :3].T @ cam.world_to_camera[0, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(eye - target[0, 0]), 0.7)
    np.testing.assert_allclose(np.degrees(np.arcsin((eye - target[0, 0])[2] / 0.7)), 55.0)
    row = dict(side="right", frames=10, found=1.0, error_2d_px=2.0, mpjpe_lift=20.0,
               mpjpe_fit=18.0, mpjpe_fit_root=25.0, filled=0.0, mpjpe_filled=np.nan,
               object_err_held_cm=1.0, accepted=True,
               reason="", ms_per_frame=100.0)  # fmt: skip
    rows = [VideoBenchRow(name="a", grasp_err=1.0, release_err=5.0, **row),
            VideoBenchRow(name="b", grasp_err=4.0, release_err=0.0,
                          **{**row, "mpjpe_fit": 30.0, "filled": 0.3, "mpjpe_filled": 60.0}),
            VideoBenchRow(name="c", grasp_err=np.inf, release_err=np.inf, **row)]  # fmt: skip
    last = format_video_table(rows).splitlines()[-1]
    assert "| 22.0 |" in last and "33% within +-3 | 33% within +-3" in last and "3/3" in last
    assert "| 10%, 60.0 |" in last  # filled frames: mean share, MPJPE where there are any
