"""The README's headline figures: the main job (`fefarm run examples/jump.toml`) and its
verification (`fefarm verify`) run again and compared with the committed run in
benchmarks/results/jump_full/ (result.json, verify.json), which are where the figures come
from. Slow (about 20 min for the run and a few more for its verification on the 2-core machine):

    scripts/with-venv python -m pytest -q -m slow tests/integration/test_headline.py
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fefarm_cli import failed, fefarm, printed_json

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "benchmarks" / "results" / "jump_full"

# the README gives the jump height to 0.1 cm and the verification to 0.01 mm: a run that
# reproduces them lands within half a printed digit of the committed values
JUMP_HEIGHT_TOL = 0.5e-3  # m
VERIFY_DIFFERENCE_TOL = 0.005e-3  # m
DATABASE_SIZE_TOL = 0.01  # relative


def committed(name: str) -> dict:
    return json.loads((COMMITTED / name).read_text())


@pytest.mark.timeout(3 * 3600)
def test_main_job_and_its_verification_reproduce_the_committed_run(tmp_path):
    from coordinator.jobfile import load_job

    want, want_verify = committed("result.json"), committed("verify.json")
    # before 20 minutes of work: the committed figures must be of this job as it is now
    job = load_job(ROOT / "examples" / "jump.toml").to_dict()
    assert job == want["job"], f"{COMMITTED} is a run of another job than examples/jump.toml"
    run = tmp_path / "jump"
    r = fefarm("run", "examples/jump.toml", "--output", str(run), "--json", cwd=ROOT,
               timeout=2 * 3600)  # fmt: skip
    assert r.returncode == 0, failed(r, run / "services.log")
    got = json.loads((run / "result.json").read_text())
    assert printed_json(r.stdout) == got
    summary = {k: (got[k], want[k]) for k in ("jump_height", "database_size", "iterations")}

    assert abs(got["jump_height"] - want["jump_height"]) <= JUMP_HEIGHT_TOL, summary
    # from an empty database: every point is one of the job's FE solves
    assert got["fe_solves"] == got["database_size"], summary
    size = want["database_size"]
    assert abs(got["database_size"] - size) <= DATABASE_SIZE_TOL * size, summary

    r = fefarm("verify", str(run), "--json", cwd=ROOT, timeout=3600)
    assert r.returncode == 0, failed(r, run / "services.log")
    verify = json.loads((run / "verify.json").read_text())
    assert printed_json(r.stdout) == verify
    diff, want_diff = verify["jump_height_difference"], want_verify["jump_height_difference"]
    assert abs(diff - want_diff) <= VERIFY_DIFFERENCE_TOL, (diff, want_diff, summary)
    assert abs(diff) < 1e-3  # the paper's criterion: within 1 mm of direct FE coupling
