"""Start the echo service (a real Zenoh client process) and wait for its READY line; read a
child's output with a deadline; hold a port that nothing listens on."""

import io
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ECHO = Path(__file__).with_name("echo_service.py")


class EchoProcess:
    def __init__(self, endpoint: str, namespace: str, service_id: str, *extra: str):
        self.proc = subprocess.Popen(
            [
                sys.executable,
                str(ECHO),
                "--connect",
                endpoint,
                "--namespace",
                namespace,
                "--id",
                service_id,
                *extra,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        line = readline(self.proc.stdout, 60)
        if not line.startswith("READY "):
            self.proc.kill()
            raise RuntimeError(f"echo service did not start: {line!r} {self.proc.stderr.read()}")
        self.info = json.loads(line[6:])

    def wait_ready(self, session, timeout: float = 10) -> None:
        """Wait until the router routes this service's solve key (READY is printed earlier)."""
        from services.keys import Keys
        from services.rpc import wait_for_server

        key = Keys(self.info["namespace"]).worker_solve(self.info["id"])
        assert wait_for_server(session, key, timeout=timeout), f"{key} never became reachable"

    def kill(self, sig: int = signal.SIGKILL) -> None:
        os.killpg(self.proc.pid, sig)

    def wait(self, timeout: float = 15) -> int:
        return self.proc.wait(timeout)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.kill()
        self.proc.wait()
        self.proc.stdout.close()
        self.proc.stderr.close()


def wait_until(predicate, timeout: float, interval: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def pid_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # a zombie still answers kill(0); it is dead for our purposes
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1].startswith("Z")
    except (FileNotFoundError, IndexError):
        return True


def readline(stream, timeout: float):
    """One line of a child's pipe, or what had come by `timeout` s or by end of file (then with
    no newline): a child that prints nothing fails the test instead of hanging it.

    Reads the file descriptor itself, a byte at a time, so nothing waits in the stream's
    buffer where select cannot see it: mix it with read() or communicate(), never with the
    stream's own readline()."""
    deadline = time.monotonic() + timeout
    fd = stream.fileno()
    line = bytearray()
    while not line.endswith(b"\n"):
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            break
        byte = os.read(fd, 1)
        if not byte:
            break
        line += byte
    return line.decode(errors="replace") if isinstance(stream, io.TextIOBase) else bytes(line)


def read_lines_until(stream, lines: list, done, timeout: float) -> bool:
    """Append the child's lines to `lines` until `done(line)`: True, or False at end of file or
    after `timeout` s."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        line = readline(stream, left)
        if not line:
            return False
        lines.append(line)
        if done(line):
            return True
    return False


@contextmanager
def held_port() -> Iterator[tuple[int, socket.socket]]:
    """A TCP port on 127.0.0.1, bound and not listening for as long as it is held: a connection
    to it is refused, and no other process can take it. `sock.close()` hands it over (to a
    router started right after)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        yield s.getsockname()[1], s
