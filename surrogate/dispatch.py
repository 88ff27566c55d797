"""The FE worker pool: each job goes to exactly one idle worker, on that worker's own key.

Workers are discovered by their liveliness tokens (`…/workers/<id>`, watched with history): a new
token makes a worker usable at once, a vanished one drops it. The dispatcher owns scheduling: it
keeps the idle/busy sets under one condition variable, hands each job to the longest-idle worker,
and never sends to a shared key (Zenoh has no competing-consumer queries, docs/architecture.md).

A job is retried on another worker when its call ends with no reply (the worker died), times
out, or gets no progress reply (heartbeat) for `stall_timeout` s (a hung solver keeps its token).
That worker is quarantined until its token reappears (the get can end a few ms before the
token's DELETE arrives) or, after a stall, until its late reply arrives (which is dropped).
An error reply is the job's answer (NotConverged, PoseOutsideEnvelope,
...) and is not retried, except FingerprintMismatch: that worker runs another FE model and is
set aside for good. FE jobs are pure functions of their input, so a retry gives the identical
result. The age of each worker's last heartbeat shows in `status()`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.contract import FEJob, FEResult, FESolveError
from services.keys import Keys
from services.liveliness import watch
from services.rpc import ERROR, OK, RpcResult, call


@dataclass
class _Worker:
    id: str
    state: str = "idle"  # idle | busy | quarantined | foreign
    solves: int = 0
    failures: int = 0
    last_beat: float = 0.0


class Dispatcher:
    """Runs FE jobs on the farm's workers; `solve(jobs)` is a `surrogate.core.Solve`."""

    def __init__(
        self,
        session: Any,
        keys: Keys,
        fingerprint: str | None,
        *,
        job_timeout: float = 300.0,
        time_limit: float = 240.0,
        max_attempts: int = 6,
        wait_for_worker: float = 600.0,
        stall_timeout: float = 30.0,
        max_parallel: int = 64,
    ) -> None:
        self._session = session
        self._keys = keys
        self.fingerprint = fingerprint
        self.job_timeout = job_timeout
        self.time_limit = time_limit
        self.max_attempts = max_attempts
        self.wait_for_worker = wait_for_worker
        self.stall_timeout = stall_timeout
        self._cond = threading.Condition()
        self._workers: dict[str, _Worker] = {}
        self._idle: list[str] = []  # longest idle first
        self._waiting = 0
        self._draining = False
        self.jobs_done = 0
        self.retries = 0
        self._pool = ThreadPoolExecutor(max_parallel, thread_name_prefix="fe-job")
        # calls run apart from jobs, so a stalled call can be abandoned while it times out
        self._calls = ThreadPoolExecutor(2 * max_parallel, thread_name_prefix="fe-call")
        self._watch = watch(session, keys.workers_glob, self._appear, self._disappear)

    # -- liveliness (Zenoh thread: short, lock only) --
    def _appear(self, key: str) -> None:
        wid = self._keys.worker_id_of(key)
        with self._cond:
            w = self._workers.setdefault(wid, _Worker(wid))
            if w.state in ("quarantined", "idle") and wid not in self._idle:
                w.state = "idle"
                self._idle.append(wid)
                self._cond.notify_all()

    def _disappear(self, key: str) -> None:
        wid = self._keys.worker_id_of(key)
        with self._cond:
            w = self._workers.pop(wid, None)
            if wid in self._idle:
                self._idle.remove(wid)
            if w is not None and w.state == "busy":
                # its call will end with no reply; keep the record so release() finds it
                w.state = "gone"
                self._workers[wid] = w

    # -- scheduling --
    def _acquire(self) -> str | None:
        deadline = time.monotonic() + self.wait_for_worker
        with self._cond:
            self._waiting += 1
            try:
                while not self._idle:
                    left = deadline - time.monotonic()
                    if left <= 0 or (self._draining and not self._any_busy()):
                        return None
                    self._cond.wait(left)
                wid = self._idle.pop(0)
                self._workers[wid].state = "busy"
                return wid
            finally:
                self._waiting -= 1

    def _any_busy(self) -> bool:
        return any(w.state == "busy" for w in self._workers.values())

    def _release(self, wid: str, outcome: str) -> None:
        with self._cond:
            w = self._workers.get(wid)
            if w is None:
                return
            if w.state == "gone":
                del self._workers[wid]
            elif outcome == "ok":
                w.state = "idle"
                self._idle.append(wid)
            else:
                w.state = outcome  # quarantined until its token reappears, or foreign
            self._cond.notify_all()

    def _beat(self, wid: str) -> None:
        w = self._workers.get(wid)
        if w is not None:
            w.last_beat = time.monotonic()

    def _watched_call(self, wid: str, body: dict[str, Any]) -> RpcResult | None:
        """The worker's answer, or None when its heartbeat stopped for `stall_timeout` s (a hung
        solver keeps its liveliness token; its late reply, if any, is dropped)."""
        self._beat(wid)  # the job's start counts as the first sign of life
        fut = self._calls.submit(
            call,
            self._session,
            self._keys.worker_solve(wid),
            body,
            timeout=self.job_timeout,
            on_progress=lambda _b: self._beat(wid),
        )
        while True:
            try:
                return fut.result(timeout=min(1.0, self.stall_timeout / 4))
            except FutureTimeout:
                w = self._workers.get(wid)
                gone = w is None or w.state == "gone"  # its token went: no reply will come
                if gone or time.monotonic() - w.last_beat > self.stall_timeout:
                    # a frozen host keeps its token, so no token event will free it: its late
                    # reply, if one comes, shows it alive and puts it back in the pool
                    fut.add_done_callback(lambda f: self._readmit(wid, f.result()))
                    return None

    def _readmit(self, wid: str, late: RpcResult) -> None:
        if late.status not in (OK, ERROR):
            return
        with self._cond:
            w = self._workers.get(wid)
            if w is not None and w.state == "quarantined" and wid not in self._idle:
                w.state = "idle"
                self._idle.append(wid)
                self._cond.notify_all()

    def _run(self, job: FEJob) -> FEResult | FESolveError:
        body = {
            "pose": list(job.pose),
            "warm_start": job.warm_start,
            "fingerprint": self.fingerprint,
            "time_limit": self.time_limit,
        }
        for attempt in range(self.max_attempts):
            wid = self._acquire()
            if wid is None:
                why = (
                    "the surrogate is stopping and no FE worker is left"
                    if self._draining
                    else f"no idle FE worker within {self.wait_for_worker} s"
                )
                return FESolveError(job.pose, "NoWorkers", why)
            outcome = "ok"
            try:
                res = self._watched_call(wid, body)
                if res is not None and res.status == OK:
                    b = res.body
                    with self._cond:
                        self._workers[wid].solves += 1
                        self.jobs_done += 1
                    return FEResult(
                        tuple(float(v) for v in np.asarray(b["values"], dtype=float)),
                        float(b["seconds"]),
                        int(b["newton_iterations"]),
                        str(b["worker"]),
                        b.get("state"),
                    )
                if res is not None and res.status == ERROR:
                    if res.error != "FingerprintMismatch":
                        return FESolveError(job.pose, res.error, res.message or "")
                    outcome = "foreign"
                else:  # no reply (died), timeout (hung) or stalled heartbeat
                    outcome = "quarantined"
                with self._cond:
                    self._workers[wid].failures += 1
                    self.retries += 1
            finally:
                self._release(wid, outcome)
            time.sleep(min(0.05 * 2**attempt, 1.0))
        return FESolveError(
            job.pose, "Unavailable", f"no worker finished it in {self.max_attempts} attempts"
        )

    def solve(self, jobs: Sequence[FEJob]) -> list[FEResult | FESolveError]:
        """Run the jobs in parallel on idle workers; results in job order."""
        return list(self._pool.map(self._run, jobs))

    def status(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._cond:
            workers = [
                {
                    "id": w.id,
                    "state": w.state,
                    "solves": w.solves,
                    "failures": w.failures,
                    "heartbeat_age_s": round(now - w.last_beat, 3) if w.last_beat else None,
                }
                for w in sorted(self._workers.values(), key=lambda w: w.id)
            ]
            return {
                "workers": workers,
                "idle": sum(w["state"] == "idle" for w in workers),
                "busy": sum(w["state"] == "busy" for w in workers),
                "queue": self._waiting,
                "jobs_done": self.jobs_done,
                "retries": self.retries,
            }

    def drain(self) -> None:
        """Stop waiting for workers that may come: from now on a job that finds no idle worker
        waits only while another is busy (it may free up), else fails at once (NoWorkers). For
        a graceful stop, where the jobs in hand finish if their workers can still answer."""
        with self._cond:
            self._draining = True
            self._cond.notify_all()

    def close(self) -> None:
        self._watch.undeclare()
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._calls.shutdown(wait=False, cancel_futures=True)
