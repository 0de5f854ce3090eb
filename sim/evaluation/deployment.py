"""The service instances a world needs, with the settings the simulator's manifest gives them.

`deploy/sim.yaml` is what `make run` starts: one robot's bridge, localizer and navigator, one camera's grabber
and detector, the mapping store and the console. A world with more robots or cameras runs more instances of
the same services with the same settings; only what names the world's hardware and files changes: a robot's
port and parameter file, the prior map, a camera's source, the detector's robots, and the mapping store's
database (each run has its own). Each instance records exactly which fields differ from the manifest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sim.world import World

REPO = Path(__file__).resolve().parents[2]
MANIFEST = REPO / "deploy" / "sim.yaml"
ROBOT_SERVICES = ("bridge", "localizer", "navigator")
CAMERA_SERVICES = ("camera", "detector")
#: Services a mission does not start: the console only shows what the others do.
NOT_IN_MISSION = ("console", "recorder")


@dataclass
class Instance:
    """One service instance: its settings as the manifest gives them and what the world changed."""

    service: str
    instance_id: str
    config: dict[str, Any]
    overrides: dict[str, Any] = field(default_factory=dict)


def manifest_templates(path: Path = MANIFEST) -> dict[str, dict[str, Any]]:
    """Per service, the settings of its first instance in the manifest (inline `config` or `config_file`)."""
    manifest = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    out: dict[str, dict[str, Any]] = {}
    for proc in manifest.get("processes", []):
        service = proc.get("service")
        if service is None or service in out:
            continue
        config = dict(proc.get("config") or {})
        if proc.get("config_file"):
            loaded = yaml.safe_load((path.parent / proc["config_file"]).read_text(encoding="utf-8")) or {}
            config = {**loaded, **config}
        out[service] = config
    return out


def _same_file(a: str | None, b: str) -> bool:
    return a is not None and (REPO / a).resolve() == (REPO / b).resolve()


def mission_instances(
    world: World,
    robot_url: Callable[[str], str],
    camera_url: Callable[[str], str],
    db_path: Path,
    manifest: Path = MANIFEST,
) -> list[Instance]:
    """Every service instance `world` needs, in the order they start: per robot bridge, localizer and
    navigator; per camera grabber and detector; the mapping store. `robot_url(robot_id)` and
    `camera_url(cam_id)` say where the simulator serves each robot and camera."""
    templates = manifest_templates(manifest)
    missing = [s for s in (*ROBOT_SERVICES, *CAMERA_SERVICES, "mapstore") if s not in templates]
    if missing:
        raise ValueError(f"{manifest}: no {', '.join(missing)} process to take the settings from")
    prior = str(Path(world.source_path).parent / world.prior_map) if world.source_path else None
    out: list[Instance] = []

    def add(service: str, instance_id: str, wanted: dict[str, Any]) -> None:
        config = dict(templates[service])
        overrides = {}
        for name, value in wanted.items():
            current = config.get(name)
            same = _same_file(current, value) if name == "map_file" else current == value
            if not same:
                overrides[name] = value
        config.update(overrides)
        out.append(Instance(service, instance_id, config, overrides))

    for spec in world.robots:
        files = {"model": spec.model} | ({"map_file": prior} if prior else {})
        add("bridge", spec.id, {"port": robot_url(spec.id), "model": spec.model})
        add("localizer", spec.id, files)
        add("navigator", spec.id, files)
    robots = [r.id for r in world.robots]
    for cam in world.cameras:
        add("camera", cam.id, {"source": camera_url(cam.id)})
        add("detector", cam.id, {"robots": robots})
    store: dict[str, Any] = {"db_path": str(db_path)}
    if any(r.model != templates["mapstore"].get("robot_model") for r in world.robots):
        store["robot_models"] = {r.id: r.model for r in world.robots}
    add("mapstore", "main", store)
    return out
