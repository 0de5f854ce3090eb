"""The example site in deploy/sites/example: its files are what the generator makes, and zenoh accepts them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from services.deploy.acl import access_for
from services.deploy.certs import common_name, make_certs
from services.deploy.site import (
    load_site,
    site_identities,
    site_router_config,
    site_routers,
    write_site_routers,
)
from services.runtime.launcher import load_manifest
from services.runtime.security import check_router_config
from tests.support import REPO, free_port_number

SITE = REPO / "deploy" / "sites" / "example" / "site.yaml"


def test_checked_in_router_configs_are_the_generators_output(tmp_path: Path) -> None:
    site, base = load_site(SITE)
    for path in write_site_routers(site, base, tmp_path):
        checked_in = base / path.name
        assert checked_in.read_text() == path.read_text(), (
            f"{checked_in} is stale: run `intercept deploy routers`"
        )


def test_example_identities_follow_the_architecture() -> None:
    site, base = load_site(SITE)
    identities = site_identities(site, base)
    assert {"camera-cam0", "detector-cam0", "bridge-r1", "localizer-r1", "navigator-r1"} <= set(identities)
    assert {"mapstore-main", "console-main", "recorder-main", "alarm-siren1", "operator-admin"} <= set(
        identities
    )
    for manifest in ("camera-host.yaml", "robot-r1.yaml", "server.yaml"):
        m = load_manifest(base / manifest)
        assert m.bus.tls_dir and all(e.startswith("tls/") for e in m.bus.connect)
    from schemas.keys import Keys

    k = Keys(site.prefix)
    publishers_of = {
        key: sorted(i for i in identities if key in access_for(i, k).publish)
        for key in (k.cmd_vel("r1"), k.estop_any(), k.frame("cam0"))
    }
    assert publishers_of[k.cmd_vel("r1")] == ["navigator-r1"]
    assert publishers_of[k.estop_any()] == ["alarm-siren1", "console-main", "operator-admin"]
    assert publishers_of[k.frame("cam0")] == ["camera-cam0"]


@pytest.mark.parametrize("host", ["server", "camera-host", "robot-r1"])
def test_each_example_router_config_runs_in_zenoh(host: str, tmp_path: Path) -> None:
    site, base = load_site(SITE)
    tls = tmp_path / "tls"
    make_certs(tls, site.ca_name, [], site_routers(site))
    assert common_name(tls / f"router-{host}.crt") == f"router-{host}"
    cfg_dict = site_router_config(site, base, host, tls)
    assert cfg_dict["access_control"]["default_permission"] == "deny"
    assert all(
        e.startswith("tls/") for e in cfg_dict["listen"]["endpoints"] + cfg_dict["connect"]["endpoints"]
    )
    cfg = zenoh.Config.from_json5(json.dumps(cfg_dict))
    check_router_config(cfg, insecure_ok=False)  # secure as written (raises otherwise)
    # Run it here: loopback only, no links to the other hosts.
    cfg.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{free_port_number()}"]))
    cfg.insert_json5("connect/endpoints", "[]")
    session = zenoh.open(cfg)
    session.close()


def test_compose_file_runs_the_example_manifests_services() -> None:
    import yaml

    compose = yaml.safe_load((REPO / "deploy" / "compose.yml").read_text())
    site, base = load_site(SITE)
    for h in site.hosts:
        manifest = load_manifest(base / h.manifest)
        wanted = {f"{p.service}-{p.id}" for p in manifest.processes if p.service}
        in_profile = {
            name: svc for name, svc in compose["services"].items() if h.name in svc.get("profiles", [])
        }
        assert wanted | {f"router-{h.name}"} == set(in_profile), h.name
        router_cmd = in_profile[f"router-{h.name}"]["command"]
        assert router_cmd == ["router", "--config", f"deploy/sites/example/router-{h.name}.json5"]
        for ident in wanted:
            service, _, instance = ident.partition("-")
            assert in_profile[ident]["command"][:4] == ["service", service, "--id", instance]
            assert in_profile[ident]["network_mode"] == "host"


def test_certificates_name_their_identity_and_keys_are_private(tmp_path: Path) -> None:
    from cryptography import x509

    from services.deploy.certs import make_certs as make

    issued = make(tmp_path, "site-ca", ["camera-cam0"], {"server": ["10.0.0.2", "server.lan"]})
    by_id = {i.identity: i for i in issued}
    assert common_name(by_id["camera-cam0"].cert) == "camera-cam0"
    router = x509.load_pem_x509_certificate(by_id["router-server"].cert.read_bytes())
    san = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.0.0.2" in {str(a) for a in san.get_values_for_type(x509.IPAddress)}
    assert "server.lan" in san.get_values_for_type(x509.DNSName)
    for path in [tmp_path / "ca.key", by_id["camera-cam0"].key, by_id["router-server"].key]:
        assert path.stat().st_mode & 0o077 == 0, f"{path} is readable by others"
    ca_before = (tmp_path / "ca.crt").read_bytes()
    make(tmp_path, "site-ca", ["navigator-r1"], {})
    assert (tmp_path / "ca.crt").read_bytes() == ca_before, "a second run must reuse the CA"
