"""The farm end to end: real router, real surrogate service, real FE worker processes (coarse mesh).

Poses are shallow (0.5-1 mm below contact onset) so each coarse solve takes a fraction of a second.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from services.keys import Keys
from services.rpc import call
from surrogate.client import SurrogateClient
from workers.foot import FootModel

pytestmark = pytest.mark.integration
MODEL = FootModel.from_level("coarse")


def pose(theta: float, depth: float) -> np.ndarray:
    """The pose at foot_angle theta whose undeformed skin is `depth` [m] below the ground."""
    onset = float(MODEL.indentation(np.array([[0.0, theta]]))[0])
    return np.array([onset - depth, theta])


BASE = pose(0.1, 0.0006)


def batch(n: int, seed: int, spread: float = 2e-4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return BASE + rng.uniform(-1, 1, (n, 2)) * [spread, 10 * spread]


def query(session, ns: str, poses: np.ndarray, timeout: float = 120.0):
    return call(session, Keys(ns).surrogate_query, {"poses": poses}, timeout=timeout)


def status(session, ns: str, role: str, child) -> dict:
    # a queryable declared just before READY may take a moment to reach this session's router
    for _ in range(50):
        res = call(session, Keys(ns).status(role, child.info["id"]), {}, timeout=5.0)
        if res.status != "no_replier":
            break
        time.sleep(0.1)
    return res.unwrap()


def wait_workers(session, ns, sur, n: int, timeout: float = 20.0) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        st = status(session, ns, "surrogate", sur)
        if len(st["workers"]) >= n:
            return st
        time.sleep(0.1)
    raise AssertionError(f"surrogate sees {st['workers']}, wanted {n} workers")


def terminate(*children) -> None:
    for child in children:
        os.kill(child.proc.pid, signal.SIGTERM)
    for child in children:
        child.proc.wait(timeout=20)


def start_farm(spawn, db, workers: int = 2, *extra: str):
    sur = spawn("surrogate", "--db", str(db), "--mesh", "coarse", *extra)
    ws = [spawn("worker", "--mesh", "coarse") for _ in range(workers)]
    return sur, ws


def test_misses_hits_restart_and_bad_input(spawn, session, namespace, tmp_path) -> None:
    db = tmp_path / "farm.sqlite"
    sur, workers = start_farm(spawn, db)
    wait_workers(session, namespace, sur, 2)
    from services.codec import unpack

    published = []
    sub = session.declare_subscriber(
        Keys(namespace).surrogate_points, lambda s: published.append(unpack(s.payload.to_bytes()))
    )
    poses = batch(12, seed=1)
    first = query(session, namespace, poses).unwrap()
    assert "fe" in first["source"] and all(s in ("fe", "surrogate") for s in first["source"])
    assert (np.asarray(first["values"])[:, 0] > 0).all()  # compressed: upward force
    end = time.monotonic() + 5
    while sum(len(m["poses"]) for m in published) < first["n_points"]:
        assert time.monotonic() < end, published
        time.sleep(0.05)
    sub.undeclare()
    got = np.concatenate([m["poses"] for m in published])
    fe_rows = [i for i, s in enumerate(first["source"]) if s == "fe"]
    assert published[0]["start"] == 0 and len(got) == first["n_points"]
    assert {tuple(p) for p in got} <= {tuple(p) for p in poses[fe_rows]}
    again = query(session, namespace, poses).unwrap()
    # every pose is now a stored FE point or predicted from them
    assert again["n_points"] == first["n_points"]
    st = status(session, namespace, "surrogate", sur)
    assert st["fe"] >= 1 and sum(w["solves"] for w in st["workers"]) == st["solves"]
    # no contact -> exact zero, no FE
    air = query(session, namespace, np.array([pose(0.0, -0.01)])).unwrap()
    assert air["source"] == ["exact"] and np.asarray(air["values"]).tolist() == [[0, 0, 0, 0]]
    # malformed and outside the envelope -> typed error replies, service alive
    bad = call(session, Keys(namespace).surrogate_query, {"poses": [[np.nan, 0.0]]}, timeout=10)
    assert bad.status == "error" and bad.error == "SchemaError" and "non-finite" in bad.message
    one = np.array([pose(0.0, 0.005)])
    for ahead, says in (
        (np.zeros((2, 1, 2)), "'ahead'"),  # not one row of candidates per pose
        (np.full((1, 1, 2), np.nan), "non-finite"),
        (np.zeros((1, 65, 2)), "at most 64"),
    ):
        bad = call(session, Keys(namespace).surrogate_query, {"poses": one, "ahead": ahead},
                   timeout=10)  # fmt: skip
        assert bad.status == "error" and bad.error == "SchemaError" and says in bad.message
    deep = query(session, namespace, np.array([pose(0.0, 0.03)]))
    assert deep.status == "error" and deep.error == "PoseOutsideEnvelope"
    assert "pose 0" in deep.message
    # restart the service on the same database: same answers, no new solves
    terminate(sur)
    sur2 = spawn("surrogate", "--db", str(db), "--mesh", "coarse")
    wait_workers(session, namespace, sur2, 2)
    third = query(session, namespace, poses).unwrap()
    np.testing.assert_array_equal(np.asarray(third["values"]), np.asarray(again["values"]))
    assert status(session, namespace, "surrogate", sur2)["solves"] == 0


def test_worker_killed_mid_solve_and_third_worker_joins(spawn, session, namespace, tmp_path):
    sur, (w1, w2) = start_farm(spawn, tmp_path / "k.sqlite", 2, "--round-size", "2")
    wait_workers(session, namespace, sur, 2)
    # deeper poses: solves of a second or more; kill whichever worker took the first one
    deep = np.array([pose(0.0, 0.004), pose(0.0, 0.0041)])
    from concurrent.futures import ThreadPoolExecutor

    by_id = {w.info["id"]: w for w in (w1, w2)}
    with ThreadPoolExecutor(1) as pool:
        fut = pool.submit(query, session, namespace, deep, 180.0)
        end = time.monotonic() + 30
        while True:
            busy = [
                w["id"]
                for w in status(session, namespace, "surrogate", sur)["workers"]
                if w["state"] == "busy"
            ]
            if busy:
                break
            assert time.monotonic() < end, "no worker ever became busy"
            time.sleep(0.05)
        victim = by_id[busy[0]]
        victim.proc.kill()
        got = fut.result().unwrap()
    assert got["source"] == ["fe", "fe"]
    st = status(session, namespace, "surrogate", sur)
    assert st["retries"] >= 1
    # the retried job gives exactly what an in-process solve of the same job gives
    model = MODEL
    # round 1 solves pose 0 cold; pose 1 lies within the round separation, so round 2 solves
    # it warm-started from pose 0's stored state
    first = model.solve(float(deep[0, 0]), float(deep[0, 1]))
    second = model.solve(float(deep[1, 0]), float(deep[1, 1]), warm_start=first.state)
    direct = [first.values, second.values]
    np.testing.assert_array_equal(np.asarray(got["values"]), np.array(direct))
    w3 = spawn("worker", "--mesh", "coarse")
    end = time.monotonic() + 20
    while w3.info["id"] not in [
        w["id"] for w in status(session, namespace, "surrogate", sur)["workers"]
    ]:
        assert time.monotonic() < end, "the third worker never appeared"
        time.sleep(0.1)
    spread = np.array([pose(t, 0.0006) for t in (0.1, 0.12, 0.14, 0.16)])
    assert query(session, namespace, spread).unwrap()["source"] == ["fe"] * 4
    assert status(session, namespace, "worker", w3)["solves"] >= 1


def run_sequence(spawn, session, namespace, db, workers: int) -> tuple[list, np.ndarray]:
    sur, ws = start_farm(spawn, db, workers, "--round-size", "3")
    wait_workers(session, namespace, sur, workers)
    out = []
    for seed in range(3):
        r = query(session, namespace, batch(9, seed=seed, spread=1e-3)).unwrap()
        out.append((np.asarray(r["values"]), r["source"]))
    terminate(sur, *ws)
    from surrogate.store import Store

    store = Store(db)
    (fp,) = store.fingerprints()
    return out, store.table(fp).load()["values"]


def test_same_answers_and_database_with_one_and_two_workers(spawn, session, namespace, tmp_path):
    a, da = run_sequence(spawn, session, namespace, tmp_path / "one.sqlite", 1)
    b, dbv = run_sequence(spawn, session, namespace, tmp_path / "two.sqlite", 2)
    np.testing.assert_array_equal(da, dbv)
    for (va, sa), (vb, sb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(va, vb)
        assert list(sa) == list(sb)


def client_sequence(spawn, session, namespace, db, replica: bool):
    sur, ws = start_farm(spawn, db, 2, "--round-size", "3")
    wait_workers(session, namespace, sur, 2)
    client = SurrogateClient(session, Keys(namespace), replica=replica)
    answers = []
    for seed in (0, 1, 0, 2):  # seed 0 twice: the second time all hits
        poses = batch(10, seed=seed, spread=1e-3)
        values, source = client.predict(poses)
        answers.append((values, source))
    # the last batch's misses grew the database after its hits were predicted, so ask again
    # until nothing new is solved: then FootLoads must give exactly that answer
    for _ in range(3):
        again, source = client.predict(poses)
        if "fe" not in source:
            break
    answers.append((again, source))
    loads = client.loads(poses[:, 0], poses[:, 1])
    n_points = status(session, namespace, "surrogate", sur)["points"]
    terminate(sur, *ws)
    return answers, loads, client, n_points


def test_read_replica_gives_the_service_answers_and_saves_round_trips(
    spawn, session, namespace, tmp_path
) -> None:
    direct, _, d_client, _ = client_sequence(
        spawn, session, namespace, tmp_path / "a.sqlite", False
    )
    local, loads, r_client, n_points = client_sequence(
        spawn, session, namespace, tmp_path / "b.sqlite", True
    )
    for (va, sa), (vb, sb) in zip(direct, local, strict=True):
        np.testing.assert_array_equal(va, vb)
        assert list(sa) == list(sb)
    np.testing.assert_array_equal(loads, local[-1][0])  # FootLoads: the same answers
    assert len(r_client.replica) == list(n_points.values())[0]  # replica == service database
    assert r_client.counters.local > 0  # hits and exact zeros answered in process
    assert r_client.counters.round_trips < d_client.counters.round_trips
    assert r_client.counters.hits == d_client.counters.hits
