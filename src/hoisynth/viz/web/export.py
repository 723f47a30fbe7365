"""Assemble the viewer page: one self-contained offline HTML file, or the page a server serves.

The template ``static/viewer.html`` has three markers. :func:`render_page` fills them either
inline (``<style>``, ``<script>`` and the JSON payload in the file itself, for
:func:`export_html`) or with same-origin references (``viewer.css``, ``viewer.js``,
``payload.json``, for :mod:`hoisynth.viz.web.server`). Nothing refers to another host.
"""

from __future__ import annotations

import html
import os
from collections.abc import Sequence
from functools import lru_cache
from importlib import resources
from pathlib import Path

from hoisynth._io import atomic_write_text
from hoisynth.errors import ViewerError
from hoisynth.hands.base import HandModel
from hoisynth.viz.web.payload import (
    CONTACT_THRESHOLD_M,
    SequenceInput,
    build_payload,
    payload_to_json,
)

__all__ = ["HTML_SUFFIXES", "export_html", "read_static", "render_page"]

HTML_SUFFIXES = (".html", ".htm")
_MARK_STYLE = "<!--HOISYNTH:STYLE-->"
_MARK_SCRIPT = "<!--HOISYNTH:SCRIPT-->"
_MARK_PAYLOAD = "<!--HOISYNTH:PAYLOAD-->"
_MARK_TITLE = "__HOISYNTH_TITLE__"


@lru_cache(maxsize=8)
def read_static(name: str) -> str:
    """Text of a packaged page file (``viewer.html``, ``viewer.js``, ``viewer.css``)."""
    try:
        return (resources.files("hoisynth.viz.web") / "static" / name).read_text("utf-8")
    except FileNotFoundError:
        raise ViewerError(
            f"viewer file static/{name} is missing from the hoisynth package; reinstall hoisynth"
        ) from None


def render_page(payload_json: str | None, title: str = "hoisynth") -> str:
    """The viewer page as HTML text.

    Args:
        payload_json: the payload from :func:`~hoisynth.viz.web.payload.payload_to_json` to
            inline everything (self-contained file), or None for the served page, which loads
            ``viewer.css``, ``viewer.js`` and ``payload.json`` from its own server.
        title: shown in the tab and the top bar (HTML-escaped here).
    """
    page = read_static("viewer.html").replace(_MARK_TITLE, html.escape(str(title)))
    if payload_json is None:
        style = '<link rel="stylesheet" href="viewer.css">'
        script = '<script src="viewer.js"></script>'
        data = '<script id="hoisynth-payload" type="application/json" data-src="payload.json">'
        data += "</script>"
    else:
        css, js = read_static("viewer.css"), read_static("viewer.js")
        for name, text in (("viewer.css", css), ("viewer.js", js), ("payload", payload_json)):
            # Either would end the element early; payload_to_json escapes every '<'.
            if "</style" in text.lower() or "</script" in text.lower():
                raise ViewerError(f"{name} contains a closing tag and cannot be inlined; fix it")
        style = f"<style>\n{css}</style>"
        script = f"<script>\n{js}</script>"
        data = f'<script id="hoisynth-payload" type="application/json">{payload_json}</script>'
    # Payload before the script: the script reads it synchronously when it runs.
    return (
        page.replace(_MARK_STYLE, style).replace(_MARK_PAYLOAD, data).replace(_MARK_SCRIPT, script)
    )


def _check_out_path(out_path: str | os.PathLike[str]) -> Path:
    path = Path(out_path)
    if path.suffix.lower() not in HTML_SUFFIXES:
        raise ViewerError(f"output {str(path)!r} does not end in .html; name it e.g. page.html")
    if path.is_dir():
        raise ViewerError(f"output {str(path)!r} is a folder; give a file name such as page.html")
    return path


def export_html(
    seqs: SequenceInput | Sequence[SequenceInput],
    out_path: str | os.PathLike[str],
    hand_model: HandModel | None = None,
    title: str | None = None,
    *,
    labels: Sequence[str] | None = None,
    roles: Sequence[str] | None = None,
    layout: str = "side",
    contact_threshold: float = CONTACT_THRESHOLD_M,
) -> Path:
    """Write one self-contained HTML file that plays ``seqs`` offline in a browser.

    All JavaScript, CSS and data are inline; the file is written atomically. Arguments after
    ``title`` are those of :func:`~hoisynth.viz.web.payload.build_payload`.

    Args:
        seqs: one or several sequences or ``.npz`` paths.
        out_path: the ``.html`` file to write (folders are created).
        hand_model: hand model for posing (default OpenHand for OpenHand sequences).
        title: page title (default: the object names).

    Returns:
        The written path.
    """
    path = _check_out_path(out_path)
    payload = build_payload(
        seqs,
        hand_model,
        labels=labels,
        roles=roles,
        title=title,
        layout=layout,
        contact_threshold=contact_threshold,
    )
    atomic_write_text(path, render_page(payload_to_json(payload), payload["title"]))
    return path
