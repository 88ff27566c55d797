"""Foundation sub-commands: `fefarm router`, `fefarm status`, `fefarm up`.

router  a Python router-mode Zenoh session (no zenohd needed). `--listen tcp/127.0.0.1:0` picks
        a free port; the real endpoints are in its READY line and printed for people.
status  what the farm looks like: every `…/status/**` answer (role, id, health, counts) and every
        liveliness token (the ready workers). Exit code 2 when no router is reachable.
up      the whole farm on this machine, supervised: the router, then every service role whose
        sub-command exists (surrogate, N workers, coordinator), each after the previous is READY.
        With `--connect` it starts no router and joins that one (e.g. more workers on another
        machine: `fefarm up --connect tcp/head:7447 --only worker --workers 8`).
        Ctrl-C / SIGTERM stops everything; a child that dies is reported and restarted.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from services.cli import count, mesh_option, number
from services.config import DEFAULT_ENDPOINT

SERVICE_ROLES = ("surrogate", "worker", "coordinator")  # start order after the router


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("router", parents=[common], help="run a Zenoh router (Python session)")
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT}; port 0 = any free)",
    )
    p.set_defaults(handler=cmd_router)

    p = sub.add_parser("status", parents=[common], help="show the router, services and workers")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument("--timeout", type=number(), default=2.0, help="seconds to wait for answers")
    p.add_argument(
        "--require",
        metavar="ROLE",
        help="health check: exit 1 unless a service of this role answers healthy",
    )
    p.add_argument("--host", help="with --require: only a service on this host counts")
    p.set_defaults(handler=cmd_status)

    p = sub.add_parser("up", parents=[common], help="start the farm here, supervised")
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, help="router endpoint (%(default)s)")
    p.add_argument("--workers", type=count(0), default=2, help="FE workers to start (%(default)s)")
    p.add_argument("--db", metavar="PATH", help="surrogate database file")
    mesh_option(
        p,
        "FE mesh level of the surrogate and the workers; a job must ask for the same "
        "(model.fe_mesh)",
    )
    p.add_argument(
        "--only",
        action="append",
        choices=("router", *SERVICE_ROLES),
        help="start only these roles (repeatable; default: all that exist); a router is "
        "started unless --connect names one",
    )
    p.add_argument("--grace", type=number(), default=10.0, help="seconds from SIGTERM to SIGKILL")
    p.set_defaults(handler=cmd_up)


# --- router -----------------------------------------------------------------------------------


def _router_state(session: Any) -> dict[str, Any]:
    """The router's own admin-space record (locators, sessions)."""
    for reply in session.get(f"@/{session.zid()}/router", timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return {}


def cmd_router(args: argparse.Namespace) -> int:
    from services.runtime import Service

    listen = args.listen or [DEFAULT_ENDPOINT]
    with Service.from_args(args, "router", mode="router", listen=listen) as svc:
        endpoints = _router_state(svc.session).get("locators", [])

        def report() -> dict[str, Any]:
            state = _router_state(svc.session)
            return {
                "zid": str(svc.session.zid()),
                "endpoints": endpoints,
                "sessions": len(state.get("sessions", [])),
            }

        svc.serve_status(report)
        svc.ready(extra={"endpoints": endpoints, "zid": str(svc.session.zid())})
        print(f"fefarm router listening on {', '.join(endpoints)}", flush=True)
        svc.wait()
    return 0


# --- status -----------------------------------------------------------------------------------


def farm_status(session: Any, namespace: str, timeout: float) -> dict[str, Any]:
    """Status answers and tokens of one namespace, as plain data."""
    from services.keys import Keys
    from services.liveliness import alive
    from services.rpc import gather

    keys = Keys(namespace)
    answers = gather(session, keys.status_glob, timeout=timeout)
    services = sorted(
        (r.body for r in answers if r.ok), key=lambda b: (str(b.get("role")), str(b.get("id")))
    )
    errors = [{"key": r.key, "error": r.error, "message": r.message} for r in answers if not r.ok]
    tokens = alive(session, keys.tokens_glob, timeout=timeout)
    workers = [keys.worker_id_of(t) for t in alive(session, keys.workers_glob, timeout=timeout)]
    return {
        "namespace": namespace,
        "services": services,
        "errors": errors,
        "workers": workers,
        "tokens": tokens,
    }


def _details(body: dict[str, Any]) -> str:
    """The table's DETAILS cell: scalar counts and names, and short lists of them; nested
    records (settings, per-worker rows, bounds) are left to --json."""
    skip = {"role", "id", "health", "uptime_s", "version", "pid", "host"}

    def short(v: Any) -> str | None:
        if isinstance(v, float):
            return f"{v:.4g}"
        if v is None or isinstance(v, str | int | bool):
            return str(v)
        if isinstance(v, list) and len(v) <= 4 and all(isinstance(x, str | int) for x in v):
            return ",".join(map(str, v))
        return None

    cells = ((k, short(v)) for k, v in sorted(body.items()) if k not in skip)
    return " ".join(f"{k}={v}" for k, v in cells if v is not None)


def cmd_status(args: argparse.Namespace) -> int:
    from services.config import client_session

    endpoints = args.connect or [DEFAULT_ENDPOINT]
    try:
        session = client_session(endpoints, args.security)
    except ConnectionError as e:
        print(
            f"fefarm status: no router reachable at {', '.join(endpoints)} ({e})", file=sys.stderr
        )
        return 2
    with session:
        if args.require:
            return _health_check(session, args)
        state = farm_status(session, args.namespace, args.timeout)
    state["connected"] = endpoints
    if args.json:
        print(json.dumps(state, indent=2, sort_keys=True))
        return 0
    print(f"fefarm farm {args.namespace!r} via {', '.join(endpoints)}")
    print(f"  {'ROLE':<12} {'ID':<44} {'HEALTH':<8} {'UPTIME':>9}  DETAILS")
    for b in state["services"]:
        up = f"{b.get('uptime_s', 0):.0f} s"
        print(
            f"  {b.get('role', '?'):<12} {b.get('id', '?'):<44} {b.get('health', '?'):<8} "
            f"{up:>9}  {_details(b)}"
        )
    for e in state["errors"]:
        print(f"  error from {e['key']}: {e['error']}: {e['message']}")
    workers = state["workers"]
    print(f"workers ready: {len(workers)}" + (f" ({', '.join(workers)})" if workers else ""))
    print("(fefarm status --json: every field, with settings and per-worker rows)")
    return 0


def _health_check(session: Any, args: argparse.Namespace) -> int:
    """Exit 0 when a service of role `--require` (on `--host`, if given) answers healthy.

    It asks only `…/status/<role>/**`, which every role's ACL allows (a container health check
    runs with that container's own identity).
    """
    from services.keys import Keys, check_chunk
    from services.rpc import gather

    selector = f"{Keys(args.namespace).prefix}/status/{check_chunk('role', args.require)}/**"
    answers = [r.body for r in gather(session, selector, timeout=args.timeout) if r.ok]
    healthy = [b for b in answers if b.get("health") == "ok" and args.host in (None, b.get("host"))]
    where = f" on host {args.host}" if args.host else ""
    if not healthy:
        print(f"fefarm status: no healthy {args.require}{where}", file=sys.stderr)
        return 1
    print(f"{len(healthy)} healthy {args.require}{where}: {', '.join(b['id'] for b in healthy)}")
    return 0


# --- up ---------------------------------------------------------------------------------------


def _registered_commands() -> set[str]:
    from services.cli import build_parser

    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            return set(action.choices)
    return set()


def plan_children(args: argparse.Namespace, available: set[str], connect: str) -> list:
    """The service ChildSpecs `up` starts after the router, in order."""
    from services.supervisor import ChildSpec

    common = ["--connect", connect, "--namespace", args.namespace]
    if args.security:
        common += ["--security", args.security]
    mesh = ["--mesh", args.mesh]
    wanted = [r for r in SERVICE_ROLES if r in available and (not args.only or r in args.only)]
    specs = []
    for role in wanted:
        if role == "worker":
            specs += [
                ChildSpec(f"worker-{i + 1}", ["worker", *common, *mesh], restart=True)
                for i in range(args.workers)
            ]
        elif role == "surrogate":
            db = ["--db", args.db] if args.db else []
            specs.append(ChildSpec("surrogate", ["surrogate", *common, *mesh, *db], restart=True))
        else:
            specs.append(ChildSpec(role, [role, *common], restart=True))
    return specs


def cmd_up(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from services.supervisor import ChildFailed, ChildSpec, Supervisor, ready_line

    sup = Supervisor(grace=args.grace)
    sup.handle_signals()  # Ctrl-C during start-up stops what has started
    try:
        if args.connect:
            connect = args.connect[0]
        else:
            argv = ["router", "--listen", args.listen, "--namespace", args.namespace]
            argv += ["--security", args.security] if args.security else []
            router = sup.start(ChildSpec("router", argv, restart=True))
            connect = router.info["endpoints"][0]
            # a restarted router must come back on the same port, not on a new free one
            router.spec = replace(router.spec, argv=[*argv[:2], connect, *argv[3:]])
        if not args.only or set(args.only) - {"router"}:
            for spec in plan_children(args, _registered_commands(), connect):
                sup.start(spec)
    except ChildFailed as e:
        asked_to_stop = sup.stopping  # Ctrl-C during start-up is not a failure
        print(f"fefarm up: {e}; stopping", file=sys.stderr)
        sup.stop()
        return 0 if asked_to_stop else 1
    pids = {n: c.proc.pid for n, c in sup.children.items()}
    sup.emit(ready_line({"role": "up", "endpoint": connect, "children": pids}))
    sup.emit(f"fefarm up: {len(pids)} processes via {connect}; Ctrl-C stops all")
    return sup.run()
