"""The life of a fefarm service process, in one place.

    with Service.from_args(args, "worker", lease_ms=WORKER_LEASE_MS) as svc:  # opens the session
        svc.serve(svc.keys.worker_solve(svc.id), solve_handler)           # queryables first
        svc.serve_status(lambda: {"jobs": n_done})                       # …/status/<role>/<id>
        svc.ready(token=svc.keys.worker_token(svc.id), extra={"key": ...})  # token + READY line
        svc.wait()                                                      # until SIGTERM / Ctrl-C
    # on exit: the token goes first (no new work arrives), then each queryable is undeclared and
    # the query being handled finishes and is answered, then the session closes. Exit code 0.

`fefarm router` is a Service too (mode="router", listen=[...]).
`Service(role, namespace=..., connect=[...], security=FILE)` takes plain values;
`Service.from_args(args, role)` reads them from the argparse namespace of a sub-command built on
`services.cli.common_parser()` (`--connect`, `--namespace`, `--security`). Services wait for the
router (retry forever, saying so once on stderr), so they can start before it (compose) and
survive its restart; a SIGTERM or Ctrl-C while waiting ends the process with exit code 0.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
import uuid
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import zenoh
from threadpoolctl import threadpool_limits

from services.config import DEFAULT_LEASE_MS, load_security, open_session, session_config
from services.keys import Keys
from services.liveliness import declare_ready
from services.rpc import Context, Handler, Server, serve
from services.stopping import StopRequest
from services.supervisor import ready as print_ready

try:
    VERSION = version("fefarm")
except PackageNotFoundError:  # running from a source tree without installation
    VERSION = "0+unknown"

# one connection attempt at a time while a service waits for its router: zenoh.open blocks in
# native code, where no signal handler runs, so an open that waited forever ignored SIGTERM
CONNECT_STEP_MS = 1000


ONE_BLAS_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def one_blas_thread() -> None:
    """Compute with one BLAS thread in this process, however the command was started.

    Every service computes with one: two FE workers, the surrogate and the coordinator share two
    cores here, and the answers must not depend on how the command was started. With two BLAS
    threads the coordinator's initial state (the static squat) moved by up to 1.8e-8 and a full
    jump job ended at 23.39 instead of 23.10 cm (docs/optimisation.md). A BLAS reads the
    variables only when it loads, which for numpy's has already happened: so the limit is set in
    the loaded libraries (threadpoolctl), and the variables cover libraries loaded later and the
    processes this one starts. Call it before anything computes."""
    os.environ.update(ONE_BLAS_THREAD)
    # scipy ships an OpenBLAS of its own, loaded with scipy.linalg: load it now so that it is
    # limited too (a library loaded after threadpool_limits keeps its own thread count)
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401

    threadpool_limits(1)


def new_id(role: str) -> str:
    """A fresh process identity, hostname-pid-random: a restarted process is a new one."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())[:24]
    return f"{role}-{host}-{os.getpid()}-{uuid.uuid4().hex[:6]}"


def status_body(role: str, service_id: str, started: float, report: dict[str, Any]) -> dict:
    body = {
        "role": role,
        "id": service_id,
        "version": VERSION,
        "health": "ok",
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "uptime_s": round(time.monotonic() - started, 3),
    }
    body.update(report)
    return body


class Service:
    """Create it in the main thread (it installs the SIGTERM/SIGINT handlers)."""

    def __init__(
        self,
        role: str,
        *,
        namespace: str = "default",
        connect: list[str] | None = None,
        security: str | None = None,
        service_id: str | None = None,
        lease_ms: int = DEFAULT_LEASE_MS,
        mode: str = "client",
        listen: list[str] | None = None,
    ):
        self.role = role
        self.id = service_id or new_id(role)
        self.keys = Keys(namespace)
        self.started = time.monotonic()
        self._stop = StopRequest()
        # handlers go in first: a SIGTERM right after READY must still mean a graceful stop
        self._stop.on_signals()
        self._servers: list[Server] = []
        self._token: zenoh.LivelinessToken | None = None
        config = session_config(
            mode,
            connect=connect,
            listen=listen,
            security=load_security(security),
            lease_ms=lease_ms,
            connect_timeout_ms=CONNECT_STEP_MS if mode == "client" else None,
            adminspace=mode == "router",  # the router reads its real endpoints from it
        )
        self.session = self._open_waiting(config) if mode == "client" else open_session(config)

    @classmethod
    def from_args(cls, args: argparse.Namespace, role: str, **kwargs: Any) -> Service:
        """A Service for a sub-command's `--namespace`, `--connect` and `--security`."""
        return cls(
            role,
            namespace=args.namespace,
            connect=args.connect,
            security=args.security,
            **kwargs,
        )

    def _open_waiting(self, config: zenoh.Config) -> zenoh.Session:
        """Open the session, one attempt per CONNECT_STEP_MS until the router answers."""
        waiting = False
        while True:
            started = time.monotonic()
            try:
                return open_session(config)
            except ConnectionError as e:
                if not waiting:
                    print(f"{self.role}: waiting for the router: {e}", file=sys.stderr, flush=True)
                    waiting = True
            # an attempt refused at once (not timed out) must not turn into a busy loop
            if self._stop.wait(CONNECT_STEP_MS / 1e3 - (time.monotonic() - started)):
                raise SystemExit(0)  # nothing is open yet: a stop now is a clean exit

    def serve(self, key: str, handler: Handler, *, concurrency: int = 1) -> Server:
        server = serve(self.session, key, handler, concurrency=concurrency)
        self._servers.append(server)
        return server

    def serve_status(self, report: Callable[[], dict[str, Any]] | None = None) -> Server:
        """Answer `…/status/<role>/<id>` with health, counts (from `report()`) and version."""

        def handler(body: dict[str, Any], ctx: Context) -> dict[str, Any]:
            counts = {"served": sum(s.served for s in self._servers)}
            counts["failed"] = sum(s.failed for s in self._servers)
            counts.update(report() if report else {})
            return status_body(self.role, self.id, self.started, counts)

        return self.serve(self.keys.status(self.role, self.id), handler, concurrency=1)

    def ready(self, token: str | None = None, extra: dict[str, Any] | None = None) -> None:
        """Declare the ready token (if any), then print `READY {json}`: call after serve()."""
        if token is not None:
            self._token = declare_ready(self.session, token)
        print_ready({"role": self.role, "id": self.id, "pid": os.getpid(), **(extra or {})})

    def stop(self) -> None:
        self._stop.request()

    def wait(self) -> None:
        """Block until SIGTERM or SIGINT (or stop())."""
        while not self._stop.wait(0.5):
            pass

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
        for server in reversed(self._servers):
            server.close()
        self.session.close()

    def __enter__(self) -> Service:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
