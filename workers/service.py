"""`fefarm worker`: one FE foot model, one job at a time, on its own key.

    fefarm worker [--mesh coarse|default|fine] [--connect tcp/HOST:7447] [--namespace NS]

Declares the queryable `fefarm/<ns>/workers/<id>/solve`, then its status queryable, then the
liveliness token `fefarm/<ns>/workers/<id>` (a visible token means "ready"), then prints READY.
A job is `{"pose": [talus_height, foot_angle], "warm_start": {arrays} | nil, "fingerprint": str |
nil, "time_limit": s}`; the reply is `{"values": float64[4] (OUTPUTS order), "seconds",
"newton_iterations", "worker", "fingerprint", "state": {arrays}}`. While a solve runs, a progress
reply `{"elapsed": s}` goes out every `--heartbeat` s (default 1 s): the heartbeat the dispatcher
shows as each worker's age of last beat. A warm-started solve that does not converge is solved
again cold (within the time limit). Typed
error replies name the problem: SchemaError (bad message), InvalidPose, PoseOutsideEnvelope,
InvalidState, NotConverged, FingerprintMismatch (the job is for another FE model).
The worker runs with one BLAS thread (services.runtime.one_blas_thread), so N workers on
N cores do not oversubscribe them.
"""

from __future__ import annotations

import argparse
import threading
import time
from typing import Any

from services.cli import mesh_option, number
from services.codec import array, field
from services.config import WORKER_LEASE_MS
from services.runtime import Service, one_blas_thread
from workers.foot import FootModel, FootState, NotConverged

HEARTBEAT_S = 1.0


class FingerprintMismatch(ValueError):
    """A job meant for another FE model (mesh, material or solver settings differ)."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = sub.add_parser("worker", parents=[common], help="run one FE worker (joins the farm)")
    mesh_option(p, "FE mesh level of the foot model")
    p.add_argument(
        "--heartbeat",
        type=number(),
        default=HEARTBEAT_S,
        help="seconds between progress replies during a solve (%(default)s)",
    )
    p.set_defaults(handler=cmd_worker)


def solve_job(
    model: Any, body: dict[str, Any], worker_id: str, progress, heartbeat: float = HEARTBEAT_S
) -> dict[str, Any]:
    """Run one job on `model` (a workers.foot.FootModel); `progress(dict)` is the heartbeat."""

    pose = field(body, "pose", array, shape=(2,))
    fingerprint = field(body, "fingerprint", str, default=None)
    if fingerprint is not None and fingerprint != model.fingerprint:
        raise FingerprintMismatch(
            f"job for model {fingerprint!r}, this worker runs {model.fingerprint!r}"
        )
    time_limit = field(body, "time_limit", float, default=30.0, lo=0.0)
    warm = field(body, "warm_start", dict, default=None)
    state = FootState.from_arrays(warm) if warm is not None else None
    done = threading.Event()
    start = time.monotonic()

    def beat() -> None:
        while not done.wait(heartbeat):
            progress({"elapsed": round(time.monotonic() - start, 3)})

    heart = threading.Thread(target=beat, name="heartbeat", daemon=True)
    heart.start()
    y, theta = float(pose[0]), float(pose[1])
    try:
        try:
            sol = model.solve(y, theta, warm_start=state, time_limit=time_limit)
        except NotConverged:
            if state is None:
                raise
            # a warm start from a distant state can fail where the cold path from contact onset
            # succeeds; the fallback is part of the job, so every worker answers it alike
            left = time_limit - (time.monotonic() - start)
            sol = model.solve(y, theta, warm_start=None, time_limit=max(left, 1.0))
    finally:
        done.set()
        heart.join()
    return {
        "values": sol.values.astype(float),
        "seconds": float(sol.seconds),
        "newton_iterations": int(sol.newton_iterations),
        "worker": worker_id,
        "fingerprint": model.fingerprint,
        "state": sol.state.to_arrays(),
    }


def cmd_worker(args: argparse.Namespace) -> int:

    one_blas_thread()

    model = FootModel.from_level(args.mesh)
    model.assembler.warm_up()  # before READY: the first job is not slower than the next
    counts = {"solves": 0, "failed": 0, "busy": False, "seconds": 0.0}
    with Service.from_args(args, "worker", lease_ms=WORKER_LEASE_MS) as svc:

        def handler(body: dict[str, Any], ctx) -> dict[str, Any]:
            counts["busy"] = True
            try:
                result = solve_job(model, body, svc.id, ctx.progress, args.heartbeat)
            except Exception:
                counts["failed"] += 1
                raise
            finally:
                counts["busy"] = False
            counts["solves"] += 1
            counts["seconds"] += result["seconds"]
            return result

        svc.serve(svc.keys.worker_solve(svc.id), handler, concurrency=1)
        svc.serve_status(lambda: {**counts, "mesh": args.mesh, "fingerprint": model.fingerprint})
        svc.ready(
            token=svc.keys.worker_token(svc.id),
            extra={"mesh": args.mesh, "fingerprint": model.fingerprint},
        )
        svc.wait()
    return 0
