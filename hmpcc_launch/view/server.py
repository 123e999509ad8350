"""The view's web server: the page at ``/`` and a small JSON API, on 127.0.0.1 only.

Who may read it: the URL it prints carries a per-session token (``/?token=…``, drawn when
the server starts); the page sends it back with every API request (``X-HMPCC-Token``, or
``?token=`` for a hand-made request), and an API request without it is refused (403), so
another local user's process or a web page in the browser cannot read the run.  A request
whose ``Host`` is not this server's loopback address or ``localhost`` is refused (421) whatever
it carries: a page of another origin that re-points its own name at 127.0.0.1 (DNS rebinding)
is not served.  Every response carries a
Content-Security-Policy that allows only this server's own script, styles and connections
(no inline script, no other origin), and the page writes every text it receives with
``textContent``, so a run folder's strings can never become markup or script.

The page (``static/index.html`` + ``app.js``) itself is public code.  It polls
the API; a live source answers ``/api/frame?after=SEQ`` as soon as a frame newer than SEQ exists
(a long poll, at most ``MAX_WAIT`` s), so the page always gets the latest frame and every frame
it could not draw in time is simply never sent: the viewer drops frames, the run never waits.

API (all GET, JSON):
  /api/info                     mode ("live" | "replay"), title, steps, connection state
  /api/map                      boundary, obstacles, density heat map, radii (null until known)
  /api/frame?after=SEQ          live: the latest frame once newer than SEQ ({seq, frame} | null)
  /api/frame?step=K             replay: the frame of step K
  /api/series?points=N&events=M H and E per step and the events, from those indices on
"""

from __future__ import annotations

import hmac
import json
import logging
import secrets
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

log = logging.getLogger("hmpcc.view")

MAX_WAIT = 5.0  # [s] longest long poll
SOCKET_TIMEOUT = 30.0  # [s] a connection silent this long (mid-request or idle) is closed
BACKLOG = 128  # connections the kernel queues before the server accepts them
TOKEN_HEADER = "X-HMPCC-Token"
CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data:; connect-src 'self'; base-uri 'none'; form-action 'none'; "
       "frame-ancestors 'none'")
HEADERS = {"Content-Security-Policy": CSP, "X-Content-Type-Options": "nosniff",
           "Referrer-Policy": "no-referrer", "X-Frame-Options": "DENY"}
STATIC = {  # path -> (file in static/, content type)
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/app.js": ("app.js", "text/javascript; charset=utf-8"),
}


def static_file(name: str) -> bytes:
    """A file of the page, from the installed package."""
    return resources.files("hmpcc_launch.view").joinpath("static", name).read_bytes()


def _int(query: dict, name: str, default: int) -> int:
    try:
        text = query[name][0]
        return int(text) if len(text) <= 20 else default  # no 10**4000-digit parsing
    except (KeyError, IndexError, ValueError):
        return default


class _Handler(BaseHTTPRequestHandler):
    server: ViewServer
    protocol_version = "HTTP/1.1"
    timeout = SOCKET_TIMEOUT  # the socket's timeout: a silent client does not hold a thread

    def log_message(self, format, *args):  # noqa: A002 (the stdlib's name)
        log.debug("%s %s", self.address_string(), format % args)

    def _send(self, body: bytes, ctype: str = "application/json", status=HTTPStatus.OK):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for name, value in HEADERS.items():
            self.send_header(name, value)
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self):  # noqa: N802 (the stdlib's name)
        try:
            self._route()
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page went away

    def _route(self):
        url = urlsplit(self.path)
        query = parse_qs(url.query)
        source = self.server.source
        if self.headers.get("Host", "") not in self.server.hosts:
            self._send(b"wrong Host\n", "text/plain", HTTPStatus.MISDIRECTED_REQUEST)
            return
        given = self.headers.get(TOKEN_HEADER) or (query.get("token") or [""])[0]
        if url.path.startswith("/api/") and not hmac.compare_digest(
                given.encode(), self.server.token.encode()):
            self._send(b"the view's token is missing or wrong: open the URL the view printed\n",
                       "text/plain", HTTPStatus.FORBIDDEN)
            return
        if url.path in STATIC:
            name, ctype = STATIC[url.path]
            self._send(self.server.files[name], ctype)
        elif url.path == "/api/info":
            self._send(json.dumps(source.info()).encode())
        elif url.path == "/api/map":
            self._send(source.map_json() or b"null")
        elif url.path == "/api/frame":
            if source.mode == "replay":
                body = source.frame_at(_int(query, "step", 0))
            else:
                wait = min(max(_int(query, "wait", 1), 0), MAX_WAIT)
                body = source.frame_after(_int(query, "after", 0), wait)
            self._send(body or b"null")
        elif url.path == "/api/series":
            self._send(source.series(_int(query, "points", 0), _int(query, "events", 0)))
        else:
            self._send(b"not found\n", "text/plain", HTTPStatus.NOT_FOUND)


class ViewServer(ThreadingHTTPServer):
    """Serves one source (`LiveSource` or `ReplaySource`) on 127.0.0.1:port (0: a free one)."""

    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = BACKLOG

    def __init__(self, source, port: int = 0, host: str = "127.0.0.1"):
        self.source = source
        self.files = {name: static_file(name) for name, _ in STATIC.values()}
        self.token = secrets.token_urlsafe(24)
        super().__init__((host, port), _Handler)
        port = self.server_address[1]
        self.hosts = {f"{h}:{port}" for h in (host, "localhost", "127.0.0.1", "[::1]")}
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address with this session's token (what the view prints)."""
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/?token={self.token}"

    def start(self) -> None:
        """Serve on a background thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="view-http", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.shutdown()
        self.server_close()
