"""Verification of a run's optimum (the paper's surrogate check): the same excitations simulated
once with FE at every integration step (direct coupling) and once with the surrogate.

`DirectFE` is a FootLoads that solves every pose it is asked for with an FE `solve` callable
(services.contract's Solve: a list of FEJob -> FEResult | FESolveError, run in parallel by whoever
implements it), with exact zeros where the sole is off the ground, each pose warm-started from
the nearest of the recent solutions (a foot's own last one, in a simulation; the unperturbed
pose, for a finite difference asked for after it), and identical poses of one call solved once
(in a symmetric jump both feet are in the same pose). Each coupling computes its own initial
state with its own foot.

Errors compared (as the paper): RMS over the time steps both simulations reach, both feet, of
force, moment, peak pressure and peak von Mises; relative to each output's peak in the direct
FE simulation; and the difference of the jump heights.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coordinator.foot import FootLoads
from coordinator.initial import cached_initial_state
from coordinator.jobfile import job_from_dict
from coordinator.model import Model
from coordinator.results import read_json, write_json
from coordinator.simulate import simulate
from services.contract import OUTPUTS, FEJob, FESolveError, Solve, pose_key


@dataclass
class DirectFE:
    """FootLoads by an FE solve for every (distinct, in-contact) pose of every call."""

    solve: Solve
    in_contact: Callable[[np.ndarray], np.ndarray]  # poses [m, 2] -> bool[m]
    solves: int = 0
    seconds: float = 0.0  # wall time inside solve
    # recent (pose, state) pairs; an FE answer depends on its path at the solver's tolerance, so
    # a finite difference is only smooth between solves that start from the same state
    _warm: list[tuple[np.ndarray, dict[str, np.ndarray]]] = field(default_factory=list)
    recent: int = 8

    def loads(
        self, y: np.ndarray, theta: np.ndarray, rates: np.ndarray | None = None
    ) -> np.ndarray:
        poses = np.column_stack([y, theta])
        out = np.zeros((len(poses), len(OUTPUTS)))
        contact = np.flatnonzero(self.in_contact(poses))
        distinct: dict[bytes, list[int]] = {}
        for i in contact:
            distinct.setdefault(pose_key(poses[i]), []).append(int(i))
        rows = list(distinct.values())
        jobs = [FEJob((float(poses[r[0], 0]), float(poses[r[0], 1])), self._nearest(poses[r[0]]))
                for r in rows]  # fmt: skip
        t0 = time.perf_counter()
        results = self.solve(jobs) if jobs else []
        self.seconds += time.perf_counter() - t0
        self.solves += len(jobs)
        for r, res in zip(rows, results, strict=True):
            if isinstance(res, FESolveError):
                raise res
            out[r] = res.values
            if res.state is not None:
                self._warm.append((poses[r[0]].copy(), res.state))
        del self._warm[: -self.recent]
        return out

    def _nearest(self, pose: np.ndarray) -> dict[str, np.ndarray] | None:
        # 1 mm of talus height weighs as 1 degree of foot angle
        dist = [np.hypot(*((p - pose) / (1e-3, np.deg2rad(1.0)))) for p, _ in self._warm]
        return self._warm[int(np.argmin(dist))][1] if dist else None


def compare(fe, surrogate) -> dict[str, Any]:
    """Errors between two SimulationResults of one parameter vector (n = 1 each)."""
    steps = min(fe.foot_loads.shape[1], surrogate.foot_loads.shape[1])
    a, b = fe.foot_loads[0, :steps], surrogate.foot_loads[0, :steps]  # [T, 2, 4]
    ok = np.all(np.isfinite(a) & np.isfinite(b), axis=(1, 2))
    diff = (b - a)[ok]
    rms = np.sqrt(np.mean(diff**2, axis=(0, 1)))
    peak = np.max(np.abs(a[ok]), axis=(0, 1))
    return {
        "jump_height_fe": float(fe.jump_height[0]),
        "jump_height_surrogate": float(surrogate.jump_height[0]),
        "jump_height_difference": float(surrogate.jump_height[0] - fe.jump_height[0]),
        "takeoff_time_fe": float(fe.takeoff_time[0]),
        "takeoff_time_surrogate": float(surrogate.takeoff_time[0]),
        "steps_compared": int(ok.sum()),
        "rms": {k: float(v) for k, v in zip(OUTPUTS, rms, strict=True)},
        "peak": {k: float(v) for k, v in zip(OUTPUTS, peak, strict=True)},
        "rms_relative": {
            k: float(r / p) if p > 0 else 0.0 for k, r, p in zip(OUTPUTS, rms, peak, strict=True)
        },  # fmt: skip
    }


def verify_run(
    run: Path,
    surrogate_foot: FootLoads,
    direct: DirectFE,
    progress: Callable[[str], None] = lambda s: None,
) -> dict[str, Any]:
    """Simulate RUN's optimum both ways, from the job's initial state (RUN/initial_state.npz,
    the static squat on direct FE; solved on `direct` if absent): the surrogate simulation is
    then the job's own final one, and the two differ only by the foot loads along the motion.
    (A squat solved on the surrogate would differentiate it by finite differences of 1e-7 m,
    which are not derivatives; one such Newton step left the envelope and a verification
    stopped with PoseOutsideEnvelope.) Writes RUN/verify.json and RUN/verify.npz."""

    result = read_json(run / "result.json")
    spec = job_from_dict(read_json(run / "job.json"))
    model = Model.from_preset(spec.model.preset)
    x = np.asarray(result["parameters"])[None, :]
    dt = spec.simulation.dt
    out: dict[str, Any] = {"wall_time": {}}
    sims = {}
    init = cached_initial_state(model, direct, run / "initial_state.npz")
    for name, foot in (("surrogate", surrogate_foot), ("fe", direct)):
        progress(f"simulating the optimum with {name} foot loads")
        t0 = time.perf_counter()
        sims[name] = simulate(model, x, foot, init, dt=dt)
        out["wall_time"][name] = round(time.perf_counter() - t0, 3)
    out.update(compare(sims["fe"], sims["surrogate"]))
    out["fe_solves"] = direct.solves
    out["fe_solve_seconds"] = round(direct.seconds, 3)
    out["paper"] = {"jump_height_difference": "< 1 mm", "force": 1.59, "moment": 0.244,
                    "peak_pressure": 2e3, "peak_von_mises": 7e3}  # fmt: skip
    np.savez_compressed(
        run / "verify.npz",
        fe_t=sims["fe"].t, fe_loads=sims["fe"].foot_loads[0],
        surrogate_t=sims["surrogate"].t, surrogate_loads=sims["surrogate"].foot_loads[0],
    )  # fmt: skip
    write_json(run / "verify.json", out)
    return out
