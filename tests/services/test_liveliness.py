"""Ready tokens: seen with history, gone when undeclared and when the process is killed."""

import signal
import threading
import time

import pytest
from fabric_helpers import EchoProcess, wait_until

from services.config import WORKER_LEASE_MS
from services.keys import Keys
from services.liveliness import alive, declare_ready, watch
from services.rpc import NO_REPLIER, call

pytestmark = pytest.mark.integration


class Seen:
    def __init__(self):
        self.lock = threading.Lock()
        self.live: set[str] = set()
        self.events: list[tuple[str, str]] = []

    def appear(self, key):
        with self.lock:
            self.live.add(key)
            self.events.append(("+", key))

    def disappear(self, key):
        with self.lock:
            self.live.discard(key)
            self.events.append(("-", key))


def test_watch_reports_existing_new_and_undeclared_tokens(session, router, namespace):
    from services.config import open_session, session_config

    keys = Keys(namespace)
    other = open_session(session_config("client", connect=[router.endpoint]))
    try:
        early = declare_ready(other, keys.worker_token("early"))
        # the router has it before the watch starts, so only history can report it
        assert wait_until(lambda: alive(session, keys.workers_glob, timeout=1) != [], 10)
        seen = Seen()
        sub = watch(session, keys.workers_glob, seen.appear, seen.disappear)
        assert wait_until(lambda: keys.worker_token("early") in seen.live, 10)
        late = declare_ready(other, keys.worker_token("late"))
        assert wait_until(lambda: keys.worker_token("late") in seen.live, 10)
        # a snapshot from a session without a watch (see liveliness.alive)
        assert alive(other, keys.workers_glob) == [
            keys.worker_token("early"),
            keys.worker_token("late"),
        ]
        early.undeclare()
        assert wait_until(lambda: keys.worker_token("early") not in seen.live, 10)
        assert seen.live == {keys.worker_token("late")}
        late.undeclare()
        sub.undeclare()
    finally:
        other.close()


def test_a_killed_process_token_disappears(session, router, namespace):
    keys = Keys(namespace)
    seen = Seen()
    sub = watch(session, keys.workers_glob, seen.appear, seen.disappear)
    echo = EchoProcess(router.endpoint, namespace, "w-kill")
    try:
        token = keys.worker_token("w-kill")
        assert wait_until(lambda: token in seen.live, 5)
        # ready token means the queryable is already there
        assert call(session, keys.worker_solve("w-kill"), {"x": 1}, timeout=5).body == {
            "echo": {"x": 1}
        }
        echo.kill(signal.SIGKILL)
        assert wait_until(lambda: token not in seen.live, 5)
        assert ("-", token) in seen.events
        # its queryable went with its session: a call to it ends at once, not in a timeout
        assert call(session, keys.worker_solve("w-kill"), {"x": 2}, timeout=5).status == NO_REPLIER
    finally:
        echo.close()
        sub.undeclare()


def test_a_frozen_process_token_disappears_after_its_link_lease(session, router, namespace):
    keys = Keys(namespace)
    token = keys.worker_token("w-stop")
    seen = Seen()
    sub = watch(session, keys.workers_glob, seen.appear, seen.disappear)
    echo = EchoProcess(router.endpoint, namespace, "w-stop", "--lease-ms", str(WORKER_LEASE_MS))
    try:
        assert wait_until(lambda: token in seen.live, 5)
        echo.kill(signal.SIGSTOP)  # a hung host: the process holds its socket but says nothing
        t0 = time.monotonic()
        assert wait_until(lambda: token not in seen.live, 10 * WORKER_LEASE_MS / 1000)
        lost_after = time.monotonic() - t0
        print(f"frozen worker token lost after {lost_after:.2f} s")
        assert lost_after > 0.5 * WORKER_LEASE_MS / 1000  # the lease, not a process death
        echo.kill(signal.SIGCONT)
    finally:
        echo.close()
        sub.undeclare()
