"""SIGTERM to a service: the query in hand is finished and answered, then it exits with 0."""

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from conftest import start_router
from fabric_helpers import ECHO, EchoProcess, held_port, readline, wait_until

from services.keys import Keys
from services.liveliness import alive
from services.rpc import NO_REPLIER, RpcPool, call

pytestmark = pytest.mark.integration


def test_sigterm_finishes_the_current_query_then_exits_zero(session, router, namespace):
    keys = Keys(namespace)
    echo = EchoProcess(router.endpoint, namespace, "w-term")
    try:
        echo.wait_ready(session)
        with RpcPool(session, max_in_flight=2) as pool:
            started = threading.Event()
            pending = pool.submit(
                keys.worker_solve("w-term"),
                {"sleep": 1.0},
                timeout=10,
                on_progress=lambda update: started.set(),
            )
            assert started.wait(10)  # the query is inside the handler now
            echo.kill(signal.SIGTERM)
            result = pending.result()
        assert result.ok and result.body == {"echo": {"sleep": 1.0}}
        assert echo.wait() == 0
        assert wait_until(lambda: alive(session, keys.workers_glob) == [], 5)
        assert call(session, keys.worker_solve("w-term"), {}, timeout=2).status == NO_REPLIER
    finally:
        echo.close()


@contextmanager
def _echo_before_its_router(endpoint: str) -> Iterator[subprocess.Popen]:
    """An echo service started with no router at `endpoint`, once it says it is waiting;
    killed at the end if it is still running."""
    proc = subprocess.Popen(
        [sys.executable, str(ECHO), "--connect", endpoint, "--id", "w-early"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        line = readline(proc.stderr, 30) or "(nothing on stderr in 30 s)"
        assert line.startswith(
            f"worker: waiting for the router: cannot open a Zenoh session with ['{endpoint}']"
        ), line
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_sigterm_while_waiting_for_the_router_exits_zero():
    """zenoh.open waiting forever in native code never ran the signal handler: it hung."""
    with held_port() as (port, _), _echo_before_its_router(f"tcp/127.0.0.1:{port}") as proc:
        time.sleep(1.5)  # inside a later attempt
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(5) == 0


def test_a_service_started_before_its_router_joins_when_it_comes():
    with held_port() as (port, held), _echo_before_its_router(f"tcp/127.0.0.1:{port}") as proc:
        held.close()  # the router binds it next
        router = start_router(f"tcp/127.0.0.1:{port}")
        try:
            line = readline(proc.stdout, 30)  # READY once the router is up
            assert line.startswith("READY ") and json.loads(line[6:])["id"] == "w-early"
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(10) == 0
        finally:
            router.stop()
