"""Contact refinement: hands pushed out of the object, pulled onto it while it moves.

Distances are checked with the exact signed distance of the mesh (libigl winding numbers), not
the grid the refinement works on.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.geometry.mesh import ObjectMesh
from hoisynth.hands.openhand import OpenHand
from hoisynth.refine import RefineConfig, refine_contacts, unsupported_frames


@pytest.fixture(scope="module")
def held_sequence(tiny_dataset):
    """A ground-truth sequence of the solid cylinder (a hollow glass would let a pushed hand
    pass into its cavity) whose object moves."""
    index = json.loads((tiny_dataset / "index.json").read_text())["sequences"]
    for rec in index:
        if rec["object"].startswith("cylinder"):
            seq = HOISequence.load(tiny_dataset / rec["file"])
            if unsupported_frames(seq).sum() > 10:
                return seq
    pytest.fail("the tiny dataset has no cylinder sequence with a moving object; check its config")


STRIDE = 3  # exact distances on every third frame keep the test fast


def _exact(seq: HOISequence, hand) -> np.ndarray:
    """(T / STRIDE,) exact minimum signed distance (m) of both hands' vertices to the object."""
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    frames = np.arange(0, seq.num_frames, STRIDE)
    rot = seq.object_rotations()[frames]
    trans = np.asarray(seq.object_transl)[frames]
    out = []
    for hand_out in seq.hand_outputs(hand, frames=frames).values():
        verts = hand_out.vertices.detach().double().numpy()
        local = np.einsum("tji,tvj->tvi", rot, verts - trans[:, None])
        out.append(mesh.signed_distance(local.reshape(-1, 3)).reshape(local.shape[:2]).min(1))
    return np.min(out, axis=0)


def _shift(seq: HOISequence, amount: float) -> HOISequence:
    """Move both hands ``amount`` metres away from (negative: toward) the object's axis."""
    hands = {}
    for side, track in seq.hands.items():
        centre = np.asarray(seq.object_transl, np.float64) + [0.0, 0.0, 0.04]
        wrist = np.asarray(track.transl, np.float64)
        direction = wrist - centre
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        hands[side] = HandTrack(
            track.global_orient,
            track.hand_pose,
            (wrist + amount * direction).astype(np.float32),
            track.betas,
            track.scale,
            track.present,
        )
    return replace(seq, hands=hands)


def test_sunk_hand_is_pushed_out(held_sequence) -> None:
    seq = held_sequence
    hand = OpenHand(flat_hand_mean=True)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    sunk = _shift(seq, -0.01)
    before = _exact(sunk, hand)
    assert before.min() < -0.005  # the test is meaningful: a hand is well inside
    out = refine_contacts(sunk, mesh, hand, int(seq.labels["grasp_frame"]))
    after = _exact(out, hand)
    cfg = RefineConfig()
    # Allowed depth plus the grid's interpolation error (~ a third of a 2 mm cell).
    assert after.min() > -(cfg.max_depth + 0.0015)
    # Only translations change; poses and the object stay.
    for side in seq.hands:
        assert np.array_equal(out.hands[side].hand_pose, sunk.hands[side].hand_pose)
    assert np.array_equal(out.object_transl, sunk.object_transl)


def test_hovering_hand_is_pulled_onto_the_moving_object(held_sequence) -> None:
    seq = held_sequence
    hand = OpenHand(flat_hand_mean=True)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    hover = _shift(seq, 0.03)
    moved = unsupported_frames(seq)[::STRIDE]
    before = _exact(hover, hand)
    assert np.mean(before[moved] > 0.005) > 0.9  # floating object before
    out = refine_contacts(hover, mesh, hand, int(seq.labels["grasp_frame"]))
    after = _exact(out, hand)
    assert np.mean(after[moved] < 0.005) > 0.9
    # Frames before the grasp (object at rest) are not pulled in.
    early = int(seq.labels["grasp_frame"]) // (2 * STRIDE)
    assert np.allclose(after[:early], before[:early], atol=1e-4)


def test_object_let_go_in_the_air_is_carried_down_and_stays(held_sequence) -> None:
    """Hands that leave while the object is up: afterwards the object is held whenever it is
    off the table or moving, and ends resting on the table."""
    from hoisynth.eval.text_following import held_while_moved

    seq = held_sequence
    hand = OpenHand(flat_hand_mean=True)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    cfg = RefineConfig()
    rot = seq.object_rotations()
    lowest = (np.asarray(seq.object_vertices) @ rot[:, 2, :].T).min(0) + seq.object_transl[:, 2]
    # A frame of the manipulation with the object in the air, early enough to carry it down.
    room = (seq.num_frames - 10 - np.arange(seq.num_frames)) * cfg.carry_speed / seq.fps
    ok = unsupported_frames(seq) & (lowest > 0.01) & (lowest < room)
    ok[: int(seq.labels["grasp_frame"]) + 5] = False
    assert ok.any()
    cut = int(np.nonzero(ok)[0][0])
    hands = {}
    for side, track in seq.hands.items():
        tr = np.asarray(track.transl, np.float64).copy()
        tr[cut:] += [0.0, -0.25, 0.2]  # both hands leave at once
        hands[side] = replace(track, transl=tr.astype(np.float32))
    dropped = replace(seq, hands=hands)
    out = refine_contacts(dropped, mesh, hand, int(seq.labels["grasp_frame"]))
    dist = {}
    from hoisynth.data.stats import hand_object_distances

    dist = hand_object_distances(out, hand, np.arange(out.num_frames))
    contact = np.any(np.stack([(np.abs(d) < 0.005).sum(1) >= 10 for d in dist.values()]), 0)
    assert held_while_moved(out, contact)
    assert not unsupported_frames(out)[-5:].any()  # resting at the end


def _exact_per_hand(seq: HOISequence, hand) -> dict[str, np.ndarray]:
    """side -> (T / STRIDE,) exact 10th-smallest |signed distance| (m) of the hand's vertices."""
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    frames = np.arange(0, seq.num_frames, STRIDE)
    rot = seq.object_rotations()[frames]
    trans = np.asarray(seq.object_transl)[frames]
    out = {}
    for side, hand_out in seq.hand_outputs(hand, frames=frames).items():
        verts = hand_out.vertices.detach().double().numpy()
        local = np.einsum("tji,tvj->tvi", rot, verts - trans[:, None])
        d = np.abs(mesh.signed_distance(local.reshape(-1, 3)).reshape(local.shape[:2]))
        out[side] = np.partition(d, 9, axis=1)[:, 9]
    return out


def test_named_holders_are_each_pulled_onto_the_object(tiny_dataset) -> None:
    """Both hands hovering: by default only the nearest is pulled in; with both as holders (a
    text naming both hands) each is."""
    index = json.loads((tiny_dataset / "index.json").read_text())["sequences"]
    rec = next(
        (r for r in index if r["object"].startswith("cylinder") and r["active_hands"] == "both"),
        None,
    )
    assert rec is not None, "the tiny dataset has no two-handed cylinder sequence; check its config"
    seq = HOISequence.load(tiny_dataset / rec["file"])
    hand = OpenHand(flat_hand_mean=True)
    hover = _shift(seq, 0.03)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh(), repair=False)
    moved = unsupported_frames(seq)[::STRIDE]
    grasp = int(seq.labels["grasp_frame"])
    before = _exact_per_hand(hover, hand)
    both_near = moved & (before["right"] < 0.045) & (before["left"] < 0.045)
    assert both_near.sum() >= 5  # the test is meaningful
    nearest_only = _exact_per_hand(refine_contacts(hover, mesh, hand, grasp), hand)
    held_by_both = _exact_per_hand(
        refine_contacts(hover, mesh, hand, grasp, holders=("right", "left")), hand
    )
    both = np.mean(
        (held_by_both["right"] < 0.005) & (held_by_both["left"] < 0.005), where=both_near
    )
    one = np.mean((nearest_only["right"] < 0.005) & (nearest_only["left"] < 0.005), where=both_near)
    assert both > 0.8 and one < 0.5, (both, one)


def test_skipping_the_points_outside_the_grid_box_changes_nothing(held_sequence, monkeypatch):
    """The refinement interpolates only the hand vertices inside its grid's box (the others are
    farther than its reach); interpolating every one gives the very same motion."""
    from hoisynth.geometry.sdf_grid import SDFGrid

    hand = OpenHand()
    mesh = ObjectMesh.from_trimesh(held_sequence.object_mesh_trimesh(), repair=False)
    seq = _shift(held_sequence, 0.012)  # hovering: pulled in on the moved frames
    fast = refine_contacts(seq, mesh, hand, grasp_frame=0)
    calls = []

    def everywhere(self, points, fill=float("inf")):
        calls.append(1)
        return self.query(points)

    monkeypatch.setattr(SDFGrid, "query_in_box", everywhere)
    slow = refine_contacts(seq, mesh, hand, grasp_frame=0)
    assert calls  # the fast path was the one replaced
    moved = max(np.abs(fast.hands[s].transl - seq.hands[s].transl).max() for s in fast.hands)
    assert moved > 1e-3  # the refinement did act
    for side in seq.present_sides:
        assert np.array_equal(fast.hands[side].transl, slow.hands[side].transl)
    assert np.array_equal(fast.object_transl, slow.object_transl)


def test_the_refined_hands_posed_vertices_are_handed_on(held_sequence) -> None:
    """``posed=`` gets the returned sequence's hand vertices (moved by the offsets, not posed
    again), which the contact track then uses instead of posing the hands itself."""
    import torch

    hand = OpenHand()
    mesh = ObjectMesh.from_trimesh(held_sequence.object_mesh_trimesh(), repair=False)
    posed: dict = {}
    out = refine_contacts(
        _shift(held_sequence, 0.012), mesh, hand, 0, RefineConfig(settle_after_release=False),
        posed=posed,
    )  # fmt: skip
    assert set(posed) == set(out.present_sides)
    with torch.inference_mode():
        again = out.hand_outputs(hand)
    for side, verts in posed.items():
        np.testing.assert_allclose(verts.numpy(), again[side].vertices.numpy(), atol=2e-6)
