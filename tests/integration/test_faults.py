"""Faults of the whole farm: real router, real surrogate, worker and coordinator processes.

Each test runs one fixed workload and breaks something while it runs: kill -9 or SIGSTOP a busy
worker, restart the router, kill -9 the surrogate, SIGTERM a service. The workload is a loop of
batched surrogate queries through the coordinator's client (SurrogateClient with its read
replica), so a fault lands in the middle of an FE round in a few seconds; the undisturbed
workload (run once per module) is the reference. Full optimisation jobs are the slow tests.

What "nothing lost, nothing duplicated" means here: the database holds each solved pose once,
the client's replica (every point whose answer was sent) is a prefix of it, and SQLite's
integrity check passes.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from conftest import Spawner, start_router

from services.config import open_session, session_config
from services.keys import Keys
from services.rpc import call
from surrogate.client import SurrogateClient
from surrogate.store import Store
from workers.foot import FootModel

pytestmark = pytest.mark.integration
MODEL = FootModel.from_level("coarse")


def pose(theta: float, depth: float) -> list[float]:
    """The pose at foot_angle theta whose undeformed skin is `depth` [m] below the ground."""
    onset = float(MODEL.indentation(np.array([[0.0, theta]]))[0])
    return [onset - depth, theta]


# four batches of misses 0.2 mm apart: cold solves first (25-40 Newton iterations), then warm
THETAS = (-0.1, -0.05, 0.0, 0.05)
WORKLOAD = [np.array([pose(t, d) for t in THETAS]) for d in (0.004, 0.0042, 0.0044, 0.0046)]


def status(session, ns: str, role: str, sid: str, timeout: float = 5.0) -> dict:
    for _ in range(100):  # a just-declared queryable may need a moment to be routed
        res = call(session, Keys(ns).status(role, sid), {}, timeout=timeout)
        if res.status != "no_replier":
            return res.unwrap()
        time.sleep(0.1)
    return res.unwrap()


def wait_for(predicate, timeout: float, what: str, step: float = 0.05):
    end = time.monotonic() + timeout
    while True:
        got = predicate()
        if got:
            return got
        assert time.monotonic() < end, f"not within {timeout} s: {what}"
        time.sleep(step)


def start_surrogate(spawn: Spawner, db, *extra: str, router=None):
    return spawn(
        "surrogate", "--db", str(db), "--mesh", "coarse", "--round-size", "2", *extra, router=router
    )


def start_farm(spawn: Spawner, session, db, *, workers=2, sur_args=(), worker_args=(), router=None):
    sur = start_surrogate(spawn, db, *sur_args, router=router)
    ws = [spawn("worker", "--mesh", "coarse", *worker_args, router=router) for _ in range(workers)]
    ns = spawn.namespace
    wait_for(
        lambda: len(status(session, ns, "surrogate", sur.info["id"])["workers"]) >= workers,
        30,
        "the surrogate sees its workers",
    )
    return sur, ws


def run_workload(client: SurrogateClient, done: list | None = None) -> list:
    """(values, source) of each batch; `done` gets each answer as it comes."""
    out = [] if done is None else done
    for poses in WORKLOAD:
        out.append(client.predict(poses))
    return out


def database(db) -> dict[str, np.ndarray]:
    store = Store(db)
    try:
        (fp,) = store.fingerprints()
        return store.table(fp).load()
    finally:
        store.close()


def assert_consistent(db, replica) -> dict[str, np.ndarray]:
    """SQLite intact, no pose twice, the replica (every answered point) a prefix of it."""
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    data = database(db)
    poses = data["poses"]
    assert len(np.unique(poses, axis=0)) == len(poses), "a pose stored twice"
    n = len(replica)
    rows = np.arange(n)
    np.testing.assert_array_equal(poses[:n], replica.poses_at(rows))
    np.testing.assert_array_equal(data["values"][:n], replica.values_at(rows))
    return data


def busy_worker(session, ns: str, sur_id: str, timeout: float = 30.0) -> str:
    def busy():
        ws = status(session, ns, "surrogate", sur_id)["workers"]
        return [w["id"] for w in ws if w["state"] == "busy"]

    return wait_for(busy, timeout, "a worker becomes busy", step=0.02)[0]


def in_background(fn, *args):
    pool = ThreadPoolExecutor(1)
    fut = pool.submit(fn, *args)
    pool.shutdown(wait=False)
    return fut


@pytest.fixture(scope="module")
def reference(router, tmp_path_factory):
    """The undisturbed workload: answers per batch and the database it leaves."""
    spawn = Spawner(router, "t-ref-" + os.urandom(4).hex())
    db = tmp_path_factory.mktemp("reference") / "ref.sqlite"
    with open_session(session_config("client", connect=[router.endpoint])) as s:
        try:
            start_farm(spawn, s, db)
            answers = run_workload(SurrogateClient(s, Keys(spawn.namespace)))
        finally:
            spawn.stop()
    return answers, database(db)


def assert_same_as_reference(answers, data, reference) -> None:
    ref_answers, ref_data = reference
    assert len(answers) == len(ref_answers)
    for (v, s), (rv, rs) in zip(answers, ref_answers, strict=True):
        np.testing.assert_array_equal(v, rv)
        assert list(s) == list(rs)
    np.testing.assert_array_equal(data["poses"], ref_data["poses"])
    np.testing.assert_array_equal(data["values"], ref_data["values"])


def test_reference_workload_solves_and_hits(reference) -> None:
    answers, data = reference
    sources = [s for _, batch in answers for s in batch]
    assert sources.count("fe") == len(data["poses"]) >= 8  # each miss solved once
    assert set(sources) <= {"fe", "surrogate"}
    assert (data["values"][:, 0] > 0).all()  # compressed feet push up


def test_worker_kill9_mid_solve_gives_the_undisturbed_answers(
    spawn, session, namespace, tmp_path, reference
) -> None:
    db = tmp_path / "db.sqlite"
    sur, ws = start_farm(spawn, session, db)
    client = SurrogateClient(session, Keys(namespace))
    fut = in_background(run_workload, client)
    victim = busy_worker(session, namespace, sur.info["id"])
    os.kill(next(w for w in ws if w.info["id"] == victim).proc.pid, signal.SIGKILL)
    answers = fut.result(timeout=180)
    st = status(session, namespace, "surrogate", sur.info["id"])
    assert st["retries"] >= 1 and victim not in [w["id"] for w in st["workers"]]
    data = assert_consistent(db, client.replica)
    assert len(client.replica) == len(data["poses"])
    assert_same_as_reference(answers, data, reference)


def test_worker_sigstop_is_detected_and_its_late_reply_ignored(
    spawn, session, namespace, tmp_path, reference
) -> None:
    # beats 20 times per stall timeout: only the SIGSTOP stops them, not a loaded machine
    stall = 1.0
    db = tmp_path / "db.sqlite"
    sur, ws = start_farm(
        spawn,
        session,
        db,
        sur_args=("--stall-timeout", str(stall)),
        worker_args=("--heartbeat", "0.05"),
    )
    sid = sur.info["id"]
    client = SurrogateClient(session, Keys(namespace))
    fut = in_background(run_workload, client)
    victim_id = busy_worker(session, namespace, sid)
    victim = next(w for w in ws if w.info["id"] == victim_id)

    def set_aside() -> dict | None:
        """The victim's state once its job was given up (it is no longer busy)."""
        st = status(session, namespace, "surrogate", sid)
        states = {w["id"]: w["state"] for w in st["workers"]}
        given_up = st["retries"] >= 1 and states.get(victim_id) != "busy"
        return {"state": states.get(victim_id, "not listed")} if given_up else None

    os.kill(victim.proc.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        victim_state = wait_for(set_aside, 60, "the stalled job is retried", step=0.02)
        detected = time.monotonic() - t0
    finally:
        # at once: the sooner it runs again, the surer its link lease (3 s) has not run out,
        # so that its session lives on and its late reply is sent
        os.kill(victim.proc.pid, signal.SIGCONT)
    # found out by its silence, not by its link: the surrogate still lists it (its token is
    # there), set aside until its late reply
    assert victim_state == {"state": "quarantined"}, (victim_state, detected)
    answers = fut.result(timeout=180)
    data = assert_consistent(db, client.replica)
    assert_same_as_reference(answers, data, reference)

    # the frozen worker did finish its solve and reply: counted by itself, not by the surrogate
    def victim_seen_by_surrogate() -> dict:
        return next(
            w
            for w in status(session, namespace, "surrogate", sid)["workers"]
            if w["id"] == victim_id
        )

    # alive after all (its token never went): back in the pool once its late reply came
    wait_for(lambda: victim_seen_by_surrogate()["state"] == "idle", 10, "the worker is re-admitted")
    mine = status(session, namespace, "worker", victim_id)["solves"]
    assert mine == victim_seen_by_surrogate()["solves"] + 1
    print(f"SIGSTOP detected after {detected:.2f} s (stall timeout {stall} s)")


def test_router_restart_mid_query_the_workload_continues(
    spawn, namespace, tmp_path, reference
) -> None:
    router = start_router()
    endpoint = router.endpoint
    db = tmp_path / "db.sqlite"
    s = open_session(session_config("client", connect=[endpoint]))
    try:
        sur, _ = start_farm(spawn, s, db, router=router)
        client = SurrogateClient(s, Keys(namespace))
        done: list = []
        fut = in_background(run_workload, client, done)
        wait_for(lambda: len(done) >= 1, 60, "the first batch is answered")
        busy_worker(s, namespace, sur.info["id"])
        router = router.restart()  # same port, new process
        answers = fut.result(timeout=240)
        assert len(answers) == len(WORKLOAD)
        data = assert_consistent(db, client.replica)
        assert len(client.replica) == len(data["poses"])
        ref_answers, _ = reference
        # answers sent before the restart are the undisturbed ones
        np.testing.assert_array_equal(answers[0][0], ref_answers[0][0])
        for v, src in answers:
            assert (v[:, 0] > 0).all() and set(src) <= {"fe", "surrogate"}
        assert sur.proc.poll() is None  # the same surrogate process, reconnected
    finally:
        s.close()
        router.stop()


def test_surrogate_kill9_mid_query_then_restart(spawn, session, namespace, tmp_path) -> None:
    db = tmp_path / "db.sqlite"
    sur, _ = start_farm(spawn, session, db)
    client = SurrogateClient(session, Keys(namespace))
    done: list = []
    fut = in_background(run_workload, client, done)
    wait_for(lambda: len(done) >= 1, 60, "the first batch is answered")
    busy_worker(session, namespace, sur.info["id"])
    answered = len(client.replica)
    os.kill(sur.proc.pid, signal.SIGKILL)
    sur.proc.wait(timeout=10)
    # the database as the killed process left it: intact, every answered point in it
    assert len(assert_consistent(db, client.replica)["poses"]) >= answered > 0
    start_surrogate(spawn, db)
    answers = fut.result(timeout=180)
    assert len(answers) == len(WORKLOAD)
    data = assert_consistent(db, client.replica)
    assert len(client.replica) == len(data["poses"])


def test_sigterm_worker_and_surrogate_finish_their_work_and_exit_zero(
    spawn, session, namespace, tmp_path, reference
) -> None:
    db = tmp_path / "db.sqlite"
    sur, ws = start_farm(spawn, session, db, workers=2)
    sid = sur.info["id"]
    client = SurrogateClient(session, Keys(namespace))
    done: list = []
    fut = in_background(run_workload, client, done)
    # SIGTERM to a busy worker: it finishes and answers the solve in hand, then exits 0
    victim = busy_worker(session, namespace, sid)
    w = next(w for w in ws if w.info["id"] == victim)
    w.proc.send_signal(signal.SIGTERM)
    assert w.proc.wait(timeout=30) == 0
    wait_for(lambda: len(done) >= 3, 120, "three batches answered")
    st = status(session, namespace, "surrogate", sid)
    # its solve in hand was answered; a job sent to it in the instant it stopped is handed back
    assert st["retries"] <= 1
    # SIGTERM to the surrogate while it solves: the query in hand is answered, stored, exit 0
    busy_worker(session, namespace, sid)
    before = len(done)
    sur.proc.send_signal(signal.SIGTERM)
    assert sur.proc.wait(timeout=60) == 0
    wait_for(lambda: len(done) > before, 5, "the query in hand is answered")
    data = assert_consistent(db, client.replica)
    assert len(client.replica) == len(data["poses"])  # what was stored was also answered
    start_surrogate(spawn, db)
    answers = fut.result(timeout=180)
    data = assert_consistent(db, client.replica)
    assert_same_as_reference(answers, data, reference)


def test_sigterm_to_the_surrogate_after_its_router_died_exits_at_once(spawn, tmp_path) -> None:
    """The query in hand cannot finish (its worker is out of reach, no other will come): the
    surrogate fails it and exits 0 instead of waiting for a worker (wait_for_worker, 600 s; it
    outlived its farm by minutes when a farm's parent was killed)."""
    router = start_router()
    s = open_session(session_config("client", connect=[router.endpoint]))
    try:
        sur, _ = start_farm(spawn, s, tmp_path / "db.sqlite", workers=1, router=router)
        client = SurrogateClient(s, Keys(spawn.namespace), retry_for=0.0)
        in_background(run_workload, client)
        busy_worker(s, spawn.namespace, sur.info["id"])
        router.stop()
        sur.proc.send_signal(signal.SIGTERM)
        assert sur.proc.wait(timeout=30) == 0
        assert "the surrogate is stopping and no FE worker is left" in spawn.output(sur)
    finally:
        s.close()
        router.stop()


# --- whole optimisation jobs (slow: about a minute per job on the shared 2-core machine) -------

JOB = """
name = "faults"
[model]
fe_mesh = "coarse"
[simulation]
dt = 3.4e-4
[sqp]
max_iterations = {iterations}
"""


def job_farm(spawn: Spawner, session, run, workers: int = 2):
    db = run / "db.sqlite"
    sur = spawn("surrogate", "--db", str(db), "--mesh", "coarse", "--preset", "guarded")
    ws = [spawn("worker", "--mesh", "coarse") for _ in range(workers)]
    coordinator = spawn("coordinator", "--state-dir", str(run / "state"))
    wait_for(
        lambda: (
            len(status(session, spawn.namespace, "surrogate", sur.info["id"])["workers"]) >= workers
        ),
        30,
        "the surrogate sees its workers",
    )
    return sur, ws, coordinator


def submit(session, ns: str, run, iterations: int) -> str:
    from services.rpc import wait_for_server

    key = Keys(ns).jobs_submit
    assert wait_for_server(session, key, timeout=30)
    body = {"job": JOB.format(iterations=iterations), "output": str(run / "out")}
    return call(session, key, body, timeout=30).unwrap()["job_id"]


def finished(session, ns: str, job_id: str) -> dict:
    from coordinator.client import watch_job

    final = watch_job(session, Keys(ns), job_id, lambda u: None)
    assert final["state"] == "done", final
    return final


@pytest.mark.slow
def test_optimisation_with_a_worker_killed_gives_the_undisturbed_result(
    router, session, tmp_path
) -> None:
    import json

    results = []
    for disturbed in (False, True):
        run = tmp_path / ("killed" if disturbed else "undisturbed")
        run.mkdir()
        spawn = Spawner(router, "t-job-" + os.urandom(4).hex())
        try:
            sur, ws, _ = job_farm(spawn, session, run)
            job_id = submit(session, spawn.namespace, run, iterations=1)
            if disturbed:  # the surrogate's workers are busy only in the optimisation
                victim = busy_worker(session, spawn.namespace, sur.info["id"], timeout=120)
                os.kill(next(w for w in ws if w.info["id"] == victim).proc.pid, signal.SIGKILL)
            finished(session, spawn.namespace, job_id)
            st = status(session, spawn.namespace, "surrogate", sur.info["id"])
            assert st["retries"] >= (1 if disturbed else 0)
        finally:
            spawn.stop()
        data = database(run / "db.sqlite")
        assert len(np.unique(data["poses"], axis=0)) == len(data["poses"]) > 0
        results.append((json.loads((run / "out" / "result.json").read_text()), data))
    (ref, ref_db), (got, got_db) = results
    assert got["jump_height"] == ref["jump_height"] and got["parameters"] == ref["parameters"]
    assert got["fe_calls"] == ref["fe_calls"] and got["database_size"] == ref["database_size"]
    np.testing.assert_array_equal(got_db["poses"], ref_db["poses"])
    np.testing.assert_array_equal(got_db["values"], ref_db["values"])


@pytest.mark.slow
def test_coordinator_sigterm_mid_job_exits_zero_and_the_job_resumes(
    spawn, session, namespace, tmp_path
) -> None:
    from coordinator.client import watch_job
    from coordinator.results import read_history

    _, _, coordinator = job_farm(spawn, session, tmp_path)
    job_id = submit(session, namespace, tmp_path, iterations=2)

    class Seen(Exception):
        pass

    def until_iteration_1(u):
        if u.get("iteration") == 1:
            raise Seen

    with pytest.raises(Seen):
        watch_job(session, Keys(namespace), job_id, until_iteration_1)
    coordinator.proc.send_signal(signal.SIGTERM)
    assert coordinator.proc.wait(timeout=120) == 0
    spawn("coordinator", "--state-dir", str(tmp_path / "state"))
    finished(session, namespace, job_id)
    out = tmp_path / "out"
    h = read_history(out)
    np.testing.assert_array_equal(h.index, np.arange(h.index.size))  # no call lost or doubled
    its = np.loadtxt(out / "iterates.csv", delimiter=",", skiprows=1, usecols=0)
    np.testing.assert_array_equal(its, [0, 1, 2])
