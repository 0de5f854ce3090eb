"""A site: its hosts, their manifests, and each host's router config (mutual TLS, default-deny access control).

site.yaml (see deploy/sites/example/site.yaml):
    name: example
    prefix: intercept            # the bus key prefix
    ca_name: intercept-example   # the CA's common name (`intercept deploy certs`)
    tls_dir: /etc/intercept/tls  # where the certificates live on every host
    port: 7447
    hosts:
      - {name: server, address: 10.0.0.2, manifest: server.yaml}
      - {name: camera-host, address: 10.0.0.11, manifest: camera-host.yaml, connect: [server]}
    external: [alarm-siren1, operator-admin]   # identities that run outside the manifests

The identities of a site are its manifests' service instances (`<service>-<id>`) plus `external`; the routers
are `router-<host>`. Every router gets the rules of every identity, so a client may join at any router.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from schemas.keys import DEFAULT_PREFIX, Keys
from services.deploy.acl import access_control, router_identity, split_identity
from services.runtime.errors import UserError
from services.runtime.launcher import load_manifest
from services.runtime.security import TlsFiles
from services.runtime.settings_check import load_model_file

DEFAULT_PORT = 7447
LOOPBACK = "127.0.0.1"
#: Routers redial a lost link quickly (a cut cable, a rebooted host): resume within seconds.
CONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2}


class HostSpec(BaseModel):
    """One host of a site."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    address: str
    manifest: str | None = None
    connect: list[str] = Field(default_factory=list)


class Site(BaseModel):
    """A deployment across hosts."""

    model_config = ConfigDict(extra="forbid")

    name: str
    prefix: str = DEFAULT_PREFIX
    ca_name: str = "intercept-ca"
    tls_dir: str = "/etc/intercept/tls"
    port: int = DEFAULT_PORT
    hosts: list[HostSpec] = Field(min_length=1)
    external: list[str] = Field(default_factory=list)

    def host(self, name: str) -> HostSpec:
        """The host called `name`."""
        for h in self.hosts:
            if h.name == name:
                return h
        raise KeyError(
            f"site {self.name!r} has no host {name!r}; hosts: {', '.join(h.name for h in self.hosts)}"
        )


def load_site(path: str | Path) -> tuple[Site, Path]:
    """A site file and the directory its manifest paths are relative to; raises UserError (one line per
    problem, naming the file) for a site that cannot be read or names a host it does not have."""
    path = Path(path)
    site = load_model_file(path, Site, "site field")
    for h in site.hosts:
        for other in h.connect:
            try:
                site.host(other)
            except KeyError as exc:
                raise UserError(f"{path}: host {h.name}: connect: {exc.args[0]}") from None
    return site, path.parent


def manifest_identities(manifest_path: Path) -> list[str]:
    """`<service>-<id>` of each service process of a manifest."""
    manifest = load_manifest(manifest_path)
    return [f"{p.service}-{p.id}" for p in manifest.processes if p.service]


def site_identities(site: Site, base_dir: Path) -> list[str]:
    """Every identity of the site (manifests' services, then external ones), each checked for a known role."""
    out: list[str] = []
    for h in site.hosts:
        if h.manifest:
            out += manifest_identities(base_dir / h.manifest)
    out += site.external
    for identity in out:
        split_identity(identity)
    return list(dict.fromkeys(out))


def site_routers(site: Site) -> dict[str, list[str]]:
    """Router host → the addresses its certificate names (the host's address and loopback)."""
    return {h.name: [h.address, LOOPBACK, "localhost"] for h in site.hosts}


def endpoint(address: str, port: int) -> str:
    """A TLS endpoint."""
    host = f"[{address}]" if ":" in address else address
    return f"tls/{host}:{port}"


def router_config(
    identities: list[str],
    router_hosts: list[str],
    host: str,
    tls_dir: str | Path,
    listen: list[str],
    connect: list[str],
    prefix: str = DEFAULT_PREFIX,
) -> dict:
    """A router's zenoh config: router mode, scouting off, mutual TLS, default-deny access control."""
    tls = TlsFiles.in_dir(Path(tls_dir), router_identity(host))
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect, "retry": CONNECT_RETRY},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": tls.router_json()}},
        "access_control": access_control(
            identities, [router_identity(h) for h in router_hosts], Keys(prefix)
        ),
    }


def site_router_config(site: Site, base_dir: Path, host: str, tls_dir: str | Path | None = None) -> dict:
    """The router config of one host of a site: listens on loopback and on the host's address, connects to
    the routers named in its `connect`."""
    h = site.host(host)
    return router_config(
        site_identities(site, base_dir),
        [x.name for x in site.hosts],
        host,
        tls_dir or site.tls_dir,
        listen=[endpoint(LOOPBACK, site.port), endpoint(h.address, site.port)],
        connect=[endpoint(site.host(c).address, site.port) for c in h.connect],
        prefix=site.prefix,
    )


def write_json5(path: Path, config: dict, header: str) -> Path:
    """Write a config as JSON (valid JSON5) under a `//` comment header."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = "".join(f"// {line}\n" for line in header.splitlines())
    path.write_text(lines + json.dumps(config, indent=2) + "\n", encoding="utf-8")
    return path


def write_site_routers(
    site: Site, base_dir: Path, out_dir: Path, tls_dir: str | Path | None = None
) -> list[Path]:
    """Write `router-<host>.json5` for each host of the site into `out_dir`."""
    written = []
    for h in site.hosts:
        header = (
            f"Router of host {h.name!r} of site {site.name!r}: generated by `intercept deploy routers`; do not edit.\n"
            "Mutual TLS; multicast and gossip scouting off; access control with default deny."
        )
        cfg = site_router_config(site, base_dir, h.name, tls_dir)
        written.append(write_json5(Path(out_dir) / f"router-{h.name}.json5", cfg, header))
    return written
