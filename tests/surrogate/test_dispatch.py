"""The dispatcher against a real router, with in-process simulated workers (each a real
queryable + liveliness token on its own key): one worker per job, retries, quarantine, stalls."""

from __future__ import annotations

import threading
import time

import pytest

from services.contract import FEJob, FEResult, FESolveError
from services.keys import Keys
from services.liveliness import declare_ready
from services.rpc import serve
from surrogate.dispatch import Dispatcher

pytestmark = pytest.mark.integration


class FingerprintMismatch(Exception):
    """Named like the worker's error: the dispatcher reads the type name from the reply."""


class SimWorker:
    """Answers after `delay` s (progress every `beat` s if set) or raises `error`; counts jobs.
    A `hung` one says nothing until release() (or stop()), however long that takes."""

    def __init__(
        self, session, keys: Keys, wid: str, delay=0.0, error=None, beat=None, hung=False
    ) -> None:
        self.wid, self.delay, self.error, self.seen = wid, delay, error, []
        self._lock = threading.Lock()
        self._released = threading.Event()

        def handler(body, ctx):
            with self._lock:
                self.seen.append(tuple(body["pose"]))
            if hung:
                self._released.wait(120)
            end = time.monotonic() + self.delay
            while time.monotonic() < end:
                if beat:
                    ctx.progress({"elapsed": 0.0})
                time.sleep(max(0.0, min(beat or 0.05, end - time.monotonic())))
            if self.error:
                raise self.error
            y, t = body["pose"]
            return {
                "values": [y, t, 0.0, 0.0],
                "seconds": self.delay,
                "newton_iterations": 1,
                "worker": self.wid,
            }

        self.server = serve(session, keys.worker_solve(wid), handler)
        self.token = declare_ready(session, keys.worker_token(wid))

    def release(self) -> None:
        self._released.set()

    def stop(self) -> None:
        self.release()
        self.token.undeclare()
        self.server.close()


def wait_idle(d: Dispatcher, n: int) -> None:
    end = time.monotonic() + 10
    while d.status()["idle"] < n:
        assert time.monotonic() < end, d.status()
        time.sleep(0.02)


def test_each_job_runs_on_exactly_one_worker(session, namespace) -> None:
    keys = Keys(namespace)
    workers = [SimWorker(session, keys, f"w{i}", delay=0.02) for i in range(3)]
    d = Dispatcher(session, keys, "fp")
    try:
        wait_idle(d, 3)
        jobs = [FEJob((0.07, 0.001 * i)) for i in range(30)]
        res = d.solve(jobs)
        assert [r.values[1] for r in res] == [j.pose[1] for j in jobs]  # job order kept
        seen = [p for w in workers for p in w.seen]
        assert sorted(seen) == sorted(j.pose for j in jobs)  # each job once, no fan-out
        assert all(len(w.seen) >= 1 for w in workers)
        assert d.status()["jobs_done"] == 30 and d.status()["retries"] == 0
    finally:
        d.close()
        for w in workers:
            w.stop()


def test_slow_worker_with_heartbeat_is_not_a_stall(session, namespace) -> None:
    """A job three stall timeouts long, beating 50 times per stall timeout: a loaded machine
    would have to hold one beat back for a whole second to call it a stall."""
    keys = Keys(namespace)
    slow = SimWorker(session, keys, "slow", delay=3.0, beat=0.02)
    d = Dispatcher(session, keys, "fp", stall_timeout=1.0)
    try:
        wait_idle(d, 1)
        (r,) = d.solve([FEJob((0.07, 0.0))])
        assert isinstance(r, FEResult) and d.status()["retries"] == 0
        assert d.status()["workers"][0]["heartbeat_age_s"] is not None
    finally:
        d.close()
        slow.stop()


def test_hung_and_foreign_workers_are_set_aside_errors_are_answers(session, namespace) -> None:
    keys = Keys(namespace)
    # no heartbeat, keeps its token, and no late reply (which would re-admit it) until the end
    hung = SimWorker(session, keys, "a-hung", hung=True)
    foreign = SimWorker(session, keys, "b-foreign", error=FingerprintMismatch("other model"))
    # the good worker answers at once, without beats: far within the stall timeout
    d = Dispatcher(session, keys, "fp", stall_timeout=2.0)
    good = None
    try:
        wait_idle(d, 2)
        good = SimWorker(session, keys, "c-good", delay=0.01)
        wait_idle(d, 3)
        res = d.solve([FEJob((0.07, 0.1)), FEJob((0.07, 0.2)), FEJob((0.07, 0.3))])
        assert all(isinstance(r, FEResult) for r in res), res
        states = {w["id"]: w["state"] for w in d.status()["workers"]}
        assert states == {"a-hung": "quarantined", "b-foreign": "foreign", "c-good": "idle"}
        assert d.status()["retries"] >= 2
        good.stop()
        bad = SimWorker(session, keys, "d-bad", error=ValueError("diverged"))
        wait_idle(d, 1)
        (r,) = d.solve([FEJob((0.07, 0.4))])
        assert isinstance(r, FESolveError) and r.kind == "ValueError" and "diverged" in str(r)
        assert len(bad.seen) == 1  # an application error is not retried
        bad.stop()
    finally:
        hung.release()  # its call ends: nothing waits on it at close
        d.close()
        hung.stop()
        foreign.stop()


def test_no_workers_is_a_typed_error(session, namespace) -> None:
    d = Dispatcher(session, Keys(namespace), "fp", wait_for_worker=0.3)
    try:
        (r,) = d.solve([FEJob((0.07, 0.0))])
        assert isinstance(r, FESolveError) and r.kind == "NoWorkers"
    finally:
        d.close()
