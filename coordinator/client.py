"""The user's side of the job service: submit a job to the running coordinator and watch it
until it ends (`fefarm submit`; `fefarm run` does the same against a farm of its own)."""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from coordinator.console import ProgressLine, print_result
from coordinator.jobbook import FINAL_STATES
from coordinator.jobfile import JobFileError, load_job
from services.codec import CodecError, unpack
from services.config import client_session
from services.keys import Keys
from services.rpc import call


def watch_job(session, keys: Keys, job_id: str, show: Callable[[dict[str, Any]], None]) -> dict:
    """Follow a job's progress publications (and poll its status, which also catches a
    coordinator restart) until it ends; returns its final status."""
    latest: dict[str, Any] = {}
    changed = threading.Event()

    def on_sample(sample) -> None:
        try:
            latest.update(unpack(sample.payload.to_bytes()))
        except CodecError:
            return
        changed.set()

    sub = session.declare_subscriber(keys.job(job_id, "progress"), on_sample)
    try:
        while True:
            changed.wait(5.0)
            changed.clear()
            if latest:
                show(dict(latest))
            r = call(session, keys.job(job_id, "status"), {}, timeout=10.0)
            if r.ok and r.body["state"] in FINAL_STATES:
                show({**r.body["progress"], "state": r.body["state"]})
                return r.body
    finally:
        sub.undeclare()


def submit_and_watch(args: argparse.Namespace, out=None) -> int:
    """`fefarm submit`: 0 when the job is done, 1 when it failed or was cancelled, 2 no farm."""
    out = out or sys.stdout
    try:
        spec = load_job(args.job)
    except JobFileError as e:
        print(f"fefarm submit: {args.job}: {e}", file=sys.stderr)
        return 1
    output = Path(args.output) if args.output else spec.output_dir
    try:
        session = client_session(args.connect, args.security)
    except ConnectionError as e:
        print(f"fefarm submit: {e}", file=sys.stderr)
        return 2
    keys = Keys(args.namespace)
    with session:
        body = {"job": Path(args.job).read_text(), "output": str(output.resolve())}
        r = call(session, keys.jobs_submit, body, timeout=30.0)
        if r.status in ("no_replier", "timeout"):
            print(f"fefarm submit: no coordinator answers on namespace {args.namespace!r}",
                  file=sys.stderr)  # fmt: skip
            return 2
        if not r.ok:
            print(f"fefarm submit: {r.error}: {r.message}", file=sys.stderr)
            return 1
        job_id = r.body["job_id"]
        print(f"job {job_id} -> {r.body['output']}", file=out, flush=True)
        if getattr(args, "no_wait", False):
            return 0
        line = ProgressLine(out)
        final = watch_job(session, keys, job_id, line.show)
        line.end()
        if final["state"] != "done":
            print(f"fefarm submit: job {job_id} {final['state']}"
                  + (f": {final['error']}" if final["error"] else ""), file=sys.stderr)  # fmt: skip
            return 1
        print(final["output"], file=out, flush=True)
        if args.json:
            print_result(call(session, keys.job(job_id, "result"), {}, timeout=30).unwrap(), True)
    return 0
