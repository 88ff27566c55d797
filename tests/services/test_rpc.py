"""RPC over a real router: ok, application error, timeout, no replier, progress, bad bytes."""

import threading
import time

import numpy as np
import pytest

from services import rpc
from services.codec import DEFAULT_MAX_BYTES, ENCODING, array, field, pack, unpack
from services.config import open_session, session_config

pytestmark = pytest.mark.integration


@pytest.fixture
def server_session(router):
    s = open_session(session_config("client", connect=[router.endpoint]))
    yield s
    s.close()


def served(server_session, client_session, k, handler, **kw):
    """Serve, then wait until the router routes `k` to it (declarations travel asynchronously)."""
    server = rpc.serve(server_session, k, handler, **kw)
    assert rpc.wait_for_server(client_session, k, timeout=5)
    return server


def key(namespace, name="echo"):
    return f"fefarm/{namespace}/test/{name}"


def echo(body, ctx):
    poses = field(body, "poses", array, shape=(None, 2), finite=True)
    return {"loads": np.hstack([poses, poses]), "n": len(poses)}


def test_ok_round_trip_through_the_router(session, server_session, namespace):
    poses = np.arange(66.0).reshape(33, 2)
    with served(server_session, session, key(namespace), echo) as server:
        result = rpc.call(session, key(namespace), {"poses": poses}, timeout=5)
        assert result.status == rpc.OK and result.ok
        np.testing.assert_array_equal(result.body["loads"], np.hstack([poses, poses]))
        assert result.unwrap()["n"] == 33
        assert server.served == 1 and server.failed == 0


def test_application_and_schema_errors_are_typed_and_the_server_keeps_serving(
    session, server_session, namespace
):
    def handler(body, ctx):
        if body.get("explode"):
            raise ZeroDivisionError("division by zero in the model")
        return echo(body, ctx)

    with served(server_session, session, key(namespace), handler) as server:
        bad = rpc.call(session, key(namespace), {"explode": True}, timeout=5)
        assert (bad.status, bad.error) == (rpc.ERROR, "ZeroDivisionError")
        assert bad.message == "division by zero in the model"
        with pytest.raises(rpc.RemoteError, match="ZeroDivisionError: division by zero"):
            bad.unwrap()
        nan = rpc.call(session, key(namespace), {"poses": [[0.05, np.nan]]}, timeout=5)
        assert nan.error == "SchemaError" and "'poses' holds a non-finite value" in nan.message
        good = rpc.call(session, key(namespace), {"poses": [[1.0, 2.0]]}, timeout=5)
        assert good.ok and good.body["n"] == 1
        assert (server.served, server.failed) == (1, 2)


def test_timeout_is_reported_as_timeout(session, server_session, namespace):
    release = threading.Event()

    def slow(body, ctx):
        release.wait(60)
        return {}

    with served(server_session, session, key(namespace), slow):
        t0 = time.monotonic()
        result = rpc.call(session, key(namespace), {}, timeout=0.5)
        elapsed = time.monotonic() - t0
        answered = release.is_set()  # the handler was still waiting: no reply could have come
        release.set()
    assert result.status == rpc.TIMEOUT and not answered
    # the explicit 0.5 s, not Zenoh's 10 s default: a bound 19 times the normal time
    assert 0.4 < elapsed < 9.5, elapsed
    with pytest.raises(rpc.RpcTimeout):
        result.unwrap()


def test_no_replier_when_nobody_serves_the_key(session, namespace):
    result = rpc.call(session, key(namespace, "nobody"), {}, timeout=5)
    assert result.status == rpc.NO_REPLIER
    with pytest.raises(rpc.NoReplier):
        result.unwrap()


def test_progress_replies_arrive_in_order_before_the_final_one(session, server_session, namespace):
    def counting(body, ctx):
        for i in range(3):
            ctx.progress({"step": i, "of": 3})
        return {"done": True}

    seen = []
    with served(server_session, session, key(namespace), counting):
        result = rpc.call(session, key(namespace), {}, timeout=5, on_progress=seen.append)
    assert seen == [{"step": 0, "of": 3}, {"step": 1, "of": 3}, {"step": 2, "of": 3}]
    assert result.ok and result.progress == 3 and result.body == {"done": True}


def raw_get(session, k, payload):
    replies = list(session.get(k, payload=payload, encoding=ENCODING, timeout=5))
    assert len(replies) == 1
    return replies[0]


def test_malformed_bytes_get_an_error_reply_and_the_server_keeps_serving(
    session, server_session, namespace
):
    with served(server_session, session, key(namespace), echo, max_bytes=4096) as server:
        for payload, error in [
            (b"\xc1\xc1\xc1", "MalformedMessage"),
            (pack({"poses": [[1.0, 2.0]]})[:-2], "MalformedMessage"),
            (b"\x81\xa1v\x07", "UnsupportedVersion"),
            (pack({"poses": np.zeros((1000, 2))}), "OversizedMessage"),
        ]:
            reply = raw_get(session, key(namespace), payload)
            assert reply.ok is None
            assert unpack(reply.err.payload.to_bytes())["error"] == error
        assert rpc.call(session, key(namespace), {"poses": [[1.0, 2.0]]}, timeout=5).ok
        assert (server.served, server.failed) == (1, 4)


@pytest.mark.parametrize("concurrency", [1, 3])
def test_concurrency_bounds_the_queries_handled_at_once(
    session, server_session, namespace, concurrency
):
    """Each handler waits until `concurrency` of them run (so the bound is reached, however slow
    the machine), then holds on a little: one more handler let in would be seen."""
    changed, running, peak = threading.Condition(), [0], [0]

    def busy(body, ctx):
        with changed:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
            changed.notify_all()
            changed.wait_for(lambda: running[0] >= concurrency, timeout=30)
        time.sleep(0.1)
        with changed:
            running[0] -= 1
        return {"i": body["i"]}

    with served(server_session, session, key(namespace), busy, concurrency=concurrency):
        with rpc.RpcPool(session, max_in_flight=6) as pool:
            futures = [pool.submit(key(namespace), {"i": i}, timeout=10) for i in range(6)]
            results = [f.result() for f in futures]
    assert [r.body["i"] for r in results] == list(range(6))
    assert peak[0] == concurrency


def test_gather_collects_every_matching_queryable(session, server_session, namespace):
    servers = [
        served(
            server_session, session, f"fefarm/{namespace}/status/x/{i}", lambda b, c, i=i: {"i": i}
        )
        for i in range(3)
    ]
    try:
        results = rpc.gather(session, f"fefarm/{namespace}/status/**", timeout=3)
    finally:
        for s in servers:
            s.close()
    assert sorted(r.body["i"] for r in results) == [0, 1, 2]
    assert sorted(r.key for r in results) == [f"fefarm/{namespace}/status/x/{i}" for i in range(3)]


def test_call_refuses_to_send_an_oversized_body(session, namespace):
    result = rpc.call(session, key(namespace), {"x": np.zeros(200)}, timeout=5, max_bytes=1000)
    assert (result.status, result.error) == (rpc.ERROR, "OversizedMessage")
    assert "exceeds the limit of 1000; not sent" in result.message


def test_call_requires_a_positive_timeout(session, namespace):
    with pytest.raises(ValueError, match="positive timeout"):
        rpc.call(session, key(namespace), {}, timeout=0)


@pytest.mark.timeout(300)
def test_a_message_above_64_mib_is_refused_by_its_sender(session, server_session, namespace):
    """The real limit (services.codec.DEFAULT_MAX_BYTES), through the session router: a body
    just above 64 MiB is refused before sending, and the server sees nothing of it; one just
    below goes through."""
    n = DEFAULT_MAX_BYTES // 8  # float64s: the array alone is the whole limit

    def size(body, ctx):
        return {"n": len(field(body, "x", array, shape=(None,)))}

    with served(server_session, session, key(namespace), size) as server:
        result = rpc.call(session, key(namespace), {"x": np.zeros(n)}, timeout=60)
        assert (result.status, result.error) == (rpc.ERROR, "OversizedMessage"), result
        assert f"exceeds the limit of {DEFAULT_MAX_BYTES}; not sent" in result.message
        assert (server.served, server.failed) == (0, 0)
        below = n - 1024  # 8 KiB under: room for the message's own bytes
        assert rpc.call(session, key(namespace), {"x": np.zeros(below)}, timeout=120).body == {
            "n": below
        }
        assert (server.served, server.failed) == (1, 0)
