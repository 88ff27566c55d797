"""The job service over a real router: queue, cancel, status, result, progress, bad requests.
The foot is the analytic one (tests/coordinator/test_job.py's AnalyticFarm); the service, its
wire and the job runner are real."""

import json
import sys
import threading
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_job import AnalyticFarm  # noqa: E402

from coordinator.client import watch_job  # noqa: E402
from coordinator.jobbook import JobBook  # noqa: E402
from coordinator.service import Coordinator  # noqa: E402
from services.rpc import call  # noqa: E402
from services.runtime import Service  # noqa: E402

pytestmark = pytest.mark.integration

JOB = "[simulation]\ndt = 3.4e-4\n[sqp]\nmax_iterations = {n}\n"


@pytest.fixture
def service(router, namespace, tmp_path):
    with Service("coordinator", namespace=namespace, connect=[router.endpoint]) as svc:
        c = Coordinator(svc, JobBook(tmp_path / "book.json"), lambda spec: AnalyticFarm())
        c.start()
        yield c
        c.close()


def ask(session, key, body):
    for _ in range(50):
        r = call(session, key, body, timeout=30.0)
        if r.status != "no_replier":
            return r
    return r


def test_queue_cancel_and_result(service, session, tmp_path):
    keys = service.svc.keys

    def submit(name, n):
        body = {"job": JOB.format(n=n), "output": str(tmp_path / name)}
        return ask(session, keys.jobs_submit, body).unwrap()

    a = submit("a", 5)
    b = submit("b", 1)
    assert b["queued"] == 1
    assert ask(session, keys.job(b["job_id"], "cancel"), {}).unwrap()["state"] == "cancelled"
    c = submit("c", 1)

    started = threading.Event()

    def cancel_a_once_running(u):
        if u.get("phase") == "optimisation" and not started.is_set():
            started.set()
            ask(session, keys.job(a["job_id"], "cancel"), {}).unwrap()

    assert watch_job(session, keys, a["job_id"], cancel_a_once_running)["state"] == "cancelled"
    assert (tmp_path / "a" / "checkpoint.json").exists()
    assert not (tmp_path / "a" / "result.json").exists()
    assert ask(session, keys.job(a["job_id"], "result"), {}).error == "JobNotFinished"
    assert not (tmp_path / "b").exists()  # cancelled while queued: never ran

    updates = []
    final = watch_job(session, keys, c["job_id"], updates.append)
    assert final["state"] == "done" and final["output"] == str(tmp_path / "c")
    result = ask(session, keys.job(c["job_id"], "result"), {}).unwrap()
    assert result == json.loads((tmp_path / "c" / "result.json").read_text())
    assert result["iterations"] == 1 and result["jump_height"] > result["initial_jump_height"]
    assert any(u.get("iteration") == 1 for u in updates)
    book = json.loads((tmp_path / "book.json").read_text())["jobs"]
    assert {j["state"] for j in book.values()} == {"cancelled", "done"}


def test_bad_requests_are_typed_errors(service, session, tmp_path):
    keys = service.svc.keys
    r = ask(session, keys.jobs_submit, {"job": '[model]\nfe_mesh = "huge"', "output": "/x"})
    assert r.error == "JobFileError" and r.message.startswith("model.fe_mesh:")
    r = ask(session, keys.jobs_submit, {"job": "name = [", "output": "/x"})
    assert r.error == "JobFileError" and r.message.startswith("file:")
    assert ask(session, keys.jobs_submit, {"output": "/x"}).error == "SchemaError"
    assert ask(session, keys.job("missing-1", "status"), {}).error == "JobNotFound"
    assert ask(session, keys.job("missing-1", "cancel"), {}).error == "JobNotFound"
    # still serving
    ok = ask(session, keys.jobs_submit, {"job": JOB.format(n=1), "output": str(tmp_path / "r")})
    assert ok.ok
    # closing the coordinator mid-job leaves the job queued in the book, for the next one
    service.close(timeout=60)
    book = JobBook(tmp_path / "book.json")
    assert book.unfinished() == [ok.body["job_id"]]
    assert book.get(ok.body["job_id"])["state"] == "queued"
