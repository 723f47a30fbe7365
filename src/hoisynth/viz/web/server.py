"""A local HTTP server for the viewer, bound to 127.0.0.1 only.

It serves four fixed resources from memory and nothing else (no file-system access):
``/`` (the page), ``/viewer.js``, ``/viewer.css`` and ``/payload.json``. The payload is built
once when the server starts. :class:`ViewerServer` runs it on a background thread and stops
cleanly (``stop()`` or leaving the ``with`` block); :func:`serve` is the blocking form used by
``hoisynth view``.
"""

from __future__ import annotations

import errno
import threading
import webbrowser
from collections.abc import Callable, Sequence
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from hoisynth.errors import ViewerError
from hoisynth.hands.base import HandModel
from hoisynth.viz.web.export import read_static, render_page
from hoisynth.viz.web.payload import (
    CONTACT_THRESHOLD_M,
    SequenceInput,
    build_payload,
    payload_to_json,
)

__all__ = ["HOST", "ViewerServer", "serve", "start_server"]

HOST = "127.0.0.1"
"""The only address the viewer listens on: it is never reachable from other machines."""


def _check_port(port: Any) -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ViewerError(f"port {port!r} is not in 0..65535; pass 0 to let the system choose")
    return port


class _Handler(BaseHTTPRequestHandler):
    server_version = "hoisynth-viewer"
    resources: dict[str, tuple[bytes, str]] = {}

    def _send(self, head_only: bool) -> None:
        path = self.path.split("?", 1)[0].split("#", 1)[0]
        entry = self.resources.get("/" if path in ("", "/index.html") else path)
        if entry is None:
            self.send_error(HTTPStatus.NOT_FOUND, "not part of the hoisynth viewer")
            return
        body, ctype = entry
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        if not head_only:
            self.wfile.write(body)

    def do_GET(self) -> None:
        self._send(head_only=False)

    def do_HEAD(self) -> None:
        self._send(head_only=True)

    def log_message(self, format: str, *args: Any) -> None:
        """Silence per-request logging (the CLI prints the URL once)."""


class ViewerServer:
    """Serves one viewer page on ``http://127.0.0.1:PORT/`` from a background thread.

    Args:
        payload_json: the page's data (:func:`~hoisynth.viz.web.payload.payload_to_json`).
        port: TCP port; 0 lets the system pick a free one (see :attr:`port` after start).
        title: page title.
    """

    def __init__(self, payload_json: str, port: int = 0, title: str = "hoisynth") -> None:
        self._port = _check_port(port)
        self._resources = {
            "/": (render_page(None, title).encode("utf-8"), "text/html; charset=utf-8"),
            "/viewer.js": (read_static("viewer.js").encode(), "text/javascript; charset=utf-8"),
            "/viewer.css": (read_static("viewer.css").encode(), "text/css; charset=utf-8"),
            "/payload.json": (payload_json.encode("utf-8"), "application/json"),
        }
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The bound port (the requested one until started)."""
        return self._httpd.server_address[1] if self._httpd is not None else self._port

    @property
    def url(self) -> str:
        """``http://127.0.0.1:PORT/`` of the page."""
        if self._httpd is None:
            raise ViewerError("the viewer server is not running; call start() first")
        return f"http://{HOST}:{self.port}/"

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> str:
        """Bind and serve in a daemon thread; return the URL."""
        if self._httpd is not None:
            return self.url
        handler = type("ViewerHandler", (_Handler,), {"resources": self._resources})
        try:
            httpd = ThreadingHTTPServer((HOST, self._port), handler)
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                raise ViewerError(
                    f"cannot listen on {HOST}:{self._port} ({exc.strerror}); pick another port "
                    "with --port, or 0 for any free port"
                ) from None
            raise
        httpd.daemon_threads = True
        self._httpd = httpd
        self._thread = threading.Thread(
            target=httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True
        )
        self._thread.start()
        return self.url

    def stop(self) -> None:
        """Stop serving, close the socket and join the thread (safe to call twice)."""
        httpd, thread = self._httpd, self._thread
        self._httpd = self._thread = None
        if httpd is not None:
            httpd.shutdown()
            httpd.server_close()
        if thread is not None:
            thread.join(timeout=5.0)

    def wait(self, stop_event: threading.Event | None = None) -> None:
        """Block until Ctrl-C (KeyboardInterrupt) or until ``stop_event`` is set, then stop."""
        try:
            while self.running and not (stop_event is not None and stop_event.is_set()):
                if stop_event is not None:
                    stop_event.wait(timeout=0.2)
                else:
                    self._thread.join(timeout=0.5)  # type: ignore[union-attr]
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    def __enter__(self) -> ViewerServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_server(
    paths: SequenceInput | Sequence[SequenceInput],
    port: int = 0,
    *,
    hand_model: HandModel | None = None,
    title: str | None = None,
    labels: Sequence[str] | None = None,
    roles: Sequence[str] | None = None,
    layout: str = "side",
    contact_threshold: float = CONTACT_THRESHOLD_M,
) -> ViewerServer:
    """Build the payload for ``paths`` (sequences or ``.npz`` files) and start a server.

    Returns the running :class:`ViewerServer`; its ``url`` is the page, ``stop()`` ends it.
    Keyword arguments are those of :func:`~hoisynth.viz.web.payload.build_payload`.
    """
    _check_port(port)
    payload = build_payload(
        paths,
        hand_model,
        labels=labels,
        roles=roles,
        title=title,
        layout=layout,
        contact_threshold=contact_threshold,
    )
    server = ViewerServer(payload_to_json(payload), port=port, title=payload["title"])
    server.start()
    return server


def serve(
    paths: SequenceInput | Sequence[SequenceInput],
    port: int = 0,
    open_browser: bool = False,
    *,
    block: bool = True,
    on_ready: Callable[[str], None] | None = None,
    stop_event: threading.Event | None = None,
    hand_model: HandModel | None = None,
    title: str | None = None,
    labels: Sequence[str] | None = None,
    roles: Sequence[str] | None = None,
    layout: str = "side",
) -> str:
    """Serve the viewer for ``paths`` on 127.0.0.1 and return its URL.

    Args:
        paths: sequences or ``.npz`` files (several are shown side by side).
        port: TCP port, 0 for any free one.
        open_browser: open the page in the default browser once it is up.
        block: serve until Ctrl-C, then stop cleanly and return (``hoisynth view``); with False
            the server keeps running on a daemon thread until the process exits (use
            :func:`start_server` to be able to stop it).
        on_ready: called with the URL as soon as the server listens (e.g. to print it).
        stop_event: with ``block``, setting this event stops the server (as Ctrl-C does).
    """
    server = start_server(
        paths,
        port,
        hand_model=hand_model,
        title=title,
        labels=labels,
        roles=roles,
        layout=layout,
    )
    url = server.url
    try:
        if on_ready is not None:
            on_ready(url)
        if open_browser:
            webbrowser.open(url)
    except BaseException:
        server.stop()
        raise
    if block:
        server.wait(stop_event)
    return url
