"""Insecure mode only on loopback: plain endpoints off the host are refused at start-up (no packet is sent),
unless `--insecure` is given; on loopback one line says the process runs insecure."""

from __future__ import annotations

import json
import subprocess

import pytest

from services.runtime.security import InsecureError, check_transport, is_loopback
from tests.support import LOCALIZER_ENV, REPO, child_env, free_port_number, intercept_argv

# TEST-NET-1 (RFC 5737): never routed. The refusal happens before any connection attempt.
OFF_HOST = "tcp/192.0.2.1:7447"


def test_loopback_endpoints_are_recognized() -> None:
    assert (
        is_loopback("tcp/127.0.0.1:7447") and is_loopback("tcp/[::1]:7447") and is_loopback("tls/localhost:1")
    )
    assert not is_loopback("tcp/0.0.0.0:7447") and not is_loopback("tls/10.0.0.2:7447#iface=eth0")
    assert not is_loopback("tcp/server.lan:7447")


def test_plain_endpoint_off_loopback_is_refused_unless_insecure_is_explicit() -> None:
    with pytest.raises(InsecureError, match="refusing"):
        check_transport("svc", [OFF_HOST], tls_configured=False, insecure_ok=False)
    assert "INSECURE" in check_transport("svc", [OFF_HOST], tls_configured=False, insecure_ok=True)
    assert "secure mode" in check_transport(
        "svc", ["tls/10.0.0.2:7447"], tls_configured=True, insecure_ok=False
    )
    with pytest.raises(InsecureError):  # a tls/ endpoint without certificates is not secure
        check_transport("svc", ["tls/10.0.0.2:7447"], tls_configured=False, insecure_ok=False)


def test_service_refuses_to_start_on_a_plain_off_host_endpoint() -> None:
    env = child_env("tcp/127.0.0.1:1", {"INTERCEPT_ZENOH_CONNECT": json.dumps([OFF_HOST]), **LOCALIZER_ENV})
    proc = subprocess.run(
        intercept_argv("service", "localizer", "--id", "r1"),
        cwd=REPO,
        env=env,
        capture_output=True,
        timeout=60,
    )
    assert proc.returncode != 0
    assert "refusing to start" in proc.stderr.decode() and "--insecure" in proc.stderr.decode()


def test_router_refuses_to_listen_on_all_interfaces_without_tls() -> None:
    port = free_port_number()
    proc = subprocess.run(
        intercept_argv("router", "--listen", f"tcp/0.0.0.0:{port}"), cwd=REPO, capture_output=True, timeout=30
    )
    assert proc.returncode == 2
    assert "refusing to start" in proc.stderr.decode()


def test_service_on_loopback_says_once_that_it_runs_insecure(start_service) -> None:
    sp = start_service("localizer", "r1", env=LOCALIZER_ENV)
    lines = [line for line in sp.log().splitlines() if "insecure mode" in line]
    assert len(lines) == 1, sp.log()[-2000:]
    assert "loopback only" in lines[0]
