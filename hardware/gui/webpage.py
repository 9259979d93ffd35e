"""The HTTP server of the operator's page: the files of ``static/`` and ``/config.json``.

Everything is served from this package (no CDN: the ground station has no internet). Only the
listed files are served; any other path is a 404. ``/config.json`` tells the page where the
rosbridge WebSocket listens; it never contains the token (the operator's URL carries it in the
fragment, which browsers do not send to servers).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

from .config import GroundStationError

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}
#: roslibjs is the official browser build of the npm package ``roslib`` 1.4.1 (``build/roslib.min.js``,
#: BSD licence in ``vendor/LICENSE-roslib``), served from here: the ground station has no internet.
#: roslib 2.x ships only ES modules whose dependencies its import map loads from a CDN.
STATIC_FILES = ("index.html", "app.js", "style.css", "icon.svg", "vendor/roslib.min.js")


def _load_static() -> dict[str, tuple[bytes, str]]:
    root = resources.files(__package__).joinpath("static")
    files: dict[str, tuple[bytes, str]] = {}
    for name in STATIC_FILES:
        f = root.joinpath(name)
        if f.is_file():
            files["/" + name] = (f.read_bytes(), _TYPES[name[name.rfind(".") :]])
    files["/"] = files["/index.html"]
    return files


class PageServer:
    """Serves the page on ``host:port`` from a daemon thread.

    Args:
        host: interface to bind.
        port: TCP port (0: a free one).
        page_config: returns the JSON of ``/config.json`` (called per request).
        timeout: idle time after which a connection is closed, s.
        backlog: connections waiting to be accepted.
    """

    def __init__(
        self,
        host: str,
        port: int,
        page_config: Callable[[], dict[str, Any]],
        *,
        timeout: float = 10.0,
        backlog: int = 128,
    ) -> None:
        files = _load_static()
        config = page_config

        class Server(ThreadingHTTPServer):
            request_queue_size = backlog  # the listen() backlog (the standard library's is 5)

        class Handler(BaseHTTPRequestHandler):
            server_version = "mpc-teleop-ground-station"
            protocol_version = "HTTP/1.1"

            def setup(self) -> None:
                # the socket timeout of each connection: an idle or slow client (a half-sent
                # request, a kept-alive connection) is closed instead of holding a thread for ever
                self.request.settimeout(timeout)
                super().setup()

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib's name
                pass  # the console belongs to the mission

            def _send(self, status: int, body: bytes, ctype: str) -> None:
                self.send_response(status)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-cache")
                self.send_header("X-Content-Type-Options", "nosniff")
                self.send_header("Referrer-Policy", "no-referrer")
                self.end_headers()
                if self.command != "HEAD":
                    self.wfile.write(body)

            def do_GET(self) -> None:  # noqa: N802 - stdlib's name
                path = self.path.split("?", 1)[0].split("#", 1)[0]
                if path == "/config.json":
                    self._send(HTTPStatus.OK, json.dumps(config()).encode(), "application/json")
                elif path in files:
                    body, ctype = files[path]
                    self._send(HTTPStatus.OK, body, ctype)
                else:
                    self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain; charset=utf-8")

            do_HEAD = do_GET  # noqa: N815

        try:
            self.httpd = Server((host, port), Handler)
        except OSError as exc:
            raise GroundStationError(f"cannot serve the page on {host}:{port}: {exc}") from exc
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        self._thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1}, name="gui-http", daemon=True
        )

    def start(self) -> int:
        self._thread.start()
        return self.port

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5.0)
