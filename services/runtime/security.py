"""The security profile of a bus connection: mutual TLS off loopback, insecure only on loopback.

A process (service, CLI or router) whose endpoints leave the host must use TLS with certificates (mutual TLS;
the router's access control then knows who it is). Without TLS it refuses to start, unless the operator passes
the explicit escape hatch (`intercept --insecure ...` or INTERCEPT_INSECURE=1), and then it warns loudly. On
loopback it runs without TLS and says so in one line.
"""

from __future__ import annotations

import ipaddress
import logging
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from services.runtime.errors import UserError

log = logging.getLogger("intercept.security")

SECURE_PROTOCOLS = ("tls", "quic")
CA_FILE = "ca.crt"


class InsecureError(UserError, RuntimeError):
    """A non-loopback endpoint without TLS, and no explicit `--insecure`."""


@dataclass(frozen=True)
class TlsFiles:
    """A process's TLS material: the deployment CA and this identity's certificate and key."""

    root_ca: Path
    cert: Path
    key: Path

    @classmethod
    def in_dir(cls, tls_dir: Path, identity: str) -> TlsFiles:
        """The files of `identity` in a directory written by `intercept deploy certs`."""
        d = Path(tls_dir)
        return cls(d / CA_FILE, d / f"{identity}.crt", d / f"{identity}.key")

    def missing(self) -> list[Path]:
        """The files that do not exist."""
        return [p for p in (self.root_ca, self.cert, self.key) if not p.is_file()]

    def connect_json(self) -> dict:
        """`transport/link/tls` for a client: present our certificate, verify the router's name."""
        return {
            "root_ca_certificate": str(self.root_ca),
            "connect_private_key": str(self.key),
            "connect_certificate": str(self.cert),
            "enable_mtls": True,
            "verify_name_on_connect": True,
        }

    def router_json(self) -> dict:
        """`transport/link/tls` for a router: listen with mutual TLS and connect to other routers likewise."""
        return {
            **self.connect_json(),
            "listen_private_key": str(self.key),
            "listen_certificate": str(self.cert),
        }


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of a zenoh endpoint such as `tls/10.0.0.2:7447#iface=eth0` or `tcp/[::1]:7447`."""
    protocol, _, rest = endpoint.partition("/")
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if address.startswith("["):
        return protocol, address[1 : address.find("]")]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return protocol, host


def is_loopback(endpoint: str) -> bool:
    """Whether an endpoint stays on this host (127.0.0.0/8, ::1, localhost, a unix socket)."""
    protocol, host = endpoint_host(endpoint)
    if protocol.startswith("unixsock"):
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: assume it leaves the host


def check_transport(
    what: str, endpoints: Iterable[str], tls_configured: bool, insecure_ok: bool, identity: str | None = None
) -> str:
    """Decide whether `what` may start with these endpoints; returns the one line it logged.

    Raises InsecureError for a plain endpoint off loopback (unless `insecure_ok`)."""
    level, line = transport_mode(what, endpoints, tls_configured, insecure_ok, identity)
    log.log(level, line)
    return line


def transport_mode(
    what: str, endpoints: Iterable[str], tls_configured: bool, insecure_ok: bool, identity: str | None = None
) -> tuple[int, str]:
    """`check_transport` without the logging: (the logging level, the line) to log once the process runs.

    Raises InsecureError for a plain endpoint off loopback (unless `insecure_ok`)."""
    endpoints = list(endpoints)
    plain = [e for e in endpoints if endpoint_host(e)[0] not in SECURE_PROTOCOLS or not tls_configured]
    exposed = [e for e in plain if not is_loopback(e)]
    if exposed and not insecure_ok:
        raise InsecureError(
            f"{what}: refusing to start: {', '.join(exposed)} leaves this host without TLS. Use tls/ endpoints "
            "with certificates from `intercept deploy certs` (INTERCEPT_TLS_DIR), or pass --insecure "
            "(INTERCEPT_INSECURE=1) to accept an unauthenticated, unencrypted bus."
        )
    if exposed:
        line = (
            f"{what}: INSECURE: {', '.join(exposed)} leaves this host WITHOUT TLS or access control "
            "(--insecure given); anyone on the network can read and command the robots"
        )
        return logging.WARNING, line
    if plain:
        return (
            logging.INFO,
            f"{what}: insecure mode (loopback only: {', '.join(plain)}; no TLS, no access control)",
        )
    who = f" as {identity}" if identity else ""
    return logging.INFO, f"{what}: secure mode: mutual TLS{who} on {', '.join(endpoints) or '(no endpoint)'}"


def insecure_from_env() -> bool:
    """Whether INTERCEPT_INSECURE (set by `intercept --insecure`) allows plain TCP off loopback."""
    import os

    return os.environ.get("INTERCEPT_INSECURE", "").strip().lower() in ("1", "true", "yes", "on")


def check_router_config(cfg, insecure_ok: bool) -> str:  # cfg: zenoh.Config
    """`check_transport` for a router: its listeners need a certificate and mutual TLS, its outgoing links a
    client certificate; off loopback it also warns when access control is off. Returns the lines logged."""
    modes = router_modes(cfg, insecure_ok)
    for level, line in modes:
        log.log(level, line)
    return "; ".join(line for _level, line in modes)


def router_modes(cfg, insecure_ok: bool) -> list[tuple[int, str]]:  # cfg: zenoh.Config
    """`check_router_config` without the logging: the (level, line) pairs to log once the router runs.
    Raises InsecureError as `check_transport` does."""
    import json

    def get(path: str):
        raw = cfg.get_json(path)
        return json.loads(raw) if raw else None

    tls = get("transport/link/tls") or {}
    listen = get("listen/endpoints") or []
    connect = get("connect/endpoints") or []
    if isinstance(listen, dict):  # per-mode form {router: [...], ...}
        listen = listen.get("router", [])
    if isinstance(connect, dict):
        connect = connect.get("router", [])
    listen_ok = bool(
        tls.get("listen_certificate") and tls.get("enable_mtls") and tls.get("root_ca_certificate")
    )
    connect_ok = bool(tls.get("connect_certificate") and tls.get("root_ca_certificate"))
    modes = [transport_mode("router listen", listen, listen_ok, insecure_ok)]
    if connect:
        modes.append(transport_mode("router connect", connect, connect_ok, insecure_ok))
    acl = get("access_control") or {}
    exposed = [e for e in [*listen, *connect] if not is_loopback(e)]
    if exposed and not acl.get("enabled"):
        modes.append(
            (
                logging.WARNING,
                f"router: access control is OFF on {exposed}: every authenticated client may do anything",
            )
        )
    return modes
