"""Running the installed `fefarm` command as a user does, for the tests of the user's path."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

# the console script of the environment running the tests, as `scripts/with-venv fefarm` runs it
FEFARM = shutil.which("fefarm", path=str(Path(sys.executable).parent)) or shutil.which("fefarm")


def fefarm(*args: str, cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    assert FEFARM, "no `fefarm` command next to the test interpreter or on PATH"
    return subprocess.run([FEFARM, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def failed(r: subprocess.CompletedProcess, log: Path | None = None) -> str:
    """What a failing command said (and the tail of its services' log), for the assertion."""
    tail = log.read_text()[-4000:] if log and log.exists() else ""
    return f"exit {r.returncode}\nstdout:\n{r.stdout[-4000:]}\nstderr:\n{r.stderr[-4000:]}\n{tail}"


def printed_json(stdout: str) -> dict:
    """The JSON document a `--json` command prints after its progress lines."""
    return json.loads(stdout[stdout.index("\n{\n") + 1 :])
