"""A router restart: services reconnect by themselves and serve again on the new router."""

import time

import pytest
from conftest import start_router
from fabric_helpers import EchoProcess, wait_until

from services.config import open_session, session_config
from services.keys import Keys
from services.liveliness import alive
from services.rpc import call, wait_for_server

pytestmark = pytest.mark.integration


def test_services_come_back_after_the_router_restarts(namespace):
    keys = Keys(namespace)
    router = start_router()
    endpoint = router.endpoint
    echo = EchoProcess(endpoint, namespace, "w-back")
    try:
        with open_session(session_config("client", connect=[endpoint])) as s:
            echo.wait_ready(s)
            assert call(s, keys.worker_solve("w-back"), {"n": 1}, timeout=5).ok
        router = router.restart()  # same port, new process
        t0 = time.monotonic()
        with open_session(session_config("client", connect=[endpoint])) as s:
            assert wait_until(lambda: alive(s, keys.workers_glob, timeout=1) != [], 20)
            back_after = time.monotonic() - t0
            assert wait_for_server(s, keys.worker_solve("w-back"), timeout=5)
            assert call(s, keys.worker_solve("w-back"), {"n": 2}, timeout=5).body == {
                "echo": {"n": 2}
            }
        print(f"worker back {back_after:.2f} s after the new router was ready")
        assert echo.proc.poll() is None  # the same process, reconnected
    finally:
        echo.close()
        router.stop()
