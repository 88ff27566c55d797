"""`fefarm router` and `fefarm status` see each other; status against no router fails clearly."""

import json
import subprocess
import sys

import pytest
from fabric_helpers import EchoProcess, held_port

pytestmark = pytest.mark.integration


def fefarm(*args, timeout=30):
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_status_without_a_router_says_so_and_exits_non_zero():
    with held_port() as (port, _):  # nothing listens there, and nothing can start to
        endpoint = f"tcp/127.0.0.1:{port}"
        result = fefarm("status", "--connect", endpoint)
    assert result.returncode == 2
    assert f"fefarm status: no router reachable at {endpoint}" in result.stderr
    assert "Traceback" not in result.stderr


def test_router_and_status_show_each_other(router):
    result = fefarm("status", "--json", "--connect", router.endpoint)
    assert result.returncode == 0, result.stderr
    state = json.loads(result.stdout)
    (mine,) = [s for s in state["services"] if s["role"] == "router"]
    assert mine["id"] == router.info["id"] and mine["pid"] == router.proc.pid
    assert mine["endpoints"] == [router.endpoint] and mine["health"] == "ok"
    assert mine["sessions"] >= 1  # the status command's own session, seen by the router
    human = fefarm("status", "--connect", router.endpoint)
    assert human.returncode == 0 and router.info["id"] in human.stdout


def test_status_lists_workers_by_id_and_their_status(router, session, namespace):
    echoes = [EchoProcess(router.endpoint, namespace, f"w{i}") for i in range(2)]
    try:
        for e in echoes:
            e.wait_ready(session)
        result = fefarm("status", "--json", "--connect", router.endpoint, "--namespace", namespace)
    finally:
        for e in echoes:
            e.close()
    state = json.loads(result.stdout)
    assert state["workers"] == ["w0", "w1"]
    assert sorted(s["id"] for s in state["services"] if s["role"] == "worker") == ["w0", "w1"]
    assert all(s["kind"] == "echo" for s in state["services"] if s["role"] == "worker")
    # namespaces separate farms: the session router (namespace default) is not listed here
    assert all(s["role"] != "router" for s in state["services"])


def test_router_refuses_a_bad_endpoint_clearly():
    result = fefarm("router", "--listen", "nonsense")
    assert result.returncode != 0
    assert result.stderr.strip() == (
        "fefarm router: endpoint 'nonsense' is not like tcp/HOST:PORT or tls/HOST:PORT"
    )


def test_router_on_a_busy_port_says_which_endpoint(router):
    result = fefarm("router", "--listen", router.endpoint)
    assert result.returncode == 2
    assert f"cannot open a Zenoh session with ['{router.endpoint}']" in result.stderr
    assert "Address already in use" in result.stderr


@pytest.mark.parametrize(
    "argv, message",
    [
        (["worker", "--heartbeat", "0"], "--heartbeat: '0' is not a finite number > 0"),
        (["worker", "--heartbeat", "nan"], "--heartbeat: 'nan' is not a finite number > 0"),
        (["status", "--timeout", "-1"], "--timeout: '-1' is not a finite number > 0"),
        (["up", "--grace", "inf"], "--grace: 'inf' is not a finite number > 0"),
        (["up", "--workers", "-1"], "--workers: '-1' is not a whole number >= 0"),
        (["surrogate", "--round-size", "0"], "--round-size: '0' is not a whole number >= 1"),
        (
            ["surrogate", "--warm-radius", "-0.1"],
            "--warm-radius: '-0.1' is not a finite number >= 0",
        ),
        (["query", "--y", "0.07", "--theta", "0", "--timeout", "nan"], "--timeout: 'nan' is not"),
        (["verify", "runs/x", "--workers", "0"], "--workers: '0' is not a whole number >= 1"),
        (["run", "x.toml", "--workers", "1.5"], "--workers: '1.5' is not a whole number >= 1"),
    ],
)
def test_numbers_out_of_range_are_refused_naming_the_option(argv, message, capsys):
    from services.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert f"argument {message}" in capsys.readouterr().err


def test_status_table_details_keep_counts_and_leave_nested_records_to_json():
    from services.commands import _details

    body = {
        "role": "surrogate",
        "id": "s-1",
        "uptime_s": 3.0,
        "hits": 12,
        "hit_rate": 0.923076923,
        "fingerprint": "foot2d-x",
        "endpoints": ["tcp/127.0.0.1:7447"],
        "settings": {"k_min": 7},
        "workers": [{"id": "w-1", "state": "idle"}],
        "bounds": [[0.06, 0.19], [-0.9, 0.4]],
    }
    assert _details(body) == (
        "endpoints=tcp/127.0.0.1:7447 fingerprint=foot2d-x hit_rate=0.9231 hits=12"
    )
