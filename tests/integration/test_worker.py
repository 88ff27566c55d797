"""`fefarm worker` on a real router: results, heartbeat progress replies, typed error replies."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.keys import Keys
from services.rpc import call
from workers.foot import FootModel

pytestmark = pytest.mark.integration
MODEL = FootModel.from_level("coarse")


def pose(theta: float, depth: float) -> list[float]:
    onset = float(MODEL.indentation(np.array([[0.0, theta]]))[0])
    return [onset - depth, theta]


def solve(session, ns, wid, body, timeout=120.0, on_progress=None):
    key = Keys(ns).worker_solve(wid)
    for _ in range(50):  # a just-declared queryable may need a moment to be routed
        res = call(session, key, body, timeout=timeout, on_progress=on_progress)
        if res.status != "no_replier":
            return res
        time.sleep(0.1)
    return res


def test_worker_solves_beats_and_names_errors(spawn, session, namespace) -> None:
    # beats far more often than the solve lasts (about 0.3 s here), on a fast machine too
    w = spawn("worker", "--mesh", "coarse", "--heartbeat", "0.002")
    wid = w.info["id"]
    assert w.info["fingerprint"] == MODEL.fingerprint
    beats = []
    long = pose(0.0, 0.004)  # the envelope's deep end: many Newton iterations
    res = solve(
        session,
        namespace,
        wid,
        {"pose": long, "fingerprint": MODEL.fingerprint},
        on_progress=beats.append,
    )
    body = res.unwrap()
    expect = MODEL.solve(*long)
    np.testing.assert_array_equal(np.asarray(body["values"]), expect.values)
    assert body["worker"] == wid and body["newton_iterations"] == expect.newton_iterations
    # progress replies while it solves, each with the time since the job started
    elapsed = [b["elapsed"] for b in beats]
    assert beats and elapsed[0] > 0 and elapsed == sorted(elapsed), elapsed
    # warm start from the returned state: same pose, converges at once to the same loads
    again = solve(session, namespace, wid, {"pose": long, "warm_start": body["state"]}).unwrap()
    np.testing.assert_allclose(np.asarray(again["values"]), expect.values, rtol=1e-6)
    assert again["newton_iterations"] < body["newton_iterations"]
    cases = [
        ({"pose": [np.nan, 0.0]}, "InvalidPose"),
        ({"pose": [0.07]}, "SchemaError"),
        ({"pose": pose(0.0, 0.05)}, "PoseOutsideEnvelope"),
        ({"pose": long, "fingerprint": "foot2d-other"}, "FingerprintMismatch"),
        ({"pose": long, "warm_start": {"u": np.zeros(3)}}, "InvalidState"),
    ]
    for body, error in cases:
        res = solve(session, namespace, wid, body, timeout=30.0)
        assert res.status == "error" and res.error == error, (body, res)
    st = call(session, Keys(namespace).status("worker", wid), {}, timeout=5.0).unwrap()
    assert st["solves"] == 2 and st["failed"] == len(cases) and st["busy"] is False
