"""Fixtures shared by every test package.

Integration tests run against a real Zenoh router: `fefarm router --listen tcp/127.0.0.1:0` started
as a separate process (the real port is read from its READY line).

- `router`        session-scoped router (a `Router`: `.endpoint`, `.proc`, `.info`);
- `start_router()` a router of one's own (a function), for tests that kill or restart it
                  (`.restart()`: a new process on the same port, once the old one let it go);
- `namespace`     a unique namespace per test, so tests sharing the router never see each other;
- `session`       a client Zenoh session to `router`, closed at teardown;
- `spawn`         start a fefarm service process and wait for its READY line:
                  `spawn("worker", "--mesh", "coarse")` adds `--connect <router> --namespace <ns>`
                  (pass `router=` for another router); returns a `Child` (`.proc`, `.info`);
                  `spawn.output(child)` is what it printed. Every spawned process group is
                  stopped at teardown, SIGKILL after 5 s, so no test leaves an orphan.

The whole session computes with one BLAS thread (pytest_configure), as every fefarm command does:
`python -m pytest` started without scripts/with-venv gives the same round-off.
"""

from __future__ import annotations

import io
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

# under CI, a skip in a module that must run there is a failure
from ci_skips import pytest_runtest_makereport  # noqa: F401

from services.supervisor import Child, ChildSpec, Supervisor


def pytest_configure(config: pytest.Config) -> None:
    from services.runtime import one_blas_thread

    one_blas_thread()


class Capture(io.TextIOBase):
    """A thread-safe text sink: what supervised children printed, prefixed by name."""

    def __init__(self) -> None:
        self._parts: list[str] = []
        self._lock = threading.Lock()

    def write(self, s: str) -> int:
        with self._lock:
            self._parts.append(s)
        return len(s)

    @property
    def text(self) -> str:
        with self._lock:
            return "".join(self._parts)

    def lines_of(self, name: str) -> list[str]:
        prefix = f"[{name}] "
        return [ln[len(prefix) :] for ln in self.text.splitlines() if ln.startswith(prefix)]


@dataclass
class Router:
    endpoint: str
    child: Child
    supervisor: Supervisor
    capture: Capture

    @property
    def proc(self) -> Any:
        return self.child.proc

    @property
    def info(self) -> dict[str, Any]:
        return self.child.info

    def stop(self) -> None:
        self.supervisor.stop()

    def restart(self, *extra: str) -> Router:
        """Stop this router and start a new process listening on the same endpoint."""
        self.stop()
        host, port = self.endpoint.split("/", 1)[1].rsplit(":", 1)
        deadline = time.monotonic() + 30
        while not port_free(host, int(port)):
            assert time.monotonic() < deadline, f"{self.endpoint} still taken 30 s after stop"
            time.sleep(0.05)
        return start_router(self.endpoint, *extra)


def port_free(host: str, port: int) -> bool:
    """Whether a listener could bind host:port now (with SO_REUSEADDR, as the router does)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def start_router(listen: str = "tcp/127.0.0.1:0", *extra: str) -> Router:
    capture = Capture()
    sup = Supervisor(out=capture, grace=5.0)
    child = sup.start(ChildSpec("router", ["router", "--listen", listen, *extra], ready_timeout=30))
    return Router(child.info["endpoints"][0], child, sup, capture)


@pytest.fixture(scope="session")
def router() -> Iterator[Router]:
    r = start_router()
    yield r
    r.stop()


@pytest.fixture
def namespace() -> str:
    return f"t-{uuid.uuid4().hex[:10]}"


@pytest.fixture
def session(router: Router) -> Iterator[Any]:
    from services.config import open_session, session_config

    s = open_session(session_config("client", connect=[router.endpoint]))
    yield s
    s.close()


class Spawner:
    def __init__(self, router: Router, namespace: str):
        self.router = router
        self.namespace = namespace
        self.capture = Capture()
        self.supervisor = Supervisor(out=self.capture, grace=5.0)
        self._n = 0

    def __call__(
        self, *argv: str, router: Router | None = None, ready_timeout: float | None = None
    ) -> Child:
        args = list(argv)
        if "--connect" not in args:
            args += ["--connect", (router or self.router).endpoint]
        if "--namespace" not in args:
            args += ["--namespace", self.namespace]
        self._n += 1
        return self.supervisor.start(
            ChildSpec(f"{argv[0]}-{self._n}", args, ready_timeout=ready_timeout)
        )

    def output(self, child: Child) -> str:
        return "\n".join(self.capture.lines_of(child.spec.name))

    def stop(self) -> None:
        self.supervisor.stop()


@pytest.fixture
def spawn(router: Router, namespace: str) -> Iterator[Spawner]:
    s = Spawner(router, namespace)
    yield s
    s.stop()
