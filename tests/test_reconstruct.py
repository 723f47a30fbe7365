"""Reconstruction from tracks: fit, transitions, carry, alignment, loader, CLI."""

from __future__ import annotations

import json
from collections.abc import Callable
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
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.geometry.sdf_grid import SDFGrid
from hoisynth.hands.openhand import openhand_pose
from hoisynth.reconstruct.align import AlignConfig, align_grasp
from hoisynth.reconstruct.carry import carry_object
from hoisynth.reconstruct.fit import FitConfig, fit_hand
from hoisynth.reconstruct.layouts import LAYOUTS, get_layout, to_hoisynth
from hoisynth.reconstruct.tracks import (
    HandKeypoints,
    TrackFormatError,
    TrackSequence,
    load_tracks,
)
from hoisynth.reconstruct.transitions import detect_grasp, detect_release

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from hoisynth.hands.base import HandModel

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def hand() -> HandModel:
    return hands.create("openhand", flat_hand_mean=True)


def _pose(
    hand: HandModel, go: ArrayLike, hp: ArrayLike, tr: ArrayLike, side: str = "right"
) -> np.ndarray:
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    with torch.no_grad():
        return hand(t(go), t(hp), t(tr), side=side, keypoints_only=True).joints.double().numpy()


def test_fit_recovers_known_pose_from_clean_keypoints(hand) -> None:
    rng = np.random.default_rng(0)
    T = 4
    go = Rotation.random(T, random_state=1).as_rotvec()
    hp = np.stack([openhand_pose(n) for n in ("fist", "flat", "fist", "flat")])[:T]
    hp = hp * rng.uniform(0.3, 0.7, (T, 1))
    tr = rng.normal(0, 0.2, (T, 3))
    kp = _pose(hand, go, hp, tr)
    # 60 steps: 1.0 mm (200: 0.2 mm); the bound stays 2 mm
    free = dict(residual=True, w_mahalanobis=0.0)  # the library poses leave the PCA span
    fit = fit_hand(hand, "right", HandKeypoints(kp, np.ones(kp.shape[:2])),
                   FitConfig(steps=60, w_acceleration=0.0, w_velocity=0.0, **free))  # fmt: skip
    mpjpe = np.linalg.norm(fit.joints - kp, axis=-1).mean()
    assert mpjpe < 0.002, mpjpe
    # same inputs, same fit
    quick = [fit_hand(hand, "right", HandKeypoints(kp, np.ones(kp.shape[:2])), FitConfig(steps=5))
             for _ in range(2)]  # fmt: skip
    np.testing.assert_array_equal(quick[0].joints, quick[1].joints)


def _approach(
    T: int = 60, stop: int = 30, fps: float = 20.0, still: int = 4
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """A wrist that reaches (minimum jerk) and stops at frame ``stop``, stays still ``still``
    frames while the fingers close, then lifts; it turns 40 deg about z on the way in. The tips'
    distance to the object is what is left of the reach (plus 4 mm of contact)."""
    t = np.arange(T)
    u = np.clip(t / stop, 0, 1)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    lift = np.clip((t - stop - still) / (T - stop - still), 0, 1)
    pos = np.stack(
        [0.3 * (1 - s), np.zeros(T), 0.1 + 0.2 * (10 * lift**3 - 15 * lift**4 + 6 * lift**5)], 1
    )
    turn = np.clip((t - (stop - 10)) / 10, 0, 1)
    rot = Rotation.from_rotvec(np.outer(np.radians(40) * turn, [0, 0, 1])).as_matrix()
    tips = np.tile((0.004 + 0.3 * (1 - s))[:, None], (1, 5))
    return pos, rot, fps, tips


def test_grasp_detected_at_the_known_transition() -> None:
    pos, rot, fps, tips = _approach()
    g = detect_grasp(pos, rot, tips, fps)
    assert g is not None and abs(g - 30) <= 2, g  # the issue's +-2 frames
    from hoisynth.reconstruct.transitions import TransitionConfig

    strict = TransitionConfig(require_orientation=True)
    assert detect_grasp(pos, rot, tips, fps, strict) is not None
    assert detect_grasp(pos, np.tile(np.eye(3), (60, 1, 1)), tips, fps, strict) is None
    # the paper's speed minimum alone lands later on the still phase
    paper = detect_grasp(pos, rot, tips, fps, TransitionConfig(method="paper"))
    assert paper is not None and paper > g


def test_grasp_accepts_a_two_finger_pinch() -> None:
    pos, rot, fps, tips = _approach()
    tips[:, 2:] = 0.07  # only the thumb and index touch
    g = detect_grasp(pos, rot, tips, fps)
    assert g is not None and abs(g - 30) <= 2, g  # the issue's +-2 frames
    from hoisynth.reconstruct.transitions import TransitionConfig

    assert detect_grasp(pos, rot, tips, fps, TransitionConfig(method="paper")) is None


def test_proximity_gate_rejects_a_sequence_without_grasp() -> None:
    pos, rot, fps, _ = _approach()
    far = np.full((60, 5), 0.08)  # the hand pauses, but never near the object
    assert detect_grasp(pos, rot, far, fps) is None
    thumb_off = np.full((60, 5), 0.004)
    thumb_off[:, 0] = 0.1  # fingers near, thumb away: no grasp either
    assert detect_grasp(pos, rot, thumb_off, fps) is None


def test_video_thumb_gate_allows_the_video_thumb_error() -> None:
    """Keypoints lifted from video: the thumb tip may sit 6-10 cm off at a grasp whose other
    tips touch (MediaPipe's thumb); the video settings' wider thumb gate finds that grasp, the
    tracks' 5 cm gate does not, and a thumb farther than the video gate still shuts it."""
    from hoisynth.reconstruct.pipeline import ReconstructConfig

    pos, rot, fps, tips = _approach()
    base = ReconstructConfig(support_tolerance=0.03)
    video = base.for_video()
    assert video.transitions.thumb_gate == base.video_thumb_gate == 0.10
    assert video.support_tolerance == 0.03 and video.fit == base.fit  # nothing else changes
    assert base.transitions.thumb_gate == 0.05
    tips[:, 0] = np.maximum(tips[:, 0], 0.08)
    assert detect_grasp(pos, rot, tips, fps, base.transitions) is None
    g = detect_grasp(pos, rot, tips, fps, video.transitions)
    assert g is not None and abs(g - 30) <= 2, g
    tips[:, 0] = np.maximum(tips[:, 0], 0.15)
    assert detect_grasp(pos, rot, tips, fps, video.transitions) is None


def test_release_when_the_hand_opens() -> None:
    T, fps = 80, 20.0
    pos = np.zeros((T, 3))
    pos[50:, 0] = np.linspace(0, 0.3, T - 50) ** 1.5  # leaves after frame 50
    tips = np.full((T, 5), 0.003)
    tips[50:] = np.linspace(0.003, 0.1, T - 50)[:, None]
    r = detect_release(pos, tips, grasp=10, fps=fps)
    assert r is not None and abs(r - 50) <= 3
    assert detect_release(pos, np.full((T, 5), 0.003), grasp=10, fps=fps) is None


def test_object_static_then_carried_rigidly() -> None:
    T = 30
    wr = Rotation.from_rotvec(np.outer(np.linspace(0, 1, T), [0, 1, 0])).as_matrix()
    wp = np.stack([np.linspace(0, 0.3, T), np.zeros(T), np.linspace(0.1, 0.4, T)], 1)
    r0, p0 = np.eye(3), np.array([0.05, 0.0, 0.0])
    rot, pos = carry_object(
        r0, p0, T, [("right", 10, 20)], {"right": wr}, {"right": wp}, mode="wrist"
    )
    np.testing.assert_allclose(pos[:10], np.tile(p0, (10, 1)))
    np.testing.assert_allclose(rot[:10], np.tile(r0, (10, 1, 1)))
    rel = [wr[t].T @ (pos[t] - wp[t]) for t in range(10, 21)]
    np.testing.assert_allclose(rel, np.tile(rel[0], (11, 1)), atol=1e-12)
    np.testing.assert_allclose(pos[21:], np.tile(pos[20], (T - 21, 1)))


def _moving_hands(T: int, seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Two hands' (T, 21, 3) keypoints moved by one known rigid motion (R_t, d_t) per frame."""
    rng = np.random.default_rng(seed)
    base = {s: rng.normal(0, 0.04, (21, 3)) + off for s, off in
            (("right", [0.1, 0, 0.1]), ("left", [-0.1, 0, 0.1]))}  # fmt: skip
    rots = Rotation.from_rotvec(np.outer(np.linspace(0, 1.2, T), [0.3, 1.0, 0.2])).as_matrix()
    shifts = np.stack([np.linspace(0, 0.2, T), np.sin(np.linspace(0, 2, T)) * 0.1,
                       np.linspace(0, 0.3, T)], 1)  # fmt: skip
    kp = {s: np.einsum("tij,kj->tki", rots, b) + shifts[:, None] for s, b in base.items()}
    return kp, rots, shifts


def test_object_carried_by_both_hands_follows_their_common_motion() -> None:
    T = 40
    kp, rots, shifts = _moving_hands(T)
    r0, p0 = Rotation.from_rotvec([0, 0, 0.4]).as_matrix(), np.array([0.0, 0.02, 0.05])
    wr = {s: np.tile(np.eye(3), (T, 1, 1)) for s in kp}  # not used by the keypoint carry
    wp = {s: k[:, 0] for s, k in kp.items()}
    holds = [("right", 10, 30), ("left", 10, 30)]
    rot, pos = carry_object(r0, p0, T, holds, wr, wp, keypoints=kp)
    # the motion from frame 10 to t, applied to the object's pose at 10 (= the rest pose)
    for t in (10, 17, 30):
        m = rots[t] @ rots[10].T
        np.testing.assert_allclose(rot[t], m @ r0, atol=1e-9)
        np.testing.assert_allclose(pos[t], m @ (p0 - shifts[10]) + shifts[t], atol=1e-9)
    np.testing.assert_allclose(pos[:10], np.tile(p0, (10, 1)), atol=1e-12)
    np.testing.assert_allclose(pos[31:], np.tile(pos[30], (T - 31, 1)), atol=1e-12)
    # noisy keypoints: both hands together carry it more accurately than either wrist frame
    rng = np.random.default_rng(1)
    noisy = {s: k + rng.normal(0, 0.01, k.shape) for s, k in kp.items()}
    both = carry_object(r0, p0, T, holds, wr, wp, keypoints=noisy)[1]
    one = carry_object(r0, p0, T, [("right", 10, 30)], wr, wp, keypoints={
        "right": noisy["right"][:, :3]})[1]  # fmt: skip
    err = lambda q: np.linalg.norm(q[10:31] - pos[10:31], axis=1).mean()  # noqa: E731
    assert err(both) < err(one)


def test_handover_switches_the_holder_at_the_second_grasp() -> None:
    T = 50
    kp, rots, shifts = _moving_hands(T)
    # the giver (right) stops moving after its release at 30; the receiver carries on
    kp["right"][31:] = kp["right"][30]
    wr = {s: np.tile(np.eye(3), (T, 1, 1)) for s in kp}
    wp = {s: k[:, 0] for s, k in kp.items()}
    r0, p0 = np.eye(3), np.array([0.0, 0.0, 0.05])
    holds = [("right", 5, 30), ("left", 25, None)]
    rot, pos = carry_object(r0, p0, T, holds, wr, wp, keypoints=kp)
    for t in (20, 28, 45):  # one rigid motion for both hands: the object follows it throughout
        m = rots[t] @ rots[5].T
        np.testing.assert_allclose(pos[t], m @ (p0 - shifts[5]) + shifts[t], atol=1e-9)
    from hoisynth.reconstruct.carry import hold_segments

    assert [s[2] for s in hold_segments(T, holds)] == [("right",), ("left", "right"), ("left",)]


def test_release_without_visible_opening_at_the_last_supported_stop() -> None:
    T, fps = 80, 20.0
    pos = np.zeros((T, 3))
    pos[50:, 0] = np.linspace(0, 0.3, T - 50) ** 1.5  # leaves after frame 50, fingers unchanged
    closed = np.full((T, 5), 0.003)
    supported = np.zeros(T, bool)
    supported[40:51] = True  # the carried object stands on the table from 40 to 50
    r = detect_release(pos, closed, grasp=10, fps=fps, supported=supported)
    assert r is not None and abs(r - 50) <= 2, r
    assert detect_release(pos, closed, grasp=10, fps=fps) is None  # no support cue: held on


def test_alignment_reduces_penetration(hand) -> None:
    box = trimesh.creation.box(extents=(0.12, 0.12, 0.06))
    mesh = ObjectMesh(np.asarray(box.vertices), np.asarray(box.faces))
    sdf = SDFGrid.from_mesh(mesh, resolution=32, dtype=torch.float64)
    hp = np.asarray(openhand_pose("flat"))
    with torch.no_grad():
        verts = hand(torch.zeros(1, 3), torch.as_tensor(hp[None], dtype=torch.float32),
                     side="right").vertices[0].double().numpy()  # fmt: skip
    # put the box's top 6 mm above the hand's lowest point: the hand sinks into it
    centre = verts.mean(0)
    pos = np.array([centre[0], centre[1], verts[:, 2].min() - 0.03 + 0.006])
    res = align_grasp(hand, sdf, np.eye(3), pos, {"right": (np.zeros(3), hp, np.zeros(3), 1.0)},
                      AlignConfig(steps=40))  # fmt: skip
    assert res.penetration_before > 0.004
    assert res.penetration_after < 0.5 * res.penetration_before


def test_layouts_map_to_hoisynth_order() -> None:
    kp = np.arange(21)[None, :, None] * np.ones((2, 21, 3))
    np.testing.assert_array_equal(to_hoisynth(kp, get_layout("mediapipe")), kp)
    mano = to_hoisynth(np.arange(21)[None], LAYOUTS["mano"])[0]
    assert mano[1] == 13 and mano[4] == 16 and mano[5] == 1 and mano[13] == 10 and mano[17] == 7
    ark = to_hoisynth(np.arange(25)[None], LAYOUTS["arkit"])[0]
    assert list(ark[:9]) == [0, 1, 2, 3, 4, 6, 7, 8, 9] and ark[-1] == 24
    with pytest.raises(Exception, match="unknown keypoint layout"):
        get_layout("openpose")


def _track_arrays(T: int = 6) -> dict:
    return {
        "fps": np.float64(20.0),
        "keypoints_right": np.zeros((T, 21, 3)),
        "object_initial_transl": np.zeros(3),
        "object_initial_orient": np.zeros(3),
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("fps"), "fps is missing"),
        (lambda d: d.update(keypoints_right=np.zeros((6, 20, 3))), "expected \\(T, 21, 3\\)"),
        (
            lambda d: (
                d["keypoints_right"].__setitem__((2, 3, 0), np.nan),
                d.update(confidence_right=np.ones((6, 21))),
            ),
            "frame 2, keypoint 3",
        ),
        (lambda d: d.pop("object_initial_orient"), "object_initial_orient is missing"),
        (lambda d: d.pop("keypoints_right"), "both missing"),
        (lambda d: d.update(confidence_right=np.full((6, 21), 2.0)), "in \\[0, 1\\]"),
        (lambda d: d.update(layout=np.array("openpose")), "unknown keypoint layout"),
    ],
)
def test_loader_errors_are_one_line(
    tmp_path: Path, change: Callable[[dict[str, np.ndarray]], object], message: str
) -> None:
    data = _track_arrays()
    change(data)
    path = tmp_path / "t.npz"
    np.savez(path, **data)
    with pytest.raises(Exception, match=message) as info:
        load_tracks(path)
    assert "\n" not in str(info.value)


def test_loader_accepts_nan_where_confidence_is_zero(tmp_path: Path) -> None:
    data = _track_arrays()
    data["keypoints_right"][1, 5] = np.nan
    conf = np.ones((6, 21))
    conf[1, 5] = 0.0
    np.savez(tmp_path / "t.npz", confidence_right=conf, **data)
    tracks = load_tracks(tmp_path / "t.npz")
    assert tracks.hands["right"].confidence[1, 5] == 0 and not tracks.has_object_poses
    with pytest.raises(TrackFormatError, match="no such file"):
        load_tracks(tmp_path / "missing.npz")


def _grasp_tracks(hand: HandModel) -> dict[str, np.ndarray | np.float64]:
    """A right hand that comes down onto a box, holds it while lifting, lets go and leaves
    (1.5 s at 20 fps)."""
    T = 30
    fist = np.asarray(openhand_pose("flat"))
    t = np.arange(T)
    z = np.interp(t, [0, 10, 12, 20, 22, 29], [0.15, 0.0, 0.0, 0.0, 0.0, 0.15])
    x = np.interp(t, [0, 10, 22, 29], [0.2, 0.0, 0.0, 0.2])
    go = np.zeros((T, 3))
    tr = np.stack([x, np.zeros(T), z], 1)
    kp = _pose(hand, go, np.tile(fist, (T, 1)), tr)
    with torch.no_grad():
        verts = hand(torch.zeros(1, 3), torch.as_tensor(fist[None], dtype=torch.float32),
                     side="right").vertices[0].double().numpy()  # fmt: skip
    box = trimesh.creation.box(extents=(0.12, 0.12, 0.06))
    centre = verts.mean(0)
    return {
        "fps": np.float64(20.0),
        "keypoints_right": kp.astype(np.float32),
        "object_initial_transl": np.array([centre[0], centre[1], verts[:, 2].min() - 0.031]),
        "object_initial_orient": np.zeros(3),
        "object_vertices": np.asarray(box.vertices, np.float32),
        "object_faces": np.asarray(box.faces, np.int64),
        "text": np.array("The person touches the box with the right hand."),
    }


def test_cli_reconstruct_end_to_end(tmp_path: Path, hand: HandModel) -> None:
    tracks = tmp_path / "tracks"
    tracks.mkdir()
    np.savez(tracks / "rec_a.npz", **_grasp_tracks(hand))
    out = tmp_path / "out"
    res = CliRunner().invoke(
        app,
        ["data", "reconstruct", "--tracks", str(tracks), "--out", str(out), "--fit-steps", "40"],
    )
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    assert [r["name"] for r in report] == ["rec_a"]
    assert "rec_a:" in res.output
    index = json.loads((out / "index.json").read_text())
    assert index["source"] == "reconstruct"
    entry = report[0]
    assert entry["accepted"] or entry["reason"]
    if entry["accepted"]:
        from hoisynth.data.sequence import HOISequence

        seq = HOISequence.load(out / entry["file"])
        assert seq.labels["active_hands"] == "right" and "grasp_frame" in seq.labels
    # a broken track file: one line, exit 2, nothing written
    bad = tmp_path / "bad"
    bad.mkdir()
    np.savez(bad / "x.npz", fps=np.float64(20.0))
    res = CliRunner().invoke(app, ["data", "reconstruct", "--tracks", str(bad), "--out",
                                   str(tmp_path / "out2")])  # fmt: skip
    assert res.exit_code == 2 and "keypoints_right/keypoints_left" in res.output
    assert not (tmp_path / "out2").exists()


def test_contact_score_shape_change_and_contact_hypotheses() -> None:
    from hoisynth.reconstruct.align import AlignResult, contact_ok, merge_alignments
    from hoisynth.reconstruct.transitions import contact_score, hand_shape_change

    d = np.array([[0.05, -0.002, 0.004, 0.08, 0.09], [0.01, 0.03, 0.02, 0.05, 0.06]])
    np.testing.assert_allclose(contact_score(d, 2, sigma=0), [0.003, 0.015])
    tips = np.zeros((8, 5, 3))
    tips[5:, :, 0] = 0.02  # every tip moves 2 cm in the hand from frame 5 on
    change = hand_shape_change(tips, grasp=0, first=4)
    assert change[0] < 1e-3 and abs(change[-1] - 0.02) < 1e-3
    pinch = np.array([0.002, 0.004, 0.05, 0.06, 0.07])  # thumb and index only
    assert contact_ok(pinch, 0.01) and not contact_ok(pinch, 0.01, paper=True)
    no_thumb = np.array([0.04, 0.004, 0.003, 0.002, 0.05])
    assert contact_ok(no_thumb, 0.01) and not contact_ok(no_thumb, 0.01, paper=True)
    a = AlignResult(offset=np.array([0.01, 0, 0]), hypotheses_met=True, penetration_after=0.001)
    b = AlignResult(offset=np.array([0, 0.02, 0]), hypotheses_met=False, penetration_after=0.004)
    m = merge_alignments({"right": a, "left": b})
    np.testing.assert_allclose(m.offsets["left"], [0, 0.02, 0])
    np.testing.assert_allclose(m.offset, [0.005, 0.01, 0])
    assert not m.hypotheses_met and m.penetration_after == 0.004


def test_bench_fit_cache_reuses_only_fits_of_the_same_tracks(tmp_path: Path, hand) -> None:
    from dataclasses import replace

    from hoisynth.reconstruct.bench import cached_fits

    kp = _pose(hand, np.zeros((3, 3)), np.zeros((3, 45)), np.zeros((3, 3)))
    tracks = TrackSequence(fps=20.0, hands={"right": HandKeypoints(kp, np.ones(kp.shape[:2]))},
                           object_initial_transl=np.zeros(3), object_initial_orient=np.zeros(3))  # fmt: skip
    cfg, path = FitConfig(steps=3), tmp_path / "fits" / "000_10mm.npz"
    first = cached_fits(path, tracks, hand, cfg)["right"]
    again = cached_fits(path, tracks, hand, cfg)["right"]  # read back, not refitted
    for name in ("global_orient", "hand_pose", "transl", "joints", "error", "valid"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert again.scale == first.scale
    moved = replace(tracks, hands={"right": HandKeypoints(kp + 0.05, np.ones(kp.shape[:2]))})
    refit = cached_fits(path, moved, hand, cfg)["right"]  # other keypoints: fitted anew
    assert np.abs(refit.joints - first.joints).max() > 0.04
    longer = cached_fits(path, moved, hand, FitConfig(steps=4))["right"]  # other settings too
    assert not np.array_equal(longer.joints, refit.joints)


def test_smoothing_lag_matches_a_smoothed_stop() -> None:
    """Known answers: the speed minimum of a Gaussian-smoothed path (sigma 2 frames, sampled
    100x finer) that slows with slope `before` along z and leaves along x with slope 1."""
    from scipy.ndimage import gaussian_filter1d

    from hoisynth.reconstruct.transitions import smoothing_lag

    t = np.arange(-2000, 2000) / 100.0
    for before, lag in ((1.0, 0), (0.5, 1), (0.3, 1), (0.2, 2), (0.05, 2)):
        v = np.zeros((len(t), 3))
        v[t < 0, 2], v[t >= 0, 0] = before * t[t < 0], t[t >= 0]
        smoothed = np.linalg.norm(gaussian_filter1d(v, 200.0, axis=0, mode="nearest"), axis=1)
        assert round(-t[np.argmin(smoothed)]) == lag or before == 0.05  # 2.9 frames: capped
        assert smoothing_lag(before, 1.0, 2.0) == lag, before


def test_release_after_a_slow_set_down_and_a_fast_pull_back() -> None:
    """The object is set down over 10 frames (on the table at frame 50), the hand opens and
    pulls back 6 cm in 5 frames: the smoothed speed's minimum is at 48."""
    from hoisynth.reconstruct.transitions import TransitionConfig

    T, fps = 90, 20.0
    u = lambda x: np.clip(x, 0, 1) ** 3 * (10 - 15 * np.clip(x, 0, 1) + 6 * np.clip(x, 0, 1) ** 2)  # noqa: E731
    f = np.arange(T)
    pos = np.zeros((T, 3))
    pos[:, 2] = 0.03 * (1 - u((f - 40) / 10))
    pos[:, 0] = -0.06 * u((f - 50) / 5)
    tips = np.full((T, 5), 0.003)
    tips[50:] += np.linspace(0, 0.1, T - 50)[:, None]
    assert detect_release(pos, tips, grasp=10, fps=fps) == 50
    assert detect_release(pos, tips, 10, fps, TransitionConfig(release_debias=False)) == 49
    closed = np.full((T, 5), 0.003)  # never visibly opens: the last stop on the table
    supported = np.zeros(T, bool)
    supported[45:53] = True
    assert detect_release(pos, closed, grasp=10, fps=fps, supported=supported) == 50


def _carry_tracks(hand: HandModel, gap: tuple[int, int]) -> tuple[TrackSequence, ObjectMesh]:
    """A pinching right hand, palm down, comes down onto a box (still at 12-16), lifts it,
    carries it 30 cm sideways at a steady speed (22-44), sets it down (52), lets go and leaves
    (3 s at 20 fps); frames gap[0]..gap[1] are not observed (out of view: NaN, confidence 0)."""
    T = 60
    pinch = np.asarray(openhand_pose("pinch"))
    t = np.arange(T)
    x = np.interp(t, [0, 12, 22, 44, 59], [0.2, 0.0, 0.0, -0.3, -0.3])
    z = np.interp(t, [0, 12, 16, 22, 44, 52, 54, 59], [0.15, 0, 0, 0.15, 0.15, 0, 0, 0.15])
    down = np.tile([-np.pi / 2, 0.0, 0.0], (T, 1))  # the palm (+y in the hand) faces down
    kp = _pose(hand, down, np.tile(pinch, (T, 1)), np.stack([x, 0 * t, z], 1))
    tips = kp[12, [4, 8, 12, 16, 20]]  # the box's top 1 mm under the lowest tip, at rest
    box = trimesh.creation.box(extents=(0.3, 0.3, 0.06))
    conf = np.ones(kp.shape[:2])
    kp[gap[0] : gap[1] + 1], conf[gap[0] : gap[1] + 1] = np.nan, 0.0
    tracks = TrackSequence(
        fps=20.0, hands={"right": HandKeypoints(kp, conf)},
        object_initial_transl=np.array([*tips[:, :2].mean(0), tips[:, 2].min() - 0.031]),
        object_initial_orient=np.zeros(3), name="carry",
    )  # fmt: skip
    return tracks, ObjectMesh(np.asarray(box.vertices), np.asarray(box.faces))


def test_hand_out_of_view_for_30_percent_in_one_gap_is_filled(hand: HandModel) -> None:
    from hoisynth.reconstruct.pipeline import FilterConfig, ReconstructConfig, reconstruct

    tracks, mesh = _carry_tracks(hand, (24, 41))  # 18 of 60 frames, while carrying
    truth = _carry_tracks(hand, (0, -1))[0].hands["right"].keypoints
    free = FitConfig(steps=40, residual=True, w_mahalanobis=0.0)  # pinch leaves the PCA span
    cfg = ReconstructConfig(fit=free, sdf_resolution=32)
    rec = reconstruct(tracks, mesh, hand, cfg)
    assert rec.accepted, rec.reason
    assert rec.sequence.metadata["filled_frames"] == {"right": [[24, 41]]}
    fit = rec.fits["right"]
    np.testing.assert_array_equal(np.flatnonzero(fit.filled), np.arange(24, 42))
    # the filled frames follow the carry (steady, straight here): within 1 cm of the truth
    assert np.linalg.norm(fit.joints[24:42] - truth[24:42], axis=-1).mean() < 0.01
    grasp = next(g for s, g, _ in rec.holds if s == "right")
    assert abs(grasp - 12) <= 2, grasp
    # the object is carried through the gap: it ends up where the hand set it down
    assert abs(rec.sequence.object_transl[-1][0] - (tracks.object_initial_transl[0] - 0.3)) < 0.02
    # a gap longer than the limit rejects the recording, naming the gap
    short = ReconstructConfig(fit=cfg.fit, sdf_resolution=32, filters=FilterConfig(max_gap_s=0.5))
    rej = reconstruct(tracks, mesh, hand, short, fits=rec.fits)
    assert not rej.accepted and "unobserved for 0.9 s in one gap" in rej.reason


def test_pass_giver_released_when_its_tips_leave_the_receivers_object() -> None:
    """A giver lifts the object to the meeting point, holds still while the receiver grasps
    (54), lets go at 60 and pulls back 8 cm in 4 frames; its fingertips' distance to the object
    the receiver carries rises from 60 (with 2 mm noise). The last stop of the wrist lands 4-5
    frames early (the smoothed speed rises before the pull-back); the pass rule does not."""
    T, fps, release = 90, 20.0, 60
    u = lambda x: np.clip(x, 0, 1) ** 3 * (10 - 15 * np.clip(x, 0, 1) + 6 * np.clip(x, 0, 1) ** 2)  # noqa: E731
    f = np.arange(T)
    pos = np.stack([0.3 * (1 - u(f / 20)), -0.08 * u((f - release) / 4),
                    0.2 * u((f - 25) / 15)], 1)  # fmt: skip
    tips = np.full((T, 5), 0.006) + np.random.default_rng(0).normal(0, 0.002, (T, 5))
    tips[release:] += (0.08 * u((f[release:] - release) / 4))[:, None]
    r = detect_release(pos, tips, grasp=20, fps=fps, handover_from=54)
    assert r is not None and abs(r - release) <= 2, r
    stop = detect_release(pos, tips, grasp=20, fps=fps)  # the giver's own stop rule
    assert stop is not None and stop < release - 2, stop


def test_fit_in_the_models_pca_space_with_a_prior_toward_its_distribution(hand) -> None:
    from hoisynth.reconstruct.fit import pca_variance

    rng = np.random.default_rng(0)
    T = 4
    hp = np.stack([openhand_pose(n) for n in ("fist", "flat", "pinch", "relaxed")]) * 0.6
    kp = _pose(hand, np.zeros((T, 3)), hp, np.zeros((T, 3))) + rng.normal(0, 0.01, (T, 21, 3))
    track = HandKeypoints(kp, np.ones(kp.shape[:2]))
    comps = np.asarray(hand.model_data("right").pca_components[:24], np.float64)
    var = pca_variance(hand, "right")
    assert var.shape == (24,) and (np.diff(var) <= 1e-9).all()  # ordered by variance
    out = {}
    for name, cfg in (("free", FitConfig(steps=15, residual=True, w_mahalanobis=0.0)),
                      ("pca", FitConfig(steps=15, residual=False, w_mahalanobis=0.0)),
                      ("prior", FitConfig(steps=15))):  # the default: PCA space + the prior  # fmt: skip
        pose = fit_hand(hand, "right", track, cfg).hand_pose
        coef = pose @ np.linalg.pinv(comps)
        out[name] = (
            np.linalg.norm(pose - coef @ comps, axis=1).max(),
            (coef**2 / var).sum(1).mean(),
        )
    assert out["free"][0] > 1e-3 and out["pca"][0] < 1e-6, out  # the residual leaves the span
    assert out["prior"][1] < 0.8 * out["pca"][1], out  # pulled toward the model's distribution
