"""MJPEG over HTTP, the way IP cameras serve video: one stream URL and one snapshot URL per camera.

    GET /                 plain-text index of the cameras and their URLs
    GET /cam/<id>.mjpg    multipart/x-mixed-replace stream of JPEG frames (what cv2.VideoCapture opens)
    GET /cam/<id>.jpg     the latest frame

Every client has its own thread and is always sent the newest frame (frames it was too slow for are
skipped), so a slow or vanished client never holds up the others or the simulator calling `update`.
"""

from __future__ import annotations

import contextlib
import logging
import re
import socket
import threading
import time
from collections.abc import Iterable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

log = logging.getLogger(__name__)

BOUNDARY = "intercept-frame"
CAM_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_PATH = re.compile(r"^/cam/([A-Za-z0-9_.-]{1,64})\.(mjpg|jpg)$")
SEND_TIMEOUT_S = 5.0  # a client that accepts no data for this long is dropped


class _Feed:
    """The latest JPEG of one camera and a condition to wait for the next."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.jpeg: bytes | None = None
        self.seq = 0


class MjpegServer:
    """A threaded HTTP server of camera streams on `host:port` (port 0 picks a free port; see `.port`)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        cameras: Iterable[str] = (),
        client_timeout_s: float = SEND_TIMEOUT_S,
    ) -> None:
        """Configure (optionally listing `cameras` so their URLs answer before the first frame); nothing
        listens until `start()`. A client that sends or takes nothing for `client_timeout_s` is dropped."""
        self.host = host
        self.client_timeout_s = client_timeout_s
        self._requested_port = port
        self._feeds: dict[str, _Feed] = {}
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._count_lock = threading.Lock()
        self.clients = 0  # open stream connections
        self.dropped_clients = 0  # streams ended by a client error or timeout
        self.bad_requests = 0
        for cam_id in cameras:
            self.add_camera(cam_id)

    @property
    def port(self) -> int:
        """The port listened on (after `start()`)."""
        if self._httpd is None:
            raise RuntimeError("MjpegServer not started")
        return int(self._httpd.server_address[1])

    def url(self, cam_id: str, kind: str = "mjpg") -> str:
        """The URL of a camera's stream (`mjpg`) or snapshot (`jpg`)."""
        return f"http://{self.host}:{self.port}/cam/{cam_id}.{kind}"

    def start(self) -> MjpegServer:
        """Bind and serve on a background thread."""
        if self._httpd is not None:
            return self
        handler = type("Handler", (_Handler,), {"mjpeg": self, "timeout": self.client_timeout_s})
        try:
            self._httpd = ThreadingHTTPServer((self.host, self._requested_port), handler)
        except OSError as exc:
            raise OSError(
                exc.errno, f"cameras: cannot listen on {self.host}:{self._requested_port}: {exc.strerror}"
            ) from exc
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, kwargs={"poll_interval": 0.05}, name="mjpeg-server", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and end every stream (returns within about 0.1 s; stream threads end on their own)."""
        self._stopping.set()
        with self._lock:
            feeds = list(self._feeds.values())
        for feed in feeds:
            with feed.cond:
                feed.cond.notify_all()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def add_camera(self, cam_id: str) -> None:
        """List a camera (before its first frame); its stream waits for frames."""
        if not CAM_ID.match(cam_id):
            raise ValueError(f"camera id {cam_id!r}: use letters, digits, '_', '-', '.' (at most 64)")
        with self._lock:
            self._feeds.setdefault(cam_id, _Feed())

    def update(self, cam_id: str, jpeg_bytes: bytes) -> None:
        """Publish a camera's newest JPEG frame (never blocks on clients)."""
        feed = self._feeds.get(cam_id)
        if feed is None:
            self.add_camera(cam_id)
            feed = self._feeds[cam_id]
        with feed.cond:
            feed.jpeg = bytes(jpeg_bytes)
            feed.seq += 1
            feed.cond.notify_all()

    def cameras(self) -> list[str]:
        """The camera ids served."""
        with self._lock:
            return sorted(self._feeds)

    def _count(self, name: str, delta: int = 1) -> None:
        with self._count_lock:
            setattr(self, name, getattr(self, name) + delta)

    def _feed(self, cam_id: str) -> _Feed | None:
        with self._lock:
            return self._feeds.get(cam_id)


class _Handler(BaseHTTPRequestHandler):
    mjpeg: MjpegServer
    protocol_version = "HTTP/1.0"
    default_request_version = "HTTP/1.0"  # answer even a malformed request line with a status line
    timeout = (
        SEND_TIMEOUT_S  # socket timeout from the start: a client that never finishes its request is dropped
    )
    server_version = "intercept-sim-mjpeg/1"

    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base class's name
        log.debug("mjpeg %s: " + format, self.client_address[0], *args)

    def send_error(self, code, message=None, explain=None) -> None:
        """Count and answer malformed requests (the base class calls this for a bad request line too)."""
        if code == 400:
            self.mjpeg._count("bad_requests")
        with contextlib.suppress(OSError):
            super().send_error(code, message, explain)

    def do_HEAD(self) -> None:
        self._respond(body=False)

    def do_GET(self) -> None:
        self._respond(body=True)

    def _plain(self, code: int, text: str, body: bool) -> None:
        data = text.encode()
        self.send_response(code)
        self.send_header("Content-Type", "text/plain; charset=utf-8")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        if body:
            self.wfile.write(data)

    def _respond(self, body: bool) -> None:
        try:
            path = self.path.split("?", 1)[0]
            if path in ("/", "/index.txt"):
                lines = [f"{c}  /cam/{c}.mjpg  /cam/{c}.jpg" for c in self.mjpeg.cameras()]
                self._plain(200, "cameras\n" + "".join(line + "\n" for line in lines), body)
                return
            m = _PATH.match(path)
            feed = self.mjpeg._feed(m.group(1)) if m else None
            if feed is None:
                self._plain(404, f"no such camera or path: {path[:80]}\n", body)
                return
            if m.group(2) == "jpg":
                self._snapshot(feed, body)
            else:
                self._stream(feed, body)
        except (OSError, ValueError):
            pass  # the client went away or sent something unusable; nothing to answer

    def _snapshot(self, feed: _Feed, body: bool) -> None:
        with feed.cond:
            if feed.jpeg is None:
                feed.cond.wait(timeout=2.0)
            jpeg = feed.jpeg
        if jpeg is None:
            self._plain(503, "no frame yet\n", body)
            return
        self.send_response(200)
        self.send_header("Content-Type", "image/jpeg")
        self.send_header("Content-Length", str(len(jpeg)))
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        if body:
            self.wfile.write(jpeg)

    def _stream(self, feed: _Feed, body: bool) -> None:
        server = self.mjpeg
        self.send_response(200)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-cache, private")
        self.send_header("Pragma", "no-cache")
        self.end_headers()
        if not body:
            return
        # Small send buffer: a slow client then blocks its own thread early instead of queueing stale frames.
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 256 * 1024)
        server._count("clients")
        last_seq = 0
        try:
            while not server._stopping.is_set():
                with feed.cond:
                    if feed.seq == last_seq:
                        feed.cond.wait(timeout=0.5)
                    if feed.seq == last_seq or feed.jpeg is None:
                        continue
                    jpeg, last_seq = feed.jpeg, feed.seq
                head = (
                    f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n"
                    f"X-Timestamp: {time.time():.6f}\r\n\r\n"
                ).encode()
                self.wfile.write(head + jpeg + b"\r\n")
                self.wfile.flush()
        except OSError:
            server._count("dropped_clients")
        finally:
            server._count("clients", -1)
