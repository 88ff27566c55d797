"""Every computing command runs with one BLAS thread, however it was started: it limits the BLAS
libraries in its own process (services.runtime.one_blas_thread, threadpoolctl) before it opens a
session or computes anything, and re-executes nothing."""

import json
import os
import subprocess
import sys

import pytest
from threadpoolctl import threadpool_info

from coordinator.embedded import verify_embedded
from coordinator.service import cmd_coordinator
from services import runtime
from surrogate.service import cmd_surrogate
from workers.service import cmd_worker

# what the process reports before and after the call, and what a process it starts inherits
PROBE = """
import json, subprocess, sys
import numpy
from threadpoolctl import threadpool_info
from services.runtime import one_blas_thread

def threads():
    return {i["filepath"]: i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

before = threads()
one_blas_thread()
child = subprocess.run(
    [sys.executable, "-c", "import os; print(os.environ.get('OPENBLAS_NUM_THREADS'))"],
    capture_output=True, text=True, check=True, timeout=60,
).stdout.strip()
print(json.dumps({"before": before, "after": threads(), "child": child}))
"""


def without_blas_variables() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in runtime.ONE_BLAS_THREAD}


@pytest.mark.timeout(120)
def test_a_process_started_without_the_variables_computes_with_one_thread():
    run = subprocess.run(
        [sys.executable, "-c", PROBE],
        env=without_blas_variables(),
        capture_output=True,
        text=True,
        timeout=100,
    )
    assert run.returncode == 0, run.stderr
    seen = json.loads(run.stdout)
    if (os.cpu_count() or 1) > 1:  # else OpenBLAS starts with one thread anyway
        assert max(seen["before"].values()) > 1, seen
    # numpy's OpenBLAS and scipy's own (loaded by the call) are both limited
    assert len(seen["after"]) >= 2 and set(seen["after"].values()) == {1}, seen
    assert seen["child"] == "1"


def test_the_test_suite_computes_with_one_thread():
    """tests/conftest.py sets the limit for the session: `python -m pytest` straight from the
    venv gives the same round-off as scripts/with-venv."""
    blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert blas and {i["num_threads"] for i in blas} == {1}, blas


class Limited(Exception):
    pass


@pytest.mark.parametrize("command", [cmd_worker, cmd_surrogate, cmd_coordinator, verify_embedded])
def test_each_computing_command_limits_the_threads_first(monkeypatch, command):
    def limit(n):
        assert n == 1
        raise Limited

    monkeypatch.setattr(runtime, "threadpool_limits", limit)
    monkeypatch.setattr(runtime.os, "execv", None)  # nothing is re-executed any more
    with pytest.raises(Limited):
        command(None)  # args: nothing may be read (nor computed) before the limit
