"""A minimal real service for the fabric's tests, built like every fefarm service shell.

It serves `…/workers/<id>/solve` (a progress reply, then the body echoed after `sleep` seconds),
its status queryable, and a ready token. Run: python tests/services/echo_service.py --connect EP
--namespace NS --id ID [--security FILE].
"""

import argparse
import time

from services.codec import field
from services.config import WORKER_LEASE_MS
from services.runtime import Service


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", action="append")
    p.add_argument("--namespace", default="default")
    p.add_argument("--security")
    p.add_argument("--id", required=True)
    p.add_argument("--lease-ms", type=int, default=WORKER_LEASE_MS)
    args = p.parse_args()

    def solve(body, ctx):
        ctx.progress({"started": True})
        time.sleep(field(body, "sleep", float, default=0.0, lo=0.0, hi=30.0))
        return {"echo": body}

    with Service.from_args(args, "worker", service_id=args.id, lease_ms=args.lease_ms) as svc:
        svc.serve(svc.keys.worker_solve(svc.id), solve)
        svc.serve_status(lambda: {"kind": "echo"})
        svc.ready(token=svc.keys.worker_token(svc.id), extra={"namespace": args.namespace})
        svc.wait()


if __name__ == "__main__":
    main()
