"""`intercept deploy ...`: make a deployment's certificates and its routers' configs."""

from __future__ import annotations

import argparse
from pathlib import Path

from pydantic import ValidationError

from services.deploy.site import (
    LOOPBACK,
    load_site,
    router_config,
    site_identities,
    site_routers,
    write_json5,
    write_site_routers,
)
from services.runtime.errors import CommandParser, UserError, positive_int


def _csv(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="intercept deploy", description="Deployment across hosts (deploy/README.md).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("certs", help="a CA, a key + certificate per identity, router certificates")
    c.add_argument("--out", type=Path, required=True, help="output directory (the CA is reused if present)")
    c.add_argument("--ca-name", default=None, help="the CA's common name (default: the site's ca_name)")
    c.add_argument(
        "--identities", type=_csv, default=[], help="comma-separated, e.g. camera-cam0,navigator-r1"
    )
    c.add_argument(
        "--router",
        action="append",
        default=[],
        metavar="HOST=ADDR[,ADDR]",
        help="a router certificate router-HOST naming these addresses (repeatable); 127.0.0.1 is always added",
    )
    c.add_argument("--site", type=Path, default=None, help="site.yaml: take identities and routers from it")
    c.add_argument("--days", type=positive_int, default=825, help="validity in days")

    r = sub.add_parser("routers", help="write router-<host>.json5 for every host of a site")
    r.add_argument("--site", type=Path, required=True)
    r.add_argument("--out", type=Path, default=None, help="directory (default: next to site.yaml)")
    r.add_argument("--tls-dir", default=None, help="certificate directory on the hosts (default: the site's)")

    o = sub.add_parser("router-config", help="write one router's config (without a site file)")
    o.add_argument("--out", type=Path, required=True, help="the JSON5 file to write")
    o.add_argument("--host", required=True, help="this router's host name (its identity is router-HOST)")
    o.add_argument("--identities", type=_csv, required=True, help="the identities allowed on the bus")
    o.add_argument("--routers", type=_csv, default=[], help="hosts of the other routers it trusts")
    o.add_argument("--listen", action="append", required=True, help="endpoint, e.g. tls/10.0.0.2:7447")
    o.add_argument("--connect", action="append", default=[], help="another router's endpoint")
    o.add_argument("--tls-dir", required=True, help="certificate directory")
    o.add_argument("--prefix", default="intercept", help="bus key prefix")
    return p


def main(argv: list[str]) -> int:
    """Run `intercept deploy` with `argv`; raises UserError for a bad option, identity or site file."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "certs":
            return _certs(args)
        if args.command == "routers":
            site, base = load_site(args.site)
            for path in write_site_routers(site, base, args.out or base, args.tls_dir):
                print(path)
            return 0
        return _router_config(args)
    except ValidationError:  # a model the code built: a bug
        raise
    except (ValueError, KeyError) as exc:  # a bad identity, router, host: what the options or site name
        if isinstance(exc, UserError):
            raise
        raise UserError(str(exc.args[0] if isinstance(exc, KeyError) else exc)) from None


def _certs(args: argparse.Namespace) -> int:
    from services.deploy.certs import make_certs, parse_router  # cryptography: the `certs` extra

    identities = list(args.identities)
    routers: dict[str, list[str]] = {}
    ca_name = args.ca_name
    if args.site is not None:
        site, base = load_site(args.site)
        identities = [*site_identities(site, base), *identities]
        routers.update(site_routers(site))
        ca_name = ca_name or site.ca_name
    for spec in args.router:
        host, addresses = parse_router(spec)
        routers[host] = [*addresses, LOOPBACK, "localhost"]
    if not ca_name:
        raise ValueError("give --ca-name (or --site)")
    if not identities and not routers:
        raise ValueError("nothing to issue: give --identities, --router or --site")
    from services.deploy.acl import split_identity

    for identity in identities:
        split_identity(identity)
    for issued in make_certs(args.out, ca_name, list(dict.fromkeys(identities)), routers, args.days):
        print(f"{issued.identity}: {issued.cert} {issued.key}")
    return 0


def _router_config(args: argparse.Namespace) -> int:
    cfg = router_config(
        args.identities,
        [args.host, *args.routers],
        args.host,
        args.tls_dir,
        listen=args.listen,
        connect=args.connect,
        prefix=args.prefix,
    )
    print(
        write_json5(
            args.out, cfg, f"Router router-{args.host}: generated by `intercept deploy router-config`."
        )
    )
    return 0
