"""Seeded fuzzing of the real surrogate service (issue 7): hostile bytes, NaN/inf, huge and
far-outside poses sent to its query key. Each gets exactly one reply, errors are typed and name
the problem, the service keeps serving, and no error ever adds a database point."""

from __future__ import annotations

import collections
import time

import numpy as np
import pytest
from fuzz import cases

from services.codec import unpack
from services.keys import Keys
from services.rpc import ENCODING, call

pytestmark = pytest.mark.integration
CASES = 300
TYPED = {
    "MalformedMessage",
    "OversizedMessage",
    "UnsupportedVersion",
    "SchemaError",
    "PoseOutsideEnvelope",
    "InvalidPose",
}


def surrogate_status(session, ns: str, sur) -> dict:
    for _ in range(50):  # a queryable declared just before READY may take a moment to route
        res = call(session, Keys(ns).status("surrogate", sur.info["id"]), {}, timeout=5.0)
        if res.status != "no_replier":
            return res.unwrap()
        time.sleep(0.1)
    raise AssertionError("surrogate status never answered")


def stored_points(session, ns: str, sur) -> int:
    return sum(surrogate_status(session, ns, sur)["points"].values())


def test_hostile_queries_get_typed_errors_and_never_enter_the_database(
    spawn, session, namespace, tmp_path, record_property
) -> None:
    sur = spawn("surrogate", "--db", str(tmp_path / "fuzz.sqlite"), "--mesh", "coarse")
    spawn("worker", "--mesh", "coarse")
    key = Keys(namespace).surrogate_query
    hand_made = [
        {"poses": np.array([[np.nan, 0.0]])},
        {"poses": np.array([[0.06, np.inf]])},
        {"poses": np.array([[-5.0, 0.0]])},  # talus far below the ground
        {"poses": np.array([[0.06, 3.0]])},  # foot angle far outside the envelope
        {"poses": np.zeros((10**6, 2))},  # a batch far larger than any integrator stage
        {"poses": np.array([[0.06, 0.0, 1.0]])},  # wrong shape
        {"poses": "0.06, 0.0"},  # wrong type
        {},
    ]
    before = stored_points(session, namespace, sur)
    outcomes: collections.Counter = collections.Counter()
    for body in hand_made:
        res = call(session, key, body, timeout=30.0)
        assert res.status == "error", body
        assert res.error in TYPED and res.message, (res.error, res.message)
        outcomes[("hand_made", res.error)] += 1
    assert stored_points(session, namespace, sur) == before
    for kind, data in cases(11, CASES):
        replies = list(session.get(key, payload=data, encoding=ENCODING, timeout=60))
        assert len(replies) == 1, f"{kind}: {len(replies)} replies"
        reply = replies[0]
        if reply.ok is not None:  # a case that decodes to a valid query may legitimately add points
            outcomes[(kind, "ok")] += 1
            before = stored_points(session, namespace, sur)
            continue
        err = unpack(reply.err.payload.to_bytes())
        assert err["error"] in TYPED and err["message"], f"{kind}: {err}"
        outcomes[(kind, err["error"])] += 1
        assert stored_points(session, namespace, sur) == before, f"{kind}: an error stored a point"
    record_property("fuzz_surrogate_cases", CASES + len(hand_made))
    print(f"surrogate fuzz: {CASES + len(hand_made)} cases, {dict(outcomes)}")
    # still serving: an air pose is answered exactly
    air = call(session, key, {"poses": np.array([[0.5, 0.0]])}, timeout=10.0).unwrap()
    assert air["source"] == ["exact"]
    assert sum(n for (_, verdict), n in outcomes.items() if verdict != "ok") > CASES / 2
