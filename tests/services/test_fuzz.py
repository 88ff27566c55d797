"""Seeded fuzzing: the codec and a served queryable get hostile bytes; every case must end in a
value or a typed CodecError, and the server must keep serving. More cases:
benchmarks/fuzz_codec.py --cases 200000."""

import collections

import pytest
from fuzz import KINDS, cases

from services.codec import CodecError, array, field, unpack
from services.rpc import ENCODING, call, serve, wait_for_server

CODEC_CASES = 4000
SERVED_CASES = 400
TYPED = {"MalformedMessage", "OversizedMessage", "UnsupportedVersion", "SchemaError"}


def pose_handler(body, ctx):
    poses = field(body, "poses", array, shape=(None, 2), finite=True, lo=-1.0, hi=1.0,
                  max_rows=10_000)  # fmt: skip
    return {"n": len(poses)}


@pytest.mark.parametrize("seed", [1, 2])
def test_codec_never_fails_untyped(seed, record_property):
    outcomes = collections.Counter()
    for kind, data in cases(seed, CODEC_CASES):
        try:
            body = unpack(data)
            assert isinstance(body, dict) and "v" not in body
            outcomes["ok"] += 1
        except CodecError as e:
            assert str(e), f"{kind}: an error without a message"
            outcomes[type(e).__name__] += 1
    record_property("fuzz_codec_cases", CODEC_CASES)
    print(f"codec fuzz seed {seed}: {CODEC_CASES} cases, {dict(outcomes)}")
    assert sum(outcomes.values()) == CODEC_CASES
    assert set(outcomes) - {"ok"} <= TYPED
    assert outcomes["MalformedMessage"] > CODEC_CASES / 4  # the generator really is hostile


@pytest.mark.integration
def test_served_queryable_answers_every_hostile_message_and_keeps_serving(
    session, router, namespace, record_property
):
    from services.config import open_session, session_config

    key = f"fefarm/{namespace}/fuzz/poses"
    server_session = open_session(session_config("client", connect=[router.endpoint]))
    outcomes = collections.Counter()
    try:
        with serve(server_session, key, pose_handler, max_bytes=256 * 1024) as server:
            assert wait_for_server(session, key, timeout=5)
            for kind, data in cases(7, SERVED_CASES):
                replies = list(session.get(key, payload=data, encoding=ENCODING, timeout=10))
                assert len(replies) == 1, f"{kind}: {len(replies)} replies"
                reply = replies[0]
                if reply.ok is not None:
                    assert unpack(reply.ok.payload.to_bytes())["n"] >= 0
                    outcomes[(kind, "ok")] += 1
                    continue
                err = unpack(reply.err.payload.to_bytes())
                assert err["error"] in TYPED, f"{kind}: untyped {err}"
                assert err["message"]
                outcomes[(kind, err["error"])] += 1
            assert server.served + server.failed == SERVED_CASES
            assert call(session, key, {"poses": [[0.05, 0.0]]}, timeout=5).body == {"n": 1}
    finally:
        server_session.close()
    record_property("fuzz_served_cases", SERVED_CASES)
    print(f"served fuzz: {SERVED_CASES} cases, {dict(outcomes)}")
    assert {k for k, _ in outcomes} == set(KINDS)
    assert outcomes[("bad_poses", "SchemaError")] > 0
    assert outcomes[("bad_poses", "OversizedMessage")] > 0
