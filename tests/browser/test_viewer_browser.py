"""End-to-end test of the web viewer in headless Chromium (Debian's ``chromium`` + Playwright).

WebGL runs on SwiftShader (CPU). The test loads the exported offline page and the served page,
and checks what a person would see: meshes drawn, frames changing with the scrubber, keys and
API, play/pause, the speed selector, red contact highlights, side-by-side and overlay views.

Without Chromium or Playwright it fails (never skips) with the command that installs them.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from viewer_scene import hand_model, reach_sequence

from hoisynth.viz.web import build_payload, decode_payload, export_html, start_server

CHROMIUM = os.environ.get("HOISYNTH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
VIEWPORT = {"width": 960, "height": 600}


def _need_browser() -> None:
    problem = None
    if not (Path(CHROMIUM).is_file() or shutil.which(CHROMIUM)):
        problem = f"Chromium not found at {CHROMIUM} (apt-get install -y chromium)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            problem = "the playwright package is not installed (pip install playwright)"
    if problem is not None:  # a missing browser is a failure, never a skip
        pytest.fail(problem)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    _need_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def scene() -> dict:
    # 30 frames at 10 fps: 3 s, long enough to time playback without wrapping around.
    seq = reach_sequence(num_frames=30, fps=10.0, gap=-0.002)
    (dec,) = decode_payload(build_payload(seq, hand_model()))
    return {"seq": seq, "dec": dec}


class Page:
    """A Playwright page on the viewer plus pixel helpers; records errors and requests."""

    def __init__(self, browser: object, url: str) -> None:
        self.page = browser.new_page(viewport=VIEWPORT)
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(url)
        self.state0 = self.page.evaluate("window.hoisynthViewer.ready")

    def js(self, expr: str, arg: object = None) -> object:
        return self.page.evaluate(expr, arg)

    def state(self) -> dict:
        return self.js("window.hoisynthViewer.state()")

    def shot(self) -> np.ndarray:
        import imageio.v3 as iio

        self.page.wait_for_function(
            "n => window.hoisynthViewer.state().drawCount > n", arg=self.state()["drawCount"] - 1
        )
        self.page.wait_for_timeout(60)  # let the compositor present the last draw
        return iio.imread(self.page.locator("#view").screenshot()).astype(np.int32)[..., :3]

    def close(self) -> None:
        self.page.close()


def _skin(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 120) & (r > g + 10) & (g > b + 10) & (r - b > 45) & (g > 0.55 * r)


def _blue(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (b > r + 40) & (b > g + 10)


def _red(img: np.ndarray) -> np.ndarray:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > 110) & (g < 0.45 * r) & (b < 0.45 * r)


def _local_only(requests: list[str]) -> bool:
    return all(u.startswith(("file://", "http://127.0.0.1:", "data:", "blob:")) for u in requests)


def _rate(page: Page) -> float:
    """Sequence seconds advanced per wall second while playing (measured inside the page)."""
    return page.js(
        """async () => {
          const v = window.hoisynthViewer;
          const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
          v.setFrame(0); v.play(); await sleep(150);
          const t0 = v.state().time, w0 = performance.now();
          await sleep(700);
          const t1 = v.state().time, w1 = performance.now();
          v.pause();
          return (t1 - t0) / ((w1 - w0) / 1000);
        }"""
    )


def test_exported_page_draws_and_its_controls_work(
    browser: object, scene: dict, tmp_path: Path
) -> None:
    seq, dec = scene["seq"], scene["dec"]
    out = export_html(seq, tmp_path / "page.html", hand_model(), title="e2e")
    p = Page(browser, out.as_uri())
    try:
        st = p.state()
        assert st["numFrames"] == 30 and st["fps"] == 10 and st["webgl"] in (1, 2)
        assert st["sequences"][0]["hands"] == ["right", "left"]

        # The canvas draws hands (skin) and the object (blue) over the background.
        img0 = p.shot()
        assert _skin(img0).sum() > 3000 and _blue(img0).sum() > 300

        # The JS decoder gives the same vertices as Python (and the hand model, within 0.1 mm).
        with torch.no_grad():
            ref = seq.hand_outputs(hand_model())["right"].vertices.double().numpy()
        for t, i in ((0, 0), (17, 1234), (29, 3000)):
            got = np.array(
                p.js("a => window.hoisynthViewer.handVertex(0, 'right', a[0], a[1])", [t, i])
            )
            np.testing.assert_allclose(got, dec.hand_vertices["right"][t, i], atol=1e-6)
            assert np.abs(got - ref[t, i]).max() < 1e-4
        for t in (0, 29):
            expect = sum(int(c[t].sum()) for c in dec.contacts.values())
            assert p.js(f"window.hoisynthViewer.contactCount(0, {t})") == expect

        # Changing the frame through the API changes the picture.
        p.js("window.hoisynthViewer.setFrame(29)")
        img1 = p.shot()
        assert (np.abs(img1 - img0).max(axis=-1) > 30).mean() > 0.005

        # The scrubber sets the frame; the counter follows; arrow keys step; space toggles.
        p.page.eval_on_selector(
            "#scrubber", "e => { e.value = '12'; e.dispatchEvent(new Event('input')); }"
        )
        assert p.state()["frame"] == 12
        assert p.page.inner_text("#frame-counter").strip() == "13 / 30"
        img12 = p.shot()
        assert (np.abs(img12 - img1).max(axis=-1) > 30).mean() > 0.002
        p.page.locator("#view").focus()
        p.page.keyboard.press("ArrowRight")
        assert p.state()["frame"] == 13
        p.page.keyboard.press("ArrowLeft")
        p.page.keyboard.press("ArrowLeft")
        assert p.state()["frame"] == 11
        p.page.keyboard.press("Space")
        assert p.state()["playing"] is True
        p.page.keyboard.press("Space")
        assert p.state()["playing"] is False

        # Play advances frames; pause stops them.
        p.page.click("#play")
        p.page.wait_for_timeout(600)
        st = p.state()
        assert st["playing"] and st["frame"] > 11
        p.page.click("#play")
        f_paused = p.state()["frame"]
        p.page.wait_for_timeout(400)
        assert p.state()["frame"] == f_paused and not p.state()["playing"]

        # The speed selector changes the playback rate.
        rates = {}
        for speed in ("0.25", "1", "2"):
            p.page.select_option("#speed", speed)
            assert p.state()["speed"] == float(speed)
            rates[speed] = _rate(p)
        for speed, rate in rates.items():
            assert 0.6 < rate / float(speed) < 1.4, rates
        assert rates["2"] / rates["0.25"] > 5, rates

        # Contacts: red where the hand touches the object, only when touching and enabled.
        counts = dec.contacts["right"].sum(axis=1)
        assert counts[0] == 0 and counts[29] > 20
        verts = dec.hand_vertices["right"][29][dec.contacts["right"][29]]
        p.js(
            "c => window.hoisynthViewer.setCamera(c)",
            {
                "azimuth": np.deg2rad(210),
                "elevation": np.deg2rad(18),
                "distance": 0.32,
                "target": verts.mean(axis=0).tolist(),
            },
        )
        p.js("window.hoisynthViewer.setFrame(29)")
        red_on = _red(p.shot()).sum()
        p.js("window.hoisynthViewer.setFrame(0)")
        red_none = _red(p.shot()).sum()
        p.js("window.hoisynthViewer.setFrame(29)")
        p.page.click("#contacts")  # the checkbox turns highlighting off
        assert p.state()["contacts"] is False
        red_off = _red(p.shot()).sum()
        assert red_on > 150 and red_none < 10 and red_off < 10, (red_on, red_none, red_off)

        assert p.errors == [] and _local_only(p.requests), (p.errors, p.requests)
    finally:
        p.close()


def test_served_page_compares_ground_truth_and_generated(browser: object, scene: dict) -> None:
    gt = scene["seq"]
    gen = reach_sequence(num_frames=20, fps=10.0, gap=0.01, pose="fist", lateral=0.03)
    server = start_server([gen, gt], roles=["generated", "ground_truth"], hand_model=hand_model())
    try:
        p = Page(browser, server.url)
        st = p.state()
        assert [s["label"] for s in st["sequences"]] == ["ground truth", "generated"]
        assert st["numFrames"] == 30 and st["layout"] == "side"
        labels = p.page.inner_text("#labels")
        assert "ground truth" in labels and "generated" in labels
        assert "reach for the cylinder" in labels

        p.js("window.hoisynthViewer.setFrame(25)")
        st = p.state()
        assert [s["frame"] for s in st["sequences"]] == [25, 19]  # the shorter one holds its end
        img = p.shot()
        w = img.shape[1]
        left, right = _skin(img[:, : w // 2]).sum(), _skin(img[:, w // 2 :]).sum()
        assert left > 1500 and right > 1500, (left, right)

        # Overlay: one viewport, the second sequence's hands tinted, a legend with swatches.
        p.page.click("#overlay")
        assert p.state()["layout"] == "overlay"
        over = p.shot()
        assert (np.abs(over - img).max(axis=-1) > 30).mean() > 0.02
        assert p.page.locator("#labels .swatch").count() == 2
        assert p.errors == [] and _local_only(p.requests), (p.errors, p.requests)
        assert any(u.endswith("/payload.json") for u in p.requests)
        p.close()
    finally:
        server.stop()
