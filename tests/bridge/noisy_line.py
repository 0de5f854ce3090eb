"""A noisy serial line for tests: a TCP relay that corrupts the robot's bytes on their way to the bridge."""

from __future__ import annotations

import random
import select
import socket
import threading


class NoisyLine:
    """Relays 127.0.0.1:<port> <-> upstream; while `noisy` is set, robot->client bytes get flipped bytes,
    inserted garbage (with fake `FA FB` headers) and dropped runs of bytes."""

    def __init__(self, upstream_port: int, seed: int = 0, rate: float = 0.3) -> None:
        self.upstream_port = upstream_port
        self.rng = random.Random(seed)
        self.rate = rate
        self.noisy = threading.Event()
        self.stopping = threading.Event()
        self.corruptions = 0
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(1)
        self.port = self._listener.getsockname()[1]
        self._thread = threading.Thread(target=self._run, name="noisy-line", daemon=True)

    def start(self) -> NoisyLine:
        self._thread.start()
        return self

    def stop(self) -> None:
        self.stopping.set()
        self._thread.join(timeout=2.0)
        self._listener.close()

    def _garble(self, data: bytes) -> bytes:
        if not self.noisy.is_set() or self.rng.random() > self.rate:
            return data
        self.corruptions += 1
        buf = bytearray(data)
        kind = self.rng.randrange(3)
        i = self.rng.randrange(len(buf) + 1)
        if kind == 0 and buf:  # a flipped byte
            j = min(i, len(buf) - 1)
            buf[j] ^= self.rng.randrange(1, 256)
        elif kind == 1:  # garbage, sometimes looking like a header
            junk = bytearray(self.rng.randbytes(self.rng.randrange(1, 30)))
            if self.rng.random() < 0.5:
                junk[0:0] = b"\xfa\xfb" + bytes((self.rng.randrange(256),))
            buf[i:i] = junk
        else:  # bytes lost on the line: a truncated packet
            del buf[i : i + self.rng.randrange(1, 20)]
        return bytes(buf)

    def _run(self) -> None:
        while not self.stopping.is_set():
            ready, _, _ = select.select([self._listener], [], [], 0.05)
            if not ready:
                continue
            client, _ = self._listener.accept()
            try:
                upstream = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=2.0)
            except OSError:
                client.close()
                continue
            self._relay(client, upstream)

    def _relay(self, client: socket.socket, upstream: socket.socket) -> None:
        try:
            while not self.stopping.is_set():
                ready, _, _ = select.select([client, upstream], [], [], 0.05)
                for sock in ready:
                    data = sock.recv(4096)
                    if not data:
                        return
                    if sock is upstream:
                        client.sendall(self._garble(data))
                    else:
                        upstream.sendall(data)
        except OSError:
            return
        finally:
            client.close()
            upstream.close()
