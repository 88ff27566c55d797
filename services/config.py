"""Zenoh session configuration for every fefarm process, and the security file.

`session_config(mode, ...)` builds a `zenoh.Config` with the settings the farm relies on (see
docs/architecture.md for the measurements behind each): multicast scouting off (stray peers
must not find each other), `scouting/delay: 0` (a router opens in ms instead of 500 ms), shared
memory limited to puts (zenoh#2628: SHM queries are dropped when the receiver is descheduled under
CPU load, exactly our 2-busy-workers case), an explicit link lease (a frozen host is noticed after
the lease), a receive size limit, and the TLS / user-password / access-control keys of the
security file.

The security file (TOML, or JSON when the name ends in .json; paths relative to the file) is given
by `--security FILE` or `$FEFARM_SECURITY`:

    user = "worker-1"                # user/password this process presents (usrpwd auth)
    password = "..."
    [tls]
    ca = "ca.pem"                    # CA that signed the router's (and, with mtls, clients') certs
    certificate = "worker-1.pem"     # router: its listen certificate; client: its own (mtls only)
    private_key = "worker-1.key"
    mtls = true                      # router: require client certificates; client: present one
    [router]                         # read only by `fefarm router`
    users_file = "users.txt"         # lines "user:password"
    [router.roles]                   # access control; absent = everyone may do everything
    service = ["surrogate", "coordinator"]   # user names or certificate common names
    worker = ["worker-1", "worker-2"]
    client = ["alice"]

Roles (enforced by the router, default deny): `worker` may only serve FE jobs (its solve
queryable, its ready token, its status) and read workers' status (its health check); `client`
may only submit/watch jobs, query the surrogate, read status and tokens; `service` (surrogate,
coordinator) may do anything under `fefarm/`.
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from services.codec import DEFAULT_MAX_BYTES

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_LEASE_MS = 10_000
WORKER_LEASE_MS = 3_000  # a SIGSTOPped / frozen worker host is dropped within ~3 s
# Zenoh drops larger messages silently; keep its limit above the codec's so that a merely
# oversized message still reaches the service and gets a typed OversizedMessage reply.
RX_MAX_MESSAGE_BYTES = 2 * DEFAULT_MAX_BYTES
ROLES = ("service", "worker", "client")


class ConfigError(ValueError):
    """The security file (or an endpoint) is wrong; the message names the file and key."""


@dataclass(frozen=True)
class Security:
    source: Path
    user: str | None = None
    password: str | None = None
    ca: Path | None = None
    certificate: Path | None = None
    private_key: Path | None = None
    mtls: bool = False
    users_file: Path | None = None
    roles: dict[str, list[str]] = field(default_factory=dict)

    @property
    def tls(self) -> bool:
        return self.ca is not None or self.certificate is not None


def _take(section: dict[str, Any], allowed: dict[str, type], where: str, src: Path) -> dict:
    unknown = set(section) - set(allowed)
    if unknown:
        raise ConfigError(f"{src}: unknown key(s) {sorted(unknown)} in {where}")
    for key, typ in allowed.items():
        if key in section and not isinstance(section[key], typ):
            raise ConfigError(f"{src}: {where}{key} must be {typ.__name__}")
    return section


def load_security(path: str | os.PathLike | None = None) -> Security | None:
    """Read the security file at `path`, or at $FEFARM_SECURITY; None when neither is set."""
    path = path or os.environ.get("FEFARM_SECURITY")
    if not path:
        return None
    src = Path(path).resolve()
    try:
        text = src.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read security file {src}: {e.strerror}") from e
    try:
        data = json.loads(text) if src.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"security file {src} is not valid {src.suffix or 'TOML'}: {e}") from e
    top = _take(
        data,
        {"user": str, "password": str, "tls": dict, "router": dict},
        "",
        src,
    )
    tls = _take(
        top.get("tls", {}),
        {"ca": str, "certificate": str, "private_key": str, "mtls": bool},
        "tls.",
        src,
    )
    router = _take(top.get("router", {}), {"users_file": str, "roles": dict}, "router.", src)
    roles = router.get("roles", {})
    for role, names in roles.items():
        if role not in ROLES:
            raise ConfigError(f"{src}: router.roles.{role} is not a role; roles are {ROLES}")
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(f"{src}: router.roles.{role} must be a list of names")
    if ("user" in top) != ("password" in top):
        raise ConfigError(f"{src}: user and password go together")

    def rel(p: str | None) -> Path | None:
        if p is None:
            return None
        full = (src.parent / p).resolve()
        if not full.is_file():
            raise ConfigError(f"{src}: file {p!r} not found (looked at {full})")
        return full

    if ("certificate" in tls) != ("private_key" in tls):
        raise ConfigError(f"{src}: tls.certificate and tls.private_key go together")
    return Security(
        source=src,
        user=top.get("user"),
        password=top.get("password"),
        ca=rel(tls.get("ca")),
        certificate=rel(tls.get("certificate")),
        private_key=rel(tls.get("private_key")),
        mtls=tls.get("mtls", False),
        users_file=rel(router.get("users_file")),
        roles={r: list(n) for r, n in roles.items()},
    )


_ALL_MESSAGES = [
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


def _rule(rid: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": keys,
    }


def access_control(roles: dict[str, list[str]]) -> dict[str, Any]:
    """The router's ACL (zenoh `access_control` section) for the given role -> names map.

    Flows are as seen from the router: a worker's queryable declaration and replies come in
    (ingress), the queries sent to it go out (egress). Forgetting the egress half denies silently.
    """
    solve, token, wstatus = (
        "fefarm/*/workers/*/solve",
        "fefarm/*/workers/*",
        "fefarm/*/status/worker/*",
    )
    asked = ["fefarm/*/surrogate/query", "fefarm/*/jobs/**", "fefarm/*/status/**"]
    watched = ["fefarm/*/jobs/**", "fefarm/*/surrogate/points"]
    rules = {
        "service": [
            _rule("service-in", _ALL_MESSAGES, "ingress", ["fefarm/**"]),
            _rule("service-out", _ALL_MESSAGES, "egress", ["fefarm/**"]),
        ],
        "worker": [
            _rule("worker-serve", ["declare_queryable", "reply"], "ingress", [solve, wstatus]),
            _rule("worker-token", ["liveliness_token"], "ingress", [token]),
            # its container's health check reads worker status (`fefarm status --require worker`)
            _rule("worker-health", ["query"], "ingress", ["fefarm/*/status/worker/**"]),
            _rule("worker-health-answers", ["reply"], "egress", ["fefarm/*/status/worker/**"]),
            # the ACL compares the query's own key: a status glob must reach workers too
            _rule("worker-jobs", ["query"], "egress", [solve, "fefarm/*/status/**"]),
        ],
        "client": [
            _rule("client-ask", ["query"], "ingress", asked),
            _rule("client-answers", ["reply"], "egress", asked),
            _rule("client-watch", ["declare_subscriber"], "ingress", watched),
            _rule("client-news", ["put", "delete"], "egress", watched),
            _rule(
                "client-peek",
                ["liveliness_query", "declare_liveliness_subscriber"],
                "ingress",
                ["fefarm/**"],
            ),
            _rule("client-tokens", ["liveliness_token"], "egress", ["fefarm/**"]),
        ],
    }
    subjects, policies = [], []
    for role, names in roles.items():
        ids = []
        for how in ("usernames", "cert_common_names"):
            sid = f"{role}-{how}"
            subjects.append({"id": sid, how: names})
            ids.append(sid)
        policies.append({"rules": [r["id"] for r in rules[role]], "subjects": ids})
    used = [r for role in roles for r in rules[role]]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": used,
        "subjects": subjects,
        "policies": policies,
    }


def session_config(
    mode: str = "client",
    *,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    security: Security | None = None,
    lease_ms: int = DEFAULT_LEASE_MS,
    connect_timeout_ms: int | None = None,
    adminspace: bool = False,
) -> zenoh.Config:
    """A zenoh.Config for a fefarm process.

    mode "client" connects to `connect` (default DEFAULT_ENDPOINT) and listens nowhere; "router"
    listens on `listen`. `connect_timeout_ms` makes a client's open retry the connection that
    long (-1: forever) instead of failing at once; services retry in steps (runtime.Service).
    """
    if mode not in ("client", "router", "peer"):
        raise ConfigError(f"mode {mode!r} is not client, router or peer")
    connect = list(connect) if connect else ([] if mode == "router" else [DEFAULT_ENDPOINT])
    listen = list(listen) if listen else []
    for ep in connect + listen:
        proto, sep, rest = ep.partition("/")
        if not sep or not rest or proto not in ("tcp", "tls", "udp", "quic", "unixsock-stream"):
            raise ConfigError(f"endpoint {ep!r} is not like tcp/HOST:PORT or tls/HOST:PORT")
    settings: dict[str, Any] = {
        "mode": mode,
        "connect/endpoints": connect,
        "listen/endpoints": listen,
        "scouting/multicast/enabled": False,
        "scouting/delay": 0,
        "transport/shared_memory/transport_optimization/messages": ["put"],
        "transport/link/tx/lease": lease_ms,
        "transport/link/rx/max_message_size": RX_MAX_MESSAGE_BYTES,
        "adminspace/enabled": adminspace,
    }
    if connect_timeout_ms is not None:
        settings["connect/timeout_ms"] = connect_timeout_ms
    if security is not None:
        settings.update(_security_settings(mode, security))
    cfg = zenoh.Config()
    for key, value in settings.items():
        try:
            cfg.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise ConfigError(f"zenoh rejected {key} = {value!r}: {e}") from e
    return cfg


def _security_settings(mode: str, sec: Security) -> dict[str, Any]:
    s: dict[str, Any] = {}
    tls = "transport/link/tls/"
    if sec.ca is not None:
        s[tls + "root_ca_certificate"] = str(sec.ca)
    if sec.mtls:
        s[tls + "enable_mtls"] = True
    if sec.certificate is not None:
        side = "listen" if mode == "router" else "connect"
        s[f"{tls}{side}_certificate"] = str(sec.certificate)
        s[f"{tls}{side}_private_key"] = str(sec.private_key)
    if sec.user is not None:
        s["transport/auth/usrpwd/user"] = sec.user
        s["transport/auth/usrpwd/password"] = sec.password
    if mode == "router":
        if sec.users_file is not None:
            s["transport/auth/usrpwd/dictionary_file"] = str(sec.users_file)
        if sec.roles:
            s["access_control"] = access_control(sec.roles)
    return s


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a session; a refused or unreachable router becomes ConnectionError with the cause."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        endpoints = json.loads(config.get_json("connect/endpoints")) or json.loads(
            config.get_json("listen/endpoints")
        )
        reason = str(e).split(" at /")[0]  # drop the Rust source location
        raise ConnectionError(f"cannot open a Zenoh session with {endpoints}: {reason}") from e


def client_session(connect: list[str] | None, security: str | None) -> zenoh.Session:
    """A client session to the routers at `connect` (default: the local one), with the security
    file's settings (None: $FEFARM_SECURITY if set): what every command that talks to a farm
    opens."""
    endpoints = list(connect or [DEFAULT_ENDPOINT])
    return open_session(
        session_config("client", connect=endpoints, security=load_security(security))
    )
