"""The user's path as the README gives it, through the installed `fefarm` command: real
processes, a real router, real FE workers on the coarse mesh, one-iteration jobs.

- `fefarm run JOB.toml` (the embedded farm), then `fefarm db export`, `fefarm verify RUN` and
  `fefarm report RUN` on its folder;
- `fefarm up` (the supervised farm, its surrogate on a copy of that run's database), then
  `fefarm status --json`, `fefarm query`, `fefarm submit`, and a job for the wrong mesh refused.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fefarm_cli import FEFARM, failed, fefarm, printed_json

from coordinator.results import read_history
from services.contract import OUTPUTS

pytestmark = pytest.mark.integration

# examples/jump-quick.toml cut to one SQP iteration and test_job.py's coarser time step
QUICK = """
name = "quick"
output = "runs/quick"
[model]
fe_mesh = "{mesh}"
[simulation]
dt = 3.4e-4
[sqp]
max_iterations = 1
"""


def copy_database(src: Path, dst: Path) -> None:
    # SQLite's own backup: a consistent copy whatever its journal holds
    a, b = sqlite3.connect(src), sqlite3.connect(dst)
    try:
        a.backup(b)
    finally:
        b.close()
        a.close()


def write_job(folder: Path, mesh: str = "coarse", name: str = "job.toml") -> Path:
    path = folder / name
    path.write_text(QUICK.format(mesh=mesh))
    return path


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """`fefarm run job.toml --json` in a fresh folder, as a user runs examples/jump-quick.toml;
    its database is copied as soon as the run ends (verify may add points to it later)."""
    home = tmp_path_factory.mktemp("user")
    write_job(home)
    r = fefarm("run", "job.toml", "--json", cwd=home, timeout=1200)
    run = home / "runs" / "quick"
    assert r.returncode == 0, failed(r, run / "services.log")
    snapshot = home / "database-after-run.sqlite"
    copy_database(run / "database.sqlite", snapshot)
    return SimpleNamespace(home=home, run=run, stdout=r.stdout, snapshot=snapshot)


def test_fefarm_run_writes_a_result_consistent_with_its_history(quick_run):
    run = quick_run.run
    result = json.loads((run / "result.json").read_text())
    # it printed the results folder, then result.json itself
    assert printed_json(quick_run.stdout) == result
    assert str(run) in quick_run.stdout.splitlines()
    assert result["job"]["model"]["fe_mesh"] == "coarse" and result["iterations"] == 1
    h = read_history(run)
    assert result["function_calls"] == h.index.size >= 33 + 32  # the iterate and its gradient
    assert result["fe_calls"] == h.fe_calls.sum() > 0
    assert result["surrogate_hits"] == h.surrogate_hits.sum() > 0
    assert result["exact_zero"] == h.exact.sum()
    assert result["foot_queries"] == h.queries.sum()
    assert result["initial_jump_height"] == h.iterate_objective[0]
    assert result["jump_height"] == h.iterate_objective[-1] > result["initial_jump_height"]
    db = np.load(run / "database.npz")
    # an empty database at the start: every point in it is one of the job's FE solves
    assert result["database_size"] == result["fe_solves"] == db["poses"].shape[0] > 0
    assert np.isfinite(db["values"]).all() and db["values"].shape == (result["database_size"], 4)
    for name in ("job.json", "checkpoint.json", "trajectories.npz", "services.log"):
        assert (run / name).is_file(), name


def test_db_export_writes_the_runs_database(quick_run, tmp_path):
    db = str(quick_run.snapshot)
    r = fefarm("db", "export", "--mesh", "coarse", "--db", db, "--file", "points.npz", cwd=tmp_path)
    assert r.returncode == 0, failed(r)
    exported = np.load(tmp_path / "points.npz")
    run = np.load(quick_run.run / "database.npz")
    n = run["poses"].shape[0]
    assert r.stdout.startswith(f"exported {n} points of {exported['fingerprint']} ")
    np.testing.assert_array_equal(exported["poses"], run["poses"])
    np.testing.assert_array_equal(exported["values"], run["values"])
    info = fefarm("db", "info", "--db", db, cwd=tmp_path)
    assert info.returncode == 0, failed(info)
    assert json.loads(info.stdout)["points"] == {str(exported["fingerprint"]): n}


def test_fefarm_verify_and_report_on_the_run(quick_run):
    run, home = quick_run.run, quick_run.home
    r = fefarm("verify", "runs/quick", "--json", cwd=home, timeout=1200)
    assert r.returncode == 0, failed(r, run / "services.log")
    out = json.loads((run / "verify.json").read_text())
    assert printed_json(r.stdout) == out
    assert out["fe_solves"] > 0 and out["steps_compared"] > 0
    for group in ("rms", "peak", "rms_relative"):
        assert all(math.isfinite(out[group][k]) for k in OUTPUTS), out[group]
    assert all(out["rms_relative"][k] < 0.1 for k in OUTPUTS), out["rms_relative"]
    # the paper's criterion: the surrogate's jump within 1 mm of direct FE coupling
    assert abs(out["jump_height_difference"]) < 1e-3, out
    assert out["jump_height_difference"] == out["jump_height_surrogate"] - out["jump_height_fe"]
    assert f"difference {1e3 * out['jump_height_difference']:.3f} mm" in r.stdout

    r = fefarm("report", "runs/quick", cwd=home, timeout=300)
    assert r.returncode == 0, failed(r)
    written = [home / line for line in r.stdout.splitlines()]  # relative as RUN was given
    assert all(p.is_file() and p.parent == run for p in written), written
    names = {p.name for p in written}
    figures = {"fig2_filmstrip.png", "fig3_jump_height.png", "fig5_database.png", "fig6_verify.png"}
    assert figures | {"index.html"} <= names
    html = (run / "index.html").read_text()
    assert all(f in html for f in figures)


@pytest.fixture(scope="module")
def farm_up(quick_run, tmp_path_factory):
    """`fefarm up --mesh coarse` on a free port, its surrogate on a copy of the quick run's
    database (so a job submitted to it finds most of its points); SIGTERM at the end."""
    home = tmp_path_factory.mktemp("up")
    db = home / "fefarm.sqlite"
    copy_database(quick_run.snapshot, db)
    namespace = f"t-{uuid.uuid4().hex[:10]}"
    log = home / "up.log"
    argv = [FEFARM, "up", "--listen", "tcp/127.0.0.1:0", "--mesh", "coarse", "--db", str(db),
            "--workers", "2", "--grace", "5", "--namespace", namespace]  # fmt: skip
    with log.open("w") as out:
        proc = subprocess.Popen(
            argv, cwd=home, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        deadline = time.monotonic() + 300
        ready = None
        while ready is None:
            assert proc.poll() is None, f"fefarm up exited {proc.returncode}:\n{log.read_text()}"
            assert time.monotonic() < deadline, f"fefarm up not ready:\n{log.read_text()}"
            time.sleep(0.2)
            lines = [ln for ln in log.read_text().splitlines() if ln.startswith("READY ")]
            ready = json.loads(lines[0][6:]) if lines else None
        assert ready["role"] == "up"
        assert {"router", "surrogate", "worker-1", "worker-2", "coordinator"} == set(
            ready["children"]
        )
        yield SimpleNamespace(
            home=home, endpoint=ready["endpoint"], namespace=namespace, log=log, proc=proc
        )
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 0, log.read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def on(farm) -> list[str]:
    return ["--connect", farm.endpoint, "--namespace", farm.namespace]


def test_up_status_lists_a_ready_surrogate_and_workers(farm_up):
    # READY means every child printed its own; the workers' tokens may still be on their way
    deadline = time.monotonic() + 60
    while True:
        r = fefarm("status", "--json", *on(farm_up), cwd=farm_up.home)
        assert r.returncode == 0, failed(r)
        state = json.loads(r.stdout)
        roles = [s["role"] for s in state["services"]]
        if len(state["workers"]) == 2 and sorted(roles).count("worker") == 2:
            break
        assert time.monotonic() < deadline, state
        time.sleep(0.5)
    assert sorted(roles) == ["coordinator", "router", "surrogate", "worker", "worker"]
    assert all(s["health"] == "ok" for s in state["services"]), state["services"]
    assert state["errors"] == [] and state["namespace"] == farm_up.namespace
    (surrogate,) = [s for s in state["services"] if s["role"] == "surrogate"]
    assert surrogate["mesh"] == "coarse"
    assert sorted(s["id"] for s in state["services"] if s["role"] == "worker") == sorted(
        state["workers"]
    )
    human = fefarm("status", *on(farm_up), cwd=farm_up.home)
    assert human.returncode == 0 and "workers ready: 2" in human.stdout, failed(human)


def test_up_query_answers_with_finite_loads_and_their_source(farm_up):
    r = fefarm("query", "--y", "0.0695", "--theta", "0.0", "--json", *on(farm_up),
               cwd=farm_up.home, timeout=300)  # fmt: skip
    assert r.returncode == 0, failed(r)
    out = json.loads(r.stdout)
    assert out["source"] in ("surrogate", "fe", "exact")
    assert (out["talus_height"], out["foot_angle"]) == (0.0695, 0.0)
    assert all(math.isfinite(out[k]) for k in OUTPUTS), out
    assert out["force"] > 0  # 69.5 mm is inside the contact range: the foot carries load
    assert out["n_points"] > 0


def test_up_refuses_a_job_for_another_mesh_naming_both(farm_up):
    # the coordinator's cross-check of job and farm (coordinator.farm.surrogate_farm),
    # reached through a real surrogate that runs the coarse mesh
    write_job(farm_up.home, mesh="default", name="default.toml")
    r = fefarm("submit", "default.toml", "--output", "runs/wrong-mesh", *on(farm_up),
               cwd=farm_up.home, timeout=300)  # fmt: skip
    assert r.returncode == 1, failed(r)
    assert "model.fe_mesh" in r.stderr, r.stderr
    assert "'default'" in r.stderr and "'coarse'" in r.stderr, r.stderr
    assert not (farm_up.home / "runs" / "wrong-mesh" / "result.json").exists()


def test_up_submit_runs_a_job_to_the_end(farm_up, quick_run):
    write_job(farm_up.home)
    r = fefarm("submit", "job.toml", "--json", *on(farm_up), cwd=farm_up.home, timeout=1200)
    assert r.returncode == 0, failed(r, farm_up.log)
    run = farm_up.home / "runs" / "quick"
    result = json.loads((run / "result.json").read_text())
    assert printed_json(r.stdout) == result
    assert result["iterations"] == 1 and result["jump_height"] > result["initial_jump_height"]
    assert result["function_calls"] == read_history(run).index.size
    # the farm's database started as the quick run's (and what a query may have added): the
    # job found those points there
    start = np.load(quick_run.run / "database.npz")["poses"].shape[0]
    assert result["database_size"] - result["fe_solves"] >= start
    assert result["surrogate_hits"] > 0
