"""Results folder round trip and report figures, from synthetic run data."""

import json

import numpy as np
import pytest

from coordinator.optimize import Call, Evaluation, Iterate
from coordinator.report import make_report
from coordinator.results import (
    ResultsError,
    iteration_slots,
    read_history,
    summary,
    write_history,
    write_json,
)
from services.contract import OUTPUTS

P = 4  # parameters: keeps the synthetic history small


def synthetic_run(run, iterations=3, with_verify=True):
    """Per iteration: the iterate (call kind 'line', except 'nominal' at the start), P gradient
    calls with FE count = 10 * slot, then two line-search calls."""
    calls, iterates = [], []

    def add(it, kind, objective, fe):
        e = Evaluation(objective=objective, fe_calls=fe, surrogate_hits=100 - fe, exact=7)
        calls.append(Call(len(calls), it, kind, np.full(P, len(calls) / 100.0), e))

    add(0, "nominal", 0.10, 50)
    for it in range(iterations):
        iterates.append(
            Iterate(
                it,
                calls[-1].x,
                calls[-1].evaluation.objective,
                calls[-1].index,
                len(calls),
                float(it),
            )
        )
        for i in range(P):
            add(it, "gradient", 0.10 + 0.01 * it, 10 * (i + 1))
        add(it, "line", 0.09, 30)
        add(it, "line", 0.11 + 0.01 * it, 20)
    write_history(run, calls, iterates)
    h = read_history(run)
    write_json(
        run / "result.json",
        summary(
            job={"name": "synthetic"},
            x=np.full(P, 0.5),
            jump_height=0.13,
            initial_jump_height=0.10,
            iterations=iterations,
            success=True,
            message="ok",
            history=h,
            database_size=50,
            database_start=10,
            wall_time={"optimisation": 12.0, "total": 13.0},
        ),
    )
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(0.05, 0.07, 50), rng.uniform(-0.3, 0.3, 50)])
    np.savez(run / "database.npz", poses=poses, values=rng.normal(size=(50, 4)))
    if with_verify:
        t = np.linspace(0, 0.25, 40)
        loads = np.stack([np.sin(t)[:, None] * np.ones(4)] * 2, axis=1)
        np.savez(
            run / "verify.npz", fe_t=t, fe_loads=loads, surrogate_t=t, surrogate_loads=loads * 1.01
        )
        write_json(
            run / "verify.json",
            {
                "jump_height_difference": 1e-4,
                "rms": dict.fromkeys(OUTPUTS, 0.5),
                "rms_relative": dict.fromkeys(OUTPUTS, 0.004),
            },
        )
    return calls


def test_history_round_trip_and_summary(tmp_path):
    calls = synthetic_run(tmp_path)
    h = read_history(tmp_path)
    assert h.index.size == len(calls) == 1 + 3 * (P + 2)
    assert [float(v) for v in h.objective] == [c.evaluation.objective for c in calls]
    result = json.loads((tmp_path / "result.json").read_text())
    fe = sum(c.evaluation.fe_calls for c in calls)
    assert result["fe_calls"] == fe and result["function_calls"] == len(calls)
    assert result["fe_fraction"] == pytest.approx(fe / (100 * len(calls)))
    assert result["foot_queries"] == 107 * len(calls)
    assert result["fe_solves"] == 40


def test_fig4_slots_are_iterate_then_gradient_calls(tmp_path):
    synthetic_run(tmp_path)
    slots = iteration_slots(read_history(tmp_path), P)
    assert slots.shape == (3, P + 1)
    # iterate 0 is the nominal (50 %), later iterates are the accepted line-search call (20 %)
    np.testing.assert_allclose(slots[:, 0], [50, 20, 20])
    np.testing.assert_allclose(slots[:, 1:], np.tile(10.0 * np.arange(1, P + 1), (3, 1)))


def test_report_writes_every_figure_and_the_index(tmp_path):
    synthetic_run(tmp_path)
    written = make_report(tmp_path)
    names = {p.name for p in written}
    assert {
        "fig3_jump_height.png",
        "fig4_fe_percent.png",
        "fig5_database.png",
        "fig6_verify.png",
        "index.html",
    } <= names
    for p in written:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    page = (tmp_path / "index.html").read_text()
    assert "13.00 cm" in page and "fig6_verify.png" in page and "0.100 mm" in page


def test_report_without_verify_and_missing_result(tmp_path):
    synthetic_run(tmp_path, with_verify=False)
    names = {p.name for p in make_report(tmp_path)}
    assert "fig6_verify.png" not in names and "fig3_jump_height.png" in names
    with pytest.raises(ResultsError, match="result.json does not exist"):
        make_report(tmp_path / "nothing")
    with pytest.raises(ResultsError, match="result.json does not exist"):  # a file, not a run
        make_report(tmp_path / "result.json")
