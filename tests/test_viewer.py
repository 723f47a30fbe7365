"""Web viewer without a browser: payload round trip, contacts, the HTML file, the server, errors."""

from __future__ import annotations

import json
import re
import socket
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from hoisynth.data.sequence import HandTrack, HOISequence
from hoisynth.errors import HoisynthError, MissingAssetError, ViewerError
from hoisynth.viz.web import (
    ViewerServer,
    build_payload,
    decode_payload,
    export_html,
    payload_to_json,
    serve,
    start_server,
)
from hoisynth.viz.web.payload import MIN_STEP_M, contact_flags

sys.path.insert(0, str(Path(__file__).parent / "browser"))
from viewer_scene import hand_model, reach_sequence


@pytest.fixture(scope="module")
def seq() -> HOISequence:
    return reach_sequence(num_frames=12, gap=-0.002)


@pytest.fixture(scope="module")
def payload(seq: HOISequence) -> dict:
    return build_payload(seq, hand_model(), title="test")


def _fetch(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=5) as resp:
            return resp.status, resp.read(), resp.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, b"", ""


def _inline_payload(text: str) -> str:
    m = re.search(
        r'<script id="hoisynth-payload" type="application/json">(.*?)</script>', text, re.S
    )
    assert m is not None
    return m.group(1)


def _box_sequence(half: np.ndarray, frames: int = 3) -> HOISequence:
    box = trimesh.creation.box(extents=2 * half)
    return HOISequence(
        fps=30.0,
        object_name="box",
        object_transl=np.zeros((frames, 3)),
        object_orient=np.zeros((frames, 3)),
        hands={"right": HandTrack.absent(frames)},
        object_vertices=np.asarray(box.vertices),
        object_faces=np.asarray(box.faces),
    )


# ------------------------------------------------------------------------------- payload


def test_round_trip_hand_vertices_within_a_tenth_of_a_millimetre(
    seq: HOISequence, payload: dict
) -> None:
    (dec,) = decode_payload(payload_to_json(payload))
    with torch.no_grad():
        outs = seq.hand_outputs(hand_model())
    assert set(dec.hand_vertices) == {"right", "left"}
    for side, out in outs.items():
        ref = out.vertices.double().numpy()
        got = dec.hand_vertices[side]
        assert got.shape == ref.shape == (12, ref.shape[1], 3)
        assert np.abs(got - ref).max() < 1e-4
        np.testing.assert_array_equal(dec.hand_faces[side], out.faces.numpy())
    np.testing.assert_array_equal(dec.object_vertices, seq.object_vertices)
    np.testing.assert_array_equal(dec.object_faces, seq.object_faces)
    np.testing.assert_allclose(dec.object_rotation, seq.object_rotations(), atol=1e-7)
    np.testing.assert_array_equal(dec.object_translation, seq.object_transl)
    assert dec.fps == 30.0 and dec.num_frames == 12
    assert dec.texts["simple"] == seq.texts["simple"] and dec.labels == seq.labels


def test_quantisation_error_bound_over_a_wide_range() -> None:
    # Hand vertices spread over 4 m: step = 4 / 65535 m, error <= step / 2 (< 0.1 mm).
    from hoisynth.viz.web.payload import _decode_vertices, _encode_vertices

    rng = np.random.default_rng(0)
    verts = rng.uniform(-2.0, 2.0, size=(7, 50, 3))
    verts[:, :, 2] = rng.uniform(0, 1e-3, size=(7, 50))  # tiny range: the minimum step applies
    enc = _encode_vertices(verts)
    err = np.abs(_decode_vertices(enc) - verts)
    assert err[..., :2].max() <= 4.0 / 65535 / 2 + 1e-7
    assert err[..., 2].max() <= MIN_STEP_M / 2 + 1e-7
    assert err.max() < 1e-4


def test_contacts_match_exact_distances(seq: HOISequence, payload: dict) -> None:
    from hoisynth.geometry.mesh import ObjectMesh

    (dec,) = decode_payload(payload)
    mesh = ObjectMesh.from_trimesh(seq.object_mesh_trimesh())
    with torch.no_grad():
        outs = seq.hand_outputs(hand_model())
    rot = seq.object_rotations()
    total = np.zeros(seq.num_frames, dtype=int)
    for side, out in outs.items():
        v = out.vertices.double().numpy() - seq.object_transl[:, None, :]
        local = np.einsum("tji,tvj->tvi", rot, v)
        exact = mesh.signed_distance(local) < 0.005
        # Vertices exactly at the threshold may flip with float32 rounding: ignore a 10 um shell.
        d = mesh.signed_distance(local)
        sure = np.abs(d - 0.005) > 1e-5
        np.testing.assert_array_equal(dec.contacts[side][sure], exact[sure])
        total += dec.contacts[side].sum(axis=1)
    assert total[0] == 0  # far away at the start
    assert total[-1] > 20  # pressed against the object at the end
    assert dec.contacts["left"].sum() == 0  # the resting left hand never touches


def test_contact_flags_against_closed_form_box_distance() -> None:
    half = np.array([0.04, 0.03, 0.05])
    box_seq = _box_sequence(half)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(20000, 3)) * (half + 0.02)
    q = np.abs(pts) - half
    exact = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    flags = contact_flags(pts, box_seq, threshold=0.005)
    sure = np.abs(exact - 0.005) > 1e-6
    np.testing.assert_array_equal(flags[sure], (exact < 0.005)[sure])
    assert 1000 < flags.sum() < 19000  # both outcomes are well represented


def test_roles_labels_and_order(seq: HOISequence) -> None:
    gen = seq.take(np.arange(6))
    gen.metadata = {"role": "generated"}
    gt = seq.take(np.arange(6))
    gt.metadata = {"role": "ground_truth"}
    p = build_payload([gen, gt], hand_model())
    assert [s["role"] for s in p["sequences"]] == ["ground_truth", "generated"]
    assert [s["label"] for s in p["sequences"]] == ["ground truth", "generated"]
    p2 = build_payload([gt, gen], hand_model(), labels=["a", "b"], roles=["sequence"] * 2)
    assert [s["label"] for s in p2["sequences"]] == ["a", "b"]


def test_200_frame_two_hand_page_is_small(tmp_path: Path) -> None:
    long = reach_sequence(num_frames=200, gap=-0.002)
    rng = np.random.default_rng(0)
    for track in long.hands.values():  # jitter like an unpolished generated motion
        track.hand_pose = track.hand_pose + rng.normal(0, 0.02, track.hand_pose.shape)
        track.transl = track.transl + rng.normal(0, 5e-4, track.transl.shape)
    out = export_html(long, tmp_path / "long.html", hand_model())
    assert out.stat().st_size < 6_000_000
    (dec,) = decode_payload(_inline_payload(out.read_text()))
    assert dec.hand_vertices["right"].shape[0] == 200 and len(dec.hand_vertices) == 2


# ------------------------------------------------------------------------------- HTML file


def test_exported_html_is_self_contained(seq: HOISequence, tmp_path: Path) -> None:
    seq2 = seq.take(np.arange(12))
    seq2.texts = {"simple": ["</script><script>alert(1)</script> <!-- x"]}
    out = export_html([seq, seq2], tmp_path / "sub" / "page.html", hand_model(), title="a<b>")
    text = out.read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text
    assert not re.search(r"<script[^>]*\bsrc=", text)
    assert "<link" not in text and "@import" not in text
    assert text.count("</script>") == 2  # payload and viewer script: the texts injected nothing
    assert "<title>a&lt;b&gt;</title>" in text
    (d1, d2) = decode_payload(_inline_payload(text))
    assert d2.texts["simple"] == seq2.texts["simple"]
    assert "window.hoisynthViewer" in text
    assert [p.name for p in out.parent.iterdir()] == ["page.html"]  # no temp files left


def test_failed_export_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(ViewerError):
        export_html([], tmp_path / "empty.html")
    assert not (tmp_path / "empty.html").exists()


# ------------------------------------------------------------------------------- server


def test_server_binds_loopback_and_serves(seq: HOISequence) -> None:
    server = start_server([seq], port=0, hand_model=hand_model(), title="srv")
    try:
        url = server.url
        assert url.startswith("http://127.0.0.1:") and server.port > 0
        assert server._httpd.server_address[0] == "127.0.0.1"
        status, body, ctype = _fetch(url)
        assert status == 200 and ctype.startswith("text/html")
        page = body.decode()
        assert 'src="viewer.js"' in page and 'data-src="payload.json"' in page
        assert "https://" not in page and "http://" not in page
        status, body, ctype = _fetch(url + "payload.json")
        assert status == 200 and ctype == "application/json"
        (dec,) = decode_payload(body.decode())
        assert dec.num_frames == seq.num_frames
        assert _fetch(url + "viewer.js")[0] == 200 and _fetch(url + "viewer.css")[0] == 200
        assert _fetch(url + "../etc/passwd")[0] == 404
        assert _fetch(url + "nothing")[0] == 404
    finally:
        server.stop()
    server.stop()  # idempotent
    with pytest.raises(urllib.error.URLError):
        urllib.request.urlopen(url, timeout=2)


def test_serve_blocks_until_stopped(seq: HOISequence) -> None:
    stop = threading.Event()
    urls: list[str] = []
    result: list[str] = []
    thread = threading.Thread(
        target=lambda: result.append(
            serve(
                [seq], 0, block=True, on_ready=urls.append, stop_event=stop, hand_model=hand_model()
            )
        )
    )
    thread.start()
    for _ in range(200):
        if urls:
            break
        threading.Event().wait(0.05)
    assert urls and _fetch(urls[0])[0] == 200
    stop.set()
    thread.join(timeout=10)
    assert not thread.is_alive() and result == urls


def test_port_in_use_and_bad_ports() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        busy = sock.getsockname()[1]
        with pytest.raises(ViewerError, match="pick another port"):
            ViewerServer("{}", port=busy).start()
    for bad in (-1, 70000, True, "80"):
        with pytest.raises(ViewerError):
            ViewerServer("{}", port=bad)


# ------------------------------------------------------------------------------- errors


def test_bad_inputs_raise_one_line_errors(seq: HOISequence, tmp_path: Path) -> None:
    cases = [
        (lambda: build_payload([]), ViewerError),
        (lambda: build_payload([42]), ViewerError),
        (lambda: build_payload(tmp_path / "missing.npz"), HoisynthError),
        (lambda: build_payload(tmp_path), ViewerError),
        (lambda: build_payload(seq, hand_model(), labels=["a", "b"]), ViewerError),
        (lambda: build_payload(seq, hand_model(), roles=["teacher"]), ViewerError),
        (lambda: build_payload(seq, hand_model(), layout="grid"), ViewerError),
        (lambda: build_payload(seq, hand_model(), contact_threshold=-1), ViewerError),
        (lambda: export_html(seq, tmp_path / "page.txt", hand_model()), ViewerError),
        (lambda: decode_payload("not json"), ViewerError),
        (lambda: decode_payload({"format": "other"}), ViewerError),
        (lambda: start_server(seq, port=99999), ViewerError),
    ]
    (tmp_path / "dir.html").mkdir()
    cases.append((lambda: export_html(seq, tmp_path / "dir.html", hand_model()), ViewerError))
    mano = seq.take(np.arange(3))
    mano.hand_model = "mano"
    cases.append((lambda: build_payload(mano), MissingAssetError))
    for fn, kind in cases:
        with pytest.raises(kind) as info:
            fn()
        assert "\n" not in str(info.value) and str(info.value)


def test_payload_json_escapes_html(seq: HOISequence) -> None:
    p = build_payload(seq.take(np.arange(2)), hand_model())
    p["sequences"][0]["texts"]["simple"] = ["a </script> b \u2028"]
    text = payload_to_json(p)
    assert "<" not in text and "\u2028" not in text
    assert json.loads(text)["sequences"][0]["texts"]["simple"] == ["a </script> b \u2028"]


def test_sequence_without_present_hands_still_encodes() -> None:
    box_seq = _box_sequence(np.array([0.02, 0.02, 0.02]), frames=4)
    (dec,) = decode_payload(build_payload(box_seq, hand_model()))
    assert dec.hand_vertices == {} and dec.num_frames == 4
    assert dec.object_faces.shape == (12, 3)
