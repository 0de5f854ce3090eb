"""A small real HTTP MJPEG server for the grabber tests, used only while sim/mjpeg.py does not exist yet.

Same interface as the simulator's: MjpegServer(host, port).start() / .update(cam_id, jpeg) / .stop(),
serving multipart/x-mixed-replace at /cam/<id>.mjpg.
"""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

BOUNDARY = b"frame"


class MjpegServer:
    """Serves the latest JPEG per camera id as an MJPEG stream."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host, self.port = host, port
        self._frames: dict[str, bytes] = {}
        self._cond = threading.Condition()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    def update(self, cam_id: str, jpeg: bytes) -> None:
        """Publish a new JPEG for cam_id."""
        with self._cond:
            self._frames[cam_id] = jpeg
            self._cond.notify_all()

    def start(self) -> None:
        """Start serving (binds host:port; port 0 picks a free one, read back from .port)."""
        server = self
        self._stopping.clear()

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:
                pass

            def do_GET(self) -> None:
                path = self.path
                if not (path.startswith("/cam/") and path.endswith(".mjpg")):
                    self.send_error(404)
                    return
                cam = path[len("/cam/") : -len(".mjpg")]
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                last = None
                try:
                    while not server._stopping.is_set():
                        with server._cond:
                            server._cond.wait_for(
                                lambda last=last: (
                                    server._frames.get(cam) is not last or server._stopping.is_set()
                                ),
                                timeout=0.5,
                            )
                            jpeg = server._frames.get(cam)
                        if jpeg is None or jpeg is last:
                            continue
                        last = jpeg
                        self.wfile.write(
                            b"--"
                            + BOUNDARY
                            + b"\r\nContent-Type: image/jpeg\r\nContent-Length: "
                            + str(len(jpeg)).encode()
                            + b"\r\n\r\n"
                            + jpeg
                            + b"\r\n"
                        )
                        self.wfile.flush()
                except (BrokenPipeError, ConnectionResetError, OSError):
                    pass

        self._httpd = ThreadingHTTPServer((self.host, self.port), Handler)
        self._httpd.daemon_threads = True
        self.port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop serving and close open streams."""
        self._stopping.set()
        with self._cond:
            self._cond.notify_all()
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None
