"""Under CI=true a skip in the security or deploy module is a failure (tests/ci_skips.py):
a run in a subprocess of a module of that name that skips, with and without CI."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"

SKIPS = """
import pytest


@pytest.mark.skipif(True, reason="needs the openssl command")
def test_needs_openssl():
    pass


@pytest.mark.xfail(reason="a known failure stays one")
def test_known_failure():
    raise AssertionError
"""


def run_module(tmp_path: Path, name: str, ci: bool) -> subprocess.CompletedProcess:
    (tmp_path / name).write_text(SKIPS)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci:
        env["CI"] = "true"
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-c", str(PYPROJECT), "-p", "no:cacheprovider"]
        + ["-p", "ci_skips", "-rA", str(tmp_path / name)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=100,
    )


@pytest.mark.timeout(200)
@pytest.mark.parametrize("name", ["test_security.py", "test_deploy.py"])
def test_a_skip_in_a_module_that_must_run_fails_under_ci(tmp_path, name):
    run = run_module(tmp_path, name, ci=True)
    assert run.returncode == 1, run.stdout + run.stderr
    # the skip fails (in its setup: an error), an expected failure stays one
    assert "1 xfailed, 1 error" in run.stdout, run.stdout
    assert "was skipped under CI=true (Skipped: needs the openssl command)" in run.stdout
    outside = run_module(tmp_path, name, ci=False)
    assert outside.returncode == 0 and "1 skipped, 1 xfailed" in outside.stdout, outside.stdout


@pytest.mark.timeout(200)
def test_other_modules_may_skip_under_ci(tmp_path):
    run = run_module(tmp_path, "test_other.py", ci=True)
    assert run.returncode == 0 and "1 skipped, 1 xfailed" in run.stdout, run.stdout + run.stderr
