"""A test that hangs is stopped: pytest-timeout (pyproject: a default for every test, the thread
method) ends a deadlocked test with its stacks and a failing exit code, so CI never waits for a
hang until its own limit."""

import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"

DEADLOCK = """
import threading


def test_takes_its_own_lock_twice():
    lock = threading.Lock()
    lock.acquire()
    lock.acquire()  # never returns
"""


@pytest.mark.timeout(120)
def test_a_deadlocked_test_is_stopped_with_a_clear_message(tmp_path):
    test = tmp_path / "test_deadlock.py"
    test.write_text(textwrap.dedent(DEADLOCK))
    run = subprocess.run(
        # the project's own pytest settings (timeout method, markers), a short timeout
        [sys.executable, "-m", "pytest", "-c", str(PYPROJECT), "-p", "no:cacheprovider"]
        + ["--timeout", "3", str(test)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=100,  # what this test guards against: the run must end by itself
    )
    out = run.stdout + run.stderr
    assert run.returncode != 0, out
    assert re.search(r"\+{5,} Timeout \+{5,}", out), out  # pytest-timeout's banner
    # the stack names where it hung
    assert "test_takes_its_own_lock_twice" in out and "lock.acquire()" in out, out
