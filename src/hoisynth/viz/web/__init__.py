"""Web viewer: a local page (own small WebGL renderer) that plays hand-object sequences.

- :func:`~hoisynth.viz.web.payload.build_payload`: sequences -> compact JSON payload.
- :func:`~hoisynth.viz.web.export.export_html`: one self-contained, offline HTML file.
- :func:`~hoisynth.viz.web.server.serve` / :func:`~hoisynth.viz.web.server.start_server`: a
  local HTTP server bound to 127.0.0.1.
"""

from hoisynth.viz.web.export import export_html, render_page
from hoisynth.viz.web.payload import build_payload, decode_payload, payload_to_json
from hoisynth.viz.web.server import ViewerServer, serve, start_server

__all__ = [
    "ViewerServer",
    "build_payload",
    "decode_payload",
    "export_html",
    "payload_to_json",
    "render_page",
    "serve",
    "start_server",
]
