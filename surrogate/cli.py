"""Sub-commands `fefarm surrogate` (the service), `fefarm query` (ask it for one pose) and
`fefarm db info|export|import` (the point store, offline)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from services.cli import count, mesh_option, number
from services.contract import DEFAULT, DEFAULT_PRESET, OUTPUTS, PRESETS, STATISTICS


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser(
        "surrogate", parents=[common], help="run the lazy-learning surrogate service"
    )
    p.add_argument("--db", default="fefarm.sqlite", help="SQLite database file (%(default)s)")
    mesh_option(p, "FE mesh level; its fingerprint selects the point table")
    p.add_argument(
        "--preset",
        default=DEFAULT_PRESET,
        choices=PRESETS,
        help="lazy-learning settings: paper = Halloran 2009 exactly, guarded = paper + "
        "leverage and distance guards against extrapolation (%(default)s)",
    )
    p.add_argument(
        "--k-min", type=int, help=f"fewest neighbours of a local fit (preset: {DEFAULT.k_min})"
    )
    p.add_argument(
        "--k-max", type=int, help=f"most neighbours of a local fit (preset: {DEFAULT.k_max})"
    )
    p.add_argument("--tol-force", type=float, help="force tolerance, N^2 (mse) or N (rmse)")
    p.add_argument("--tol-moment", type=float, help="moment tolerance, (N m)^2 or N m")
    p.add_argument("--statistic", choices=STATISTICS, help="what the tolerances bound")
    p.add_argument(
        "--round-size",
        type=count(1),
        default=8,
        help="misses solved per round of a batch, independent of workers (%(default)s)",
    )
    p.add_argument(
        "--separation",
        type=number(strict=False),
        default=0.005,
        help="min normalised L1 distance between misses of one round (%(default)s)",
    )
    p.add_argument(
        "--warm-radius",
        type=number(strict=False),
        default=0.02,
        help="warm-start an FE job from the nearest stored state within this normalised L1 "
        "distance, else start cold (%(default)s)",
    )
    p.add_argument(
        "--stall-timeout",
        type=number(),
        default=30.0,
        help="s without a worker heartbeat before its job is retried elsewhere (%(default)s)",
    )
    p.add_argument(
        "--time-limit", type=number(), default=240.0, help="s per FE solve (%(default)s)"
    )
    p.set_defaults(handler=cmd_surrogate)

    p = sub.add_parser("query", parents=[common], help="ask the running surrogate for one pose")
    p.add_argument("--y", type=float, required=True, help="talus_height [m]")
    p.add_argument("--theta", type=float, required=True, help="foot_angle [rad]")
    p.add_argument("--timeout", type=number(), default=600.0, help="seconds to wait (%(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(handler=cmd_query)
    register_db(sub, common)


def register_db(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("db", parents=[common], help="inspect, export or import a point database")
    p.add_argument("action", choices=("info", "export", "import"))
    p.add_argument("--db", default="fefarm.sqlite", help="SQLite database file (%(default)s)")
    mesh_option(p, "FE mesh level whose fingerprint selects the table")
    p.add_argument("--fingerprint", help="select the table by FE model fingerprint, not --mesh")
    p.add_argument("--file", help="NPZ file to write (export) or read (import)")
    p.set_defaults(handler=cmd_db)


def cmd_db(args: argparse.Namespace) -> int:
    from surrogate.store import Store, StoreError

    if args.action != "import" and not Path(args.db).is_file():  # import may start a new one
        print(f"fefarm db {args.action}: no database file {args.db}", file=sys.stderr)
        return 1
    try:
        store = Store(args.db)
        if args.action == "info":
            print(json.dumps({"db": args.db, "points": store.fingerprints()}))
            return 0
        if not args.file:
            print(f"fefarm db {args.action}: --file is required", file=sys.stderr)
            return 2
        fingerprint = args.fingerprint
        if fingerprint is None:
            from workers.foot import FootShape

            fingerprint = FootShape.from_level(args.mesh).fingerprint
        table = store.table(fingerprint)
        if args.action == "export":
            n = table.export_npz(args.file)
            print(f"exported {n} points of {table.fingerprint} to {args.file}")
        else:
            n = table.import_npz(args.file)
            print(f"imported {n} points into {table.fingerprint} ({len(table)} now)")
        return 0
    except StoreError as e:
        print(f"fefarm db: {e}", file=sys.stderr)
        return 1


def cmd_surrogate(args: argparse.Namespace) -> int:
    from surrogate.service import cmd_surrogate as run

    return run(args)


def cmd_query(args: argparse.Namespace) -> int:
    import numpy as np

    from services.config import client_session
    from services.keys import Keys
    from services.rpc import call

    session = client_session(args.connect, args.security)
    try:
        res = call(
            session,
            Keys(args.namespace).surrogate_query,
            {"poses": np.array([[args.y, args.theta]])},
            timeout=args.timeout,
        )
    finally:
        session.close()
    if not res.ok:
        print(
            f"fefarm query: {res.status}: {res.error or ''} {res.message or ''}".rstrip(),
            file=sys.stderr,
        )
        return 1
    body = res.body
    out = {
        "talus_height": args.y,
        "foot_angle": args.theta,
        "source": body["source"][0],
        **dict(zip(OUTPUTS, map(float, body["values"][0]), strict=True)),
        # -1 on the wire: no fit (fewer than k_min points, or collinear neighbours)
        "loo_mse": {
            n: (v if v >= 0 else None)
            for n, v in zip(OUTPUTS, map(float, body["loo_mse"][0]), strict=True)
        },
        "n_points": body["n_points"],
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"source {out['source']}  ({out['n_points']} points in the database)")
        units = ("N", "N m", "Pa", "Pa")
        for name, unit in zip(OUTPUTS, units, strict=True):
            mse = out["loo_mse"][name]
            est = "no fit" if mse is None else f"{mse:.3g} {unit}^2"
            print(f"  {name:15s} {out[name]:14.6g} {unit:4s} LOO MSE {est}")
    return 0
