"""`fefarm coordinator`: the job service. Jobs queue and run one at a time on the farm.

Wire (keys from services.keys; bodies are msgpack maps, see services.codec):

    jobs/submit        {"job": TOML text, "output": absolute results folder}
                       -> {"job_id", "output", "queued": jobs ahead of it}
    jobs/<id>/status   {} -> {"job_id", "state", "output", "progress", "error"}
    jobs/<id>/result   {} -> result.json of a finished job (JobNotFinished otherwise)
    jobs/<id>/cancel   {} -> {"job_id", "state"}: a queued job is dropped, a running one stops
                       after the simulation batch in progress
    jobs/<id>/progress publications: {"job_id", "state", "phase", "iteration", "jump_height",
                       "fe_percent", "database_size", "elapsed", "calls", "max_iterations"}

States: queued -> running -> done | failed | cancelled. The job book (`--state-dir`) keeps every
job's record on disk; a coordinator that restarts puts the queued and running jobs back in the
queue, and a running job resumes from the checkpoint in its results folder.
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from coordinator.farm import ClientFarm, surrogate_farm
from coordinator.job import Farm, JobCancelled, run_job
from coordinator.jobbook import FINAL_STATES, JobBook, JobNotFinished
from coordinator.jobfile import JobFileError, JobSpec, parse_job
from coordinator.results import read_json
from services.codec import ENCODING, SchemaError, pack
from services.rpc import Context
from services.runtime import Service, one_blas_thread
from surrogate.dispatch import Dispatcher
from workers.foot import FootShape


def _job_id(spec: JobSpec) -> str:
    name = "".join(c if c.isalnum() or c in "-_" else "-" for c in spec.name)[:40]
    return f"{name}-{uuid.uuid4().hex[:8]}"


class Coordinator:
    """The job service's state and handlers; `farm_for(spec)` gives a job its foot loads."""

    def __init__(self, svc: Service, book: JobBook, farm_for: Callable[[JobSpec], Farm]):
        self.svc = svc
        self.book = book
        self.farm_for = farm_for
        self.queue: queue.Queue[str] = queue.Queue()
        self.cancelled: set[str] = set()
        self.running: str | None = None
        self._closing = threading.Event()
        for job_id in book.unfinished():  # a restart: queued and interrupted jobs go again
            self.book.update(job_id, state="queued")
            self.queue.put(job_id)
        self._thread = threading.Thread(target=self._run, name="jobs", daemon=True)

    def start(self) -> None:
        keys = self.svc.keys
        self.svc.serve(keys.jobs_submit, self.submit)
        # one queryable per request kind for every job id (Keys.job checks a concrete id)
        every = f"{keys.prefix}/jobs/*/"
        self.svc.serve(every + "status", self.status, concurrency=4)
        self.svc.serve(every + "result", self.result, concurrency=4)
        self.svc.serve(every + "cancel", self.cancel)
        self.svc.serve_status(self.report)
        self._thread.start()

    def close(self, timeout: float = 5.0) -> None:
        """Stop taking jobs; a running job stops after its simulation batch and stays in the
        book as queued, so the next coordinator resumes it from its checkpoint."""
        self._closing.set()
        self.queue.put("")  # wakes the runner
        self._thread.join(timeout)

    def report(self) -> dict[str, Any]:
        states = [j["state"] for j in self.book.jobs.values()]
        return {"queued": states.count("queued"), "running": self.running or "",
                "jobs": len(states)}  # fmt: skip

    # --- handlers ------------------------------------------------------------------------------

    def submit(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        text, output = body.get("job"), body.get("output")
        if not isinstance(text, str):
            raise SchemaError("submit needs 'job': the job file's TOML text")
        if not isinstance(output, str) or not Path(output).is_absolute():
            raise SchemaError("submit needs 'output': an absolute results folder path")
        spec = parse_job(text)  # JobFileError names the field
        for other in self.book.jobs.values():  # one results folder, one job
            if other["output"] == output and other["state"] not in FINAL_STATES:
                if parse_job(other["job"]) != spec:
                    raise JobFileError("output", f"{output} is in use by job {other['job_id']}")
                return {"job_id": other["job_id"], "output": output, "queued": 0}
        job_id = _job_id(spec)
        ahead = self.queue.qsize() + (self.running is not None)
        record = {"job_id": job_id, "state": "queued", "output": output, "job": text,
                  "submitted": time.time(), "progress": {}, "error": ""}  # fmt: skip
        self.book.add(record)
        self.queue.put(job_id)
        return {"job_id": job_id, "output": output, "queued": ahead}

    def _id(self, ctx: Context) -> str:
        # key: fefarm/<ns>/jobs/<id>/<sub>
        return ctx.key.split("/")[-2]

    def status(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        r = self.book.get(self._id(ctx))
        return {k: r[k] for k in ("job_id", "state", "output", "progress", "error")}

    def result(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        r = self.book.get(self._id(ctx))
        if r["state"] != "done":
            raise JobNotFinished(f"job {r['job_id']} is {r['state']}" +
                                 (f": {r['error']}" if r["error"] else ""))  # fmt: skip
        return read_json(Path(r["output"]) / "result.json")

    def cancel(self, body: dict[str, Any], ctx: Context) -> dict[str, Any]:
        r = self.book.get(self._id(ctx))
        if r["state"] == "queued":
            r = self.book.update(r["job_id"], state="cancelled")
        elif r["state"] == "running":
            self.cancelled.add(r["job_id"])
        return {"job_id": r["job_id"], "state": r["state"]}

    # --- the queue -----------------------------------------------------------------------------

    def publish(self, job_id: str, update: dict[str, Any]) -> None:
        record = self.book.update(job_id, persist=False, progress=update)
        body = {"job_id": job_id, "state": record["state"], **update}
        self.svc.session.put(self.svc.keys.job(job_id, "progress"), pack(body), encoding=ENCODING)

    def _run(self) -> None:
        while not self._closing.is_set():
            job_id = self.queue.get()
            if not job_id or self.book.get(job_id)["state"] != "queued":
                continue  # cancelled while it waited
            self.running = job_id
            self.book.update(job_id, state="running")
            self.publish(job_id, {"phase": "starting"})
            try:
                record = self.book.get(job_id)
                spec = parse_job(record["job"])
                run_job(
                    spec,
                    self.farm_for(spec),
                    Path(record["output"]),
                    progress=lambda u, j=job_id: self.publish(j, u),
                    cancelled=lambda j=job_id: j in self.cancelled or self._closing.is_set(),
                )
                state, error = "done", ""
            except JobCancelled:
                if self._closing.is_set() and job_id not in self.cancelled:
                    self.book.update(job_id, state="queued")  # resumed by the next coordinator
                    return
                state, error = "cancelled", ""
            except Exception as exc:  # the service keeps serving; the job records why
                traceback.print_exc()
                state, error = "failed", f"{type(exc).__name__}: {exc}"
            self.book.update(job_id, state=state, error=error)
            self.publish(job_id, {"phase": state, "error": error})
            self.running = None


def cmd_coordinator(args: argparse.Namespace) -> int:
    one_blas_thread()

    with Service.from_args(args, "coordinator") as svc:
        book = JobBook(Path(args.state_dir) / f"jobs-{args.namespace}.json")
        dispatchers: dict[str, Dispatcher] = {}

        def farm_for(spec: JobSpec) -> ClientFarm:
            fp = FootShape.from_level(spec.model.fe_mesh).fingerprint
            if fp not in dispatchers:  # direct FE jobs go to the workers of that FE model
                dispatchers[fp] = Dispatcher(svc.session, svc.keys, fp)
            return surrogate_farm(svc.session, svc.keys, spec, dispatchers[fp])

        coordinator = Coordinator(svc, book, farm_for)
        coordinator.start()
        svc.ready(extra={"jobs": len(book.jobs), "resumed": coordinator.queue.qsize()})
        try:
            svc.wait()
        finally:
            coordinator.close()
            for d in dispatchers.values():
                d.close()
    return 0
