"""Zenoh session profiles: how a process joins the bus.

Every configuration built here disables multicast and gossip scouting: a process only talks to the endpoints
it is given. The endpoint defaults to the local router on 127.0.0.1.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict, SettingsError

from schemas.keys import DEFAULT_PREFIX
from services.runtime.errors import UserError

DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"
DEPLOY_DIR = Path(__file__).resolve().parents[2] / "deploy"


class BusConfig(BaseSettings):
    """How to reach the bus. Environment: INTERCEPT_ZENOH_MODE, INTERCEPT_ZENOH_CONNECT (comma-separated),
    INTERCEPT_ZENOH_LISTEN, INTERCEPT_ZENOH_CONFIG (a JSON5 file used as the base), INTERCEPT_PREFIX.

    Security profile (services/runtime/security.py): INTERCEPT_TLS_DIR (certificates from `intercept deploy
    certs`: mutual TLS), INTERCEPT_IDENTITY (whose certificate; a service defaults to `<service>-<id>`),
    INTERCEPT_INSECURE=1 (allow plain TCP off loopback; refused otherwise)."""

    model_config = SettingsConfigDict(env_prefix="INTERCEPT_", extra="ignore")

    zenoh_mode: Literal["client", "peer", "router"] = "client"
    zenoh_connect: list[str] = Field(default_factory=lambda: [DEFAULT_ROUTER_ENDPOINT])
    zenoh_listen: list[str] = Field(default_factory=list)
    zenoh_config: Path | None = None
    prefix: str = DEFAULT_PREFIX
    tls_dir: Path | None = None
    identity: str | None = None
    insecure: bool = False
    #: How long opening a session keeps trying to reach the router (INTERCEPT_ZENOH_OPEN_TIMEOUT_S).
    zenoh_open_timeout_s: float = Field(default=10.0, gt=0)

    @classmethod
    def from_env(cls, **overrides: object) -> BusConfig:
        """The environment's configuration, with explicit overrides (None values are ignored); raises
        UserError naming the environment variable that is not valid."""
        try:
            return cls(**{k: v for k, v in overrides.items() if v is not None})
        except ValidationError as exc:
            raise UserError(
                [
                    f"INTERCEPT_{str(e['loc'][0]).upper()} = {e.get('input')!r}: {e['msg']}"
                    for e in exc.errors()
                ]
            ) from None
        except SettingsError as exc:  # a list variable that is not JSON
            found = re.search(r'field "(\w+)"', str(exc))
            name = f"INTERCEPT_{found.group(1).upper()}" if found else "an INTERCEPT_ZENOH_* variable"
            raise UserError(
                f"{name} is not valid JSON: give a list, e.g. '[\"tcp/127.0.0.1:7447\"]'"
            ) from None

    def to_zenoh(self):  # -> zenoh.Config
        """A `zenoh.Config` for this profile: the base file (if any) with this profile's settings on top."""
        import zenoh

        cfg = zenoh.Config.from_file(str(self.zenoh_config)) if self.zenoh_config else zenoh.Config()
        listen = list(self.zenoh_listen)
        if self.zenoh_mode == "peer" and not listen:
            listen = ["tcp/127.0.0.1:0"]  # never zenoh's default all-interfaces listener
        for key, value in (
            ("mode", self.zenoh_mode),
            ("connect/endpoints", list(self.zenoh_connect)),
            ("listen/endpoints", listen),
            ("scouting/multicast/enabled", False),
            ("scouting/gossip/enabled", False),
        ):
            cfg.insert_json5(key, json.dumps(value))
        tls = self.tls_files()
        if tls is not None:
            cfg.insert_json5("transport/link/tls", json.dumps(tls.connect_json()))
        return cfg

    def tls_files(self):  # -> TlsFiles | None
        """This process's TLS files (None without INTERCEPT_TLS_DIR); raises ValueError if unusable."""
        from services.runtime.security import TlsFiles

        if self.tls_dir is None:
            return None
        if not self.identity:
            raise ValueError("INTERCEPT_TLS_DIR is set but not INTERCEPT_IDENTITY (e.g. operator-alice)")
        files = TlsFiles.in_dir(self.tls_dir, self.identity)
        missing = files.missing()
        if missing:
            raise ValueError(f"TLS files missing for {self.identity}: {', '.join(map(str, missing))}")
        return files

    def with_identity(self, identity: str) -> BusConfig:
        """This profile with `identity` as the default identity (an explicit INTERCEPT_IDENTITY wins)."""
        return self if self.identity else self.model_copy(update={"identity": identity})

    def check_security(self, what: str) -> str:
        """Refuse plain endpoints off loopback (unless insecure); log the mode in one line (see security.py)."""
        from services.runtime.security import log

        level, line = self.security_mode(what)
        log.log(level, line)
        return line

    def security_mode(self, what: str) -> tuple[int, str]:
        """`check_security` without the logging: (the logging level, the line) to log once connected.
        Raises InsecureError, or ValueError for TLS files that cannot be used."""
        from services.runtime.security import transport_mode

        tls = self.tls_files()
        return transport_mode(
            what, [*self.zenoh_connect, *self.zenoh_listen], tls is not None, self.insecure, self.identity
        )

    def child_env(self) -> dict[str, str]:
        """Environment variables that give a child process this same bus."""
        env = {
            "INTERCEPT_ZENOH_MODE": self.zenoh_mode,
            "INTERCEPT_ZENOH_CONNECT": json.dumps(self.zenoh_connect),
            "INTERCEPT_ZENOH_LISTEN": json.dumps(self.zenoh_listen),
            "INTERCEPT_PREFIX": self.prefix,
        }
        if self.zenoh_config is not None:
            env["INTERCEPT_ZENOH_CONFIG"] = str(self.zenoh_config)
        if self.tls_dir is not None:
            env["INTERCEPT_TLS_DIR"] = str(self.tls_dir)
        if self.insecure:
            env["INTERCEPT_INSECURE"] = "1"
        return env
