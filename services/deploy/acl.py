"""Zenoh access control for a site: default deny, and for each identity exactly the arrows of the architecture.

An identity is `<service>-<instance>` (the certificate common name): `camera-cam0`, `navigator-r1`,
`console-main`, `alarm-siren1`, `operator-alice` (the `intercept` CLI), `router-<host>` (routers trust each
other: each router enforces the rules of the clients connected to it). Every key pattern comes from
`schemas.keys.Keys`.

The rules are enforced by the router a client connects to:
  publish   put/delete arriving from the client (ingress)
  subscribe the subscription declared by the client (ingress) and the samples sent to it (egress)
  query     queries from the client (ingress) and the replies sent back to it (egress)
  serve     the queryable declared by the client (ingress), queries sent to it (egress), its replies (ingress)
  token     its own liveliness token (ingress); `watch`: liveliness subscriptions/queries and the tokens seen
A message matching no rule is dropped silently: only a test that checks arrival catches a wrong rule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from schemas.keys import ALL, Keys

ROUTER_ROLE = "router"


@dataclass(frozen=True)
class Access:
    """The key expressions one identity may use, by kind of use."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    query: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()


@dataclass(frozen=True)
class _Uses:
    publish: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)
    query: list[str] = field(default_factory=list)
    serve: list[str] = field(default_factory=list)
    watch: list[str] = field(default_factory=list)


def _camera(k: Keys, i: str) -> _Uses:
    return _Uses(publish=[k.frame(i)])


def _detector(k: Keys, i: str) -> _Uses:
    # Autonomous targets: a detector may raise a target in its own camera only.
    return _Uses(
        publish=[k.detections(i), k.mask(i), k.target(i)],
        subscribe=[k.frame(i), k.detector_command(i), k.odom(ALL), k.pose(ALL)],
        query=[k.lookup(i)],
    )


def _bridge(k: Keys, i: str) -> _Uses:
    return _Uses(publish=[k.odom(i), k.sonar(i)], subscribe=[k.cmd_vel(i), *k.estop_listen(i)])


def _localizer(k: Keys, i: str) -> _Uses:
    return _Uses(publish=[k.pose(i), k.particles(i)], subscribe=[k.odom(i), k.sonar(i)])


def _navigator(k: Keys, i: str) -> _Uses:
    return _Uses(
        publish=[k.cmd_vel(i), k.nav(i)],
        subscribe=[k.pose(i), k.sonar(i), k.odom(i), *k.estop_listen(i), k.target(ALL), k.coverage(ALL)],
        query=[k.lookup(ALL)],
    )


def _mapstore(k: Keys, i: str) -> _Uses:
    return _Uses(
        publish=[k.sample(ALL), k.coverage(ALL)],
        subscribe=[k.detections(ALL), k.odom(ALL), k.pose(ALL)],
        serve=[k.lookup(ALL)],
    )


def _watcher(k: Keys) -> dict[str, list[str]]:
    return {"subscribe": [k.event(ALL), k.health(ALL, ALL)], "watch": [k.alive(ALL, ALL)]}


def _console(k: Keys, i: str) -> _Uses:
    w = _watcher(k)
    return _Uses(
        publish=[k.target(ALL), k.estop_any(), k.detector_command(ALL)],
        subscribe=[
            k.frame(ALL),
            k.mask(ALL),
            k.detections(ALL),
            k.coverage(ALL),
            k.sample(ALL),
            k.pose(ALL),
            k.particles(ALL),
            k.nav(ALL),
            *w["subscribe"],
        ],
        query=[k.lookup(ALL)],
        watch=w["watch"],
    )


def _recorder(k: Keys, i: str) -> _Uses:
    return _Uses(subscribe=[k.everything()], watch=[k.alive(ALL, ALL)])


def _alarm(k: Keys, i: str) -> _Uses:
    w = _watcher(k)
    return _Uses(publish=[k.target(ALL), k.estop_any()], subscribe=w["subscribe"], watch=w["watch"])


def _operator(k: Keys, i: str) -> _Uses:
    """The `intercept` CLI of a person: targets, e-stop, detector commands; events, health, status."""
    w = _watcher(k)
    return _Uses(
        publish=[k.target(ALL), k.estop_any(), k.detector_command(ALL)],
        subscribe=w["subscribe"],
        watch=w["watch"],
    )


ROLES: dict[str, Callable[[Keys, str], _Uses]] = {
    "camera": _camera,
    "detector": _detector,
    "bridge": _bridge,
    "localizer": _localizer,
    "navigator": _navigator,
    "mapstore": _mapstore,
    "console": _console,
    "recorder": _recorder,
    "alarm": _alarm,
    "operator": _operator,
}


def router_identity(host: str) -> str:
    """The identity (certificate common name) of the router on `host` (a name, e.g. `server`)."""
    return f"{ROUTER_ROLE}-{host}"


def split_identity(identity: str) -> tuple[str, str]:
    """`navigator-r1` → (`navigator`, `r1`); raises ValueError for an unknown role."""
    role, sep, instance = identity.partition("-")
    if not sep or not instance:
        raise ValueError(f"identity {identity!r}: expected <role>-<instance>, e.g. camera-cam0")
    if role not in ROLES and role != ROUTER_ROLE:
        raise ValueError(
            f"identity {identity!r}: unknown role {role!r}; roles: {', '.join([*ROLES, ROUTER_ROLE])}"
        )
    return role, instance


def access_for(identity: str, keys: Keys) -> Access:
    """What `identity` may do on the bus: its role's arrows, plus its own health, events and liveliness."""
    role, instance = split_identity(identity)
    if role == ROUTER_ROLE:
        raise ValueError("routers trust each other: they have no per-key access (see `router_config`)")
    uses = ROLES[role](keys, instance)
    return Access(
        publish=tuple(dict.fromkeys([*uses.publish, keys.health(role, instance), keys.event(ALL)])),
        subscribe=tuple(dict.fromkeys(uses.subscribe)),
        query=tuple(uses.query),
        serve=tuple(uses.serve),
        token=(keys.alive(role, instance),),
        watch=tuple(uses.watch),
    )


# (rule suffix, messages, flows) for each kind of use.
_GRANTS: dict[str, list[tuple[str, list[str], list[str]]]] = {
    "publish": [("pub", ["put", "delete"], ["ingress"])],
    "subscribe": [("sub", ["declare_subscriber"], ["ingress"]), ("sub-data", ["put", "delete"], ["egress"])],
    "query": [("get", ["query"], ["ingress"]), ("get-reply", ["reply"], ["egress"])],
    "serve": [
        ("serve", ["declare_queryable"], ["ingress"]),
        ("serve-query", ["query"], ["egress"]),
        ("serve-reply", ["reply"], ["ingress"]),
    ],
    "token": [("token", ["liveliness_token"], ["ingress"])],
    "watch": [
        ("watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"]),
        ("watch-tokens", ["liveliness_token", "reply"], ["egress"]),
    ],
}
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


def _rule(rule_id: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": flows,
        "permission": "allow",
        "key_exprs": key_exprs,
    }


def access_control(identities: list[str], routers: list[str], keys: Keys) -> dict:
    """The `access_control` section of a router's config: default deny, one subject per identity (by
    certificate common name) with its rules, and full trust between the site's routers."""
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    for identity in dict.fromkeys(identities):
        access = access_for(identity, keys)
        ids = []
        for kind, grants in _GRANTS.items():
            key_exprs = list(getattr(access, kind))
            if not key_exprs:
                continue
            for suffix, messages, flows in grants:
                rule_id = f"{identity}/{suffix}"
                rules.append(_rule(rule_id, messages, flows, key_exprs))
                ids.append(rule_id)
        # A declared publisher sends only while it knows of a matching subscriber, and subscribers declare
        # wildcards (`cam/*/frame`) that no rule on a publisher's own key includes: so every identity hears of
        # every subscription and queryable (what is subscribed, never the data).
        rule_id = f"{identity}/declarations"
        rules.append(
            _rule(rule_id, ["declare_subscriber", "declare_queryable"], ["egress"], [keys.everything()])
        )
        ids.append(rule_id)
        subjects.append({"id": identity, "cert_common_names": [identity]})
        policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    router_ids = list(dict.fromkeys(routers))
    if router_ids:
        rules.append(_rule("routers", ALL_MESSAGES, ["ingress", "egress"], [keys.everything()]))
        subjects.append({"id": "routers", "cert_common_names": router_ids})
        policies.append({"id": "routers", "rules": ["routers"], "subjects": ["routers"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
