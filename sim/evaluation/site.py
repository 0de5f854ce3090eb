"""A site on the simulator: the mission deployment of `intercept eval mission --over-bus`, split over hosts.

The simulator stands in for the physical world (the cameras' video and the robots' serial lines): it runs on
a host of its own, outside the site, and each camera host reads its cameras' video from it, each robot host
its robot's ARCOS port, as a real camera host reads a camera and a robot's computer its serial port. The
site's hosts are a camera host (camera + detector per camera), one robot host per robot (bridge + localizer +
navigator) and a server (mapping store); each host runs its own router (first process of its manifest),
the others dial the server's, with mutual TLS and default-deny access control, as `deploy/sites/example`.

The processes and their settings come from `sim.evaluation.over_bus.deployment` (one place says how the
mission is deployed); only the addresses change: the simulator's, and each host's router.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from services.deploy.certs import make_certs
from services.deploy.site import (
    DEFAULT_PORT,
    LOOPBACK,
    endpoint,
    load_site,
    site_identities,
    site_routers,
    write_site_routers,
)
from sim.evaluation.over_bus import deployment
from sim.world import load_world

SERVER = "server"
CAMERA_HOST = "camera-host"
#: Which host runs each service of the mission deployment (robot services: `robot-<id>`).
HOST_OF_SERVICE = {"camera": CAMERA_HOST, "detector": CAMERA_HOST, "mapstore": SERVER}
ROBOT_SERVICES = ("bridge", "localizer", "navigator")


def robot_host(robot_id: str) -> str:
    """The host name of a robot's computer."""
    return f"robot-{robot_id}"


@dataclass
class SimNetwork:
    """Addresses of the site's hosts on their LAN, and the simulator's address as each host reaches it."""

    lan: dict[str, str]  # host name -> its LAN address (the server, the camera host, `robot-<id>`)
    world_from: dict[str, str]  # host name -> the simulator's address seen from that host
    port: int = DEFAULT_PORT


@dataclass
class SimSite:
    """What `build_sim_site` wrote: the site file, one manifest per host, and how to run the simulator."""

    site_path: Path
    manifests: dict[str, Path]
    sim_argv: list[str]  # `intercept` arguments for the simulator (listening on every address of its host)
    tls_dir: Path
    identities: list[str] = field(default_factory=list)


def _sim_ports(sim_run: list[str]) -> tuple[int, int]:
    """(first ARCOS port, MJPEG port) from the simulator's command line in the mission deployment."""
    return int(sim_run[sim_run.index("--port-base") + 1]), int(sim_run[sim_run.index("--http-port") + 1])


def build_sim_site(
    world_arg: str,
    seed: int,
    out_dir: Path,
    net: SimNetwork,
    external: list[str],
    overrides: dict[str, dict] | None = None,
) -> SimSite:
    """Write site.yaml, a manifest and router config per host, and the site's certificates into `out_dir`.

    `overrides`: settings merged into a service's config, by service name (e.g. a shorter detector training).
    `external`: identities that run outside the manifests (an alarm, an observer), given certificates too.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    world = load_world(world_arg)
    mission, _ = deployment(world, world_arg, seed, out_dir)
    procs = {p["name"]: p for p in mission["processes"]}
    arcos_port, http_port = _sim_ports(procs["sim"]["run"])
    tls_dir = out_dir / "tls"
    hosts: dict[str, list[dict]] = {SERVER: [], CAMERA_HOST: []}
    hosts.update({robot_host(r.id): [] for r in world.robots})
    for p in mission["processes"]:
        service = p.get("service")
        if service is None:  # the mission's own router and simulator: the site has its own
            continue
        host = HOST_OF_SERVICE.get(service) or robot_host(p["id"])
        config = {**p["config"], **(overrides or {}).get(service, {})}
        world_addr = net.world_from.get(host, LOOPBACK)
        if service == "bridge":
            config["port"] = config["port"].replace(LOOPBACK, world_addr)
        if service == "camera":
            config["source"] = config["source"].replace(LOOPBACK, world_addr)
        hosts[host].append({**p, "config": config, "name": f"{service}-{p['id']}"})
    manifests: dict[str, Path] = {}
    for host, services in hosts.items():
        manifest = {
            "name": f"{world.name}-{host}",
            "bus": {"connect": [endpoint(LOOPBACK, net.port)], "tls_dir": str(tls_dir)},
            "processes": [
                {"name": "router", "run": ["router", "--config", str(out_dir / f"router-{host}.json5")],
                 "restart": "always"},
                *services,
            ],
        }  # fmt: skip
        manifests[host] = out_dir / f"{host}.yaml"
        manifests[host].write_text(yaml.safe_dump(manifest, sort_keys=False), encoding="utf-8")
    site = {
        "name": f"sim-{world.name}",
        "ca_name": f"intercept-sim-{world.name}",
        "tls_dir": str(tls_dir),
        "port": net.port,
        "hosts": [
            {"name": h, "address": net.lan[h], "manifest": manifests[h].name}
            | ({} if h == SERVER else {"connect": [SERVER]})
            for h in hosts
        ],
        "external": external,
    }
    site_path = out_dir / "site.yaml"
    site_path.write_text(yaml.safe_dump(site, sort_keys=False), encoding="utf-8")
    loaded, base = load_site(site_path)
    identities = site_identities(loaded, base)
    make_certs(tls_dir, loaded.ca_name, identities, site_routers(loaded))
    write_site_routers(loaded, base, out_dir, tls_dir)
    sim_argv = ["sim", "--world", world_arg, "--seed", str(seed), "--host", "0.0.0.0",
                "--port-base", str(arcos_port), "--http-port", str(http_port)]  # fmt: skip
    return SimSite(site_path, manifests, sim_argv, tls_dir, identities)
