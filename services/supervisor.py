"""Start, watch and stop fefarm service processes (what `fefarm up` runs).

Children are new processes, `[sys.executable, "-m", "services.cli", *argv]` (never a fork of a
process that holds a Zenoh session: that hangs). Each runs in its own process group, so stopping
it reaches its own children too, and asks the kernel to SIGTERM it if the supervisor dies
(PR_SET_PDEATHSIG, Linux), so no orphan survives even a SIGKILLed supervisor.

A child is up when it prints `READY {json}` on stdout (services call `ready(info)`); every other
line it writes (stdout and stderr) is forwarded prefixed with `[name]`. A child that exits is
reported; it is restarted (with backoff) when its spec says so. `stop()` sends SIGTERM to every
child group in reverse start order, then SIGKILL to those still alive after the grace period.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

from services.stopping import StopRequest

READY_PREFIX = "READY "
PARENT_ENV = "FEFARM_SUPERVISOR_PID"


def ready_line(info: dict[str, Any]) -> str:
    return READY_PREFIX + json.dumps(info, sort_keys=True)


def ready(info: dict[str, Any]) -> None:
    """Print the READY line a supervisor waits for (after queryables and tokens are declared)."""
    print(ready_line(info), flush=True)


def die_with_parent() -> None:
    """In a supervised child: get SIGTERM when the supervisor dies (Linux; no-op elsewhere).

    The kernel sends it when the *thread* that started the child ends, so the supervisor starts
    children from its main thread only.
    """
    parent = os.environ.pop(PARENT_ENV, None)  # not inherited by this child's own children
    if not parent or not sys.platform.startswith("linux"):
        return
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    if os.getppid() != int(parent):  # the supervisor died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


class ChildFailed(RuntimeError):
    """A child exited or stayed silent before its READY line."""


# how long a child of a role (its sub-command) may take to print READY [s]: a worker's first start
# on a machine compiles its element loop first (numba; ~8 s on an idle 2-core VM, several times
# that on a loaded one)
READY_TIMEOUT_S = {"worker": 180.0}
DEFAULT_READY_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class ChildSpec:
    name: str
    argv: list[str]  # the fefarm sub-command and its arguments
    restart: bool = False
    ready_timeout: float | None = None  # s; None: READY_TIMEOUT_S of its role

    def __post_init__(self) -> None:
        if self.ready_timeout is None:
            role_timeout = READY_TIMEOUT_S.get(self.argv[0], DEFAULT_READY_TIMEOUT_S)
            object.__setattr__(self, "ready_timeout", role_timeout)


@dataclass
class Child:
    spec: ChildSpec
    proc: subprocess.Popen
    info: dict[str, Any] = field(default_factory=dict)
    ready: threading.Event = field(default_factory=threading.Event)
    started: float = field(default_factory=time.monotonic)
    restarts: int = 0


class Supervisor:
    def __init__(self, *, out: TextIO | None = None, grace: float = 10.0):
        self.out = out or sys.stdout
        self.grace = grace
        self.children: dict[str, Child] = {}
        self.events: list[tuple[str, str, Any]] = []  # (kind, child name, detail), for reports
        self._stop = StopRequest()
        self._lock = threading.Lock()

    def emit(self, line: str) -> None:
        """Write one whole line to the output (lines of several children never interleave)."""
        with self._lock:
            self.out.write(line + "\n")
            self.out.flush()

    def _say(self, name: str, line: str) -> None:
        self.emit(f"[{name}] {line}")

    def _event(self, kind: str, name: str, detail: Any) -> None:
        self.events.append((kind, name, detail))
        self._say("supervisor", f"{name} {kind}: {detail}")

    def _forward(self, child: Child) -> None:
        for line in child.proc.stdout:
            line = line.rstrip("\n")
            if not child.ready.is_set() and line.startswith(READY_PREFIX):
                try:
                    child.info = json.loads(line[len(READY_PREFIX) :])
                except ValueError:
                    child.info = {"raw": line}
                child.ready.set()
            self._say(child.spec.name, line)
        child.proc.stdout.close()

    def start(self, spec: ChildSpec, restarts: int = 0) -> Child:
        """Start `spec` and wait for its READY line; raises ChildFailed (child stopped)."""
        env = dict(os.environ, **{PARENT_ENV: str(os.getpid()), "PYTHONUNBUFFERED": "1"})
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", *spec.argv],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            env=env,
            start_new_session=True,  # own process group: signals reach its whole tree
        )
        child = Child(spec, proc, restarts=restarts)
        threading.Thread(target=self._forward, args=(child,), daemon=True).start()
        deadline = time.monotonic() + spec.ready_timeout
        while not child.ready.wait(0.05):
            if proc.poll() is not None or time.monotonic() > deadline or self.stopping:
                if proc.poll() is not None:
                    why = f"exited with code {proc.returncode}"
                elif self.stopping:
                    why = "was stopped"
                else:
                    why = f"no READY line within {spec.ready_timeout:g} s"
                self._terminate([child])
                self._event("failed", spec.name, why)
                raise ChildFailed(f"{spec.name} {why} before it was ready")
        self.children[spec.name] = child
        self._event("ready", spec.name, f"pid {proc.pid}")
        return child

    def poll(self) -> None:
        """Report children that exited and restart those whose spec says so."""
        for name, child in list(self.children.items()):
            code = child.proc.poll()
            if code is None or self._stop.requested:
                continue
            del self.children[name]
            self._event("exited", name, f"code {code}")
            if not child.spec.restart:
                continue
            # back off when a child keeps dying soon after its start
            quick = time.monotonic() - child.started < 30
            delay = min(30.0, 0.5 * 2 ** min(child.restarts, 6)) if quick else 0.5
            if self._stop.wait(delay):
                return
            try:
                self.start(child.spec, restarts=child.restarts + 1 if quick else 0)
                self._event("restarted", name, f"after {delay:g} s")
            except ChildFailed:
                # try again on the next poll, with a longer backoff
                self.children[name] = child
                child.restarts += 1
                child.started = time.monotonic()

    @property
    def stopping(self) -> bool:
        return self._stop.requested

    def handle_signals(self) -> None:
        """SIGTERM and SIGINT (Ctrl-C) request a stop. Main thread only."""
        self._stop.on_signals()

    def run(self, poll_interval: float = 0.2) -> int:
        """Watch the children until SIGTERM/SIGINT; then stop them all. Main thread only."""
        self.handle_signals()
        while not self._stop.wait(poll_interval):
            self.poll()
        self.stop()
        return 0

    def stop(self) -> None:
        self._stop.request()
        if self.children:
            self._say("supervisor", f"stopping {', '.join(reversed(self.children))}")
        self._terminate(list(reversed(self.children.values())))
        self.children.clear()

    def _terminate(self, children: list[Child]) -> None:
        for child in children:
            _signal_group(child.proc, signal.SIGTERM)
        deadline = time.monotonic() + self.grace
        for child in children:
            try:
                child.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self._event("killed", child.spec.name, f"still alive after {self.grace:g} s")
            _signal_group(child.proc, signal.SIGKILL)  # stragglers in its group, if any
            child.proc.wait()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass  # the whole group is gone already
