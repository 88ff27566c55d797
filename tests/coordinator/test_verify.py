"""Direct FE coupling foot and the surrogate-vs-FE comparison, on the analytic foot."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from analytic_foot import AnalyticFoot  # noqa: E402

from coordinator.initial import initial_state  # noqa: E402
from coordinator.jobfile import parse_job  # noqa: E402
from coordinator.model import Model  # noqa: E402
from coordinator.results import write_json  # noqa: E402
from coordinator.verify import DirectFE, verify_run  # noqa: E402
from services.contract import FEResult, FESolveError  # noqa: E402


class AnalyticSolve:
    """A Solve whose 'FE model' is the analytic foot; the state is the pose it solved."""

    def __init__(self, stiffness=1.1e8):
        self.foot = AnalyticFoot(stiffness)
        self.jobs = []

    def __call__(self, jobs):
        self.jobs += list(jobs)
        out = []
        for j in jobs:
            v = self.foot.loads(np.array([j.pose[0]]), np.array([j.pose[1]]))[0]
            out.append(FEResult(tuple(v), 0.0, 1, "w", {"pose": np.array(j.pose)}))
        return out


def in_contact(poses):
    return AnalyticFoot().loads(poses[:, 0], poses[:, 1])[:, 0] > 0


def test_direct_fe_solves_distinct_contact_poses_with_per_foot_warm_starts():
    solve = AnalyticSolve()
    d = DirectFE(solve, in_contact)
    y = np.array([0.065, 0.065, 0.2, 0.2])
    th = np.array([0.0, 0.0, 0.0, 0.0])
    out = d.loads(y, th)
    np.testing.assert_array_equal(out, AnalyticFoot().loads(y, th))
    assert d.solves == 1 and len(solve.jobs) == 1  # both feet in one pose; rows 2, 3 in the air
    assert solve.jobs[0].warm_start is None
    d.loads(np.array([0.066, 0.064]), np.zeros(2))
    # each foot warm-starts from its own previous solution
    assert [j.warm_start["pose"][0] for j in solve.jobs[1:]] == [0.065, 0.065]
    d.loads(np.array([0.066, 0.064]), np.zeros(2))
    assert [j.warm_start["pose"][0] for j in solve.jobs[3:]] == [0.066, 0.064]


def test_direct_fe_raises_the_solve_error():
    def failing(jobs):
        return [FESolveError(j.pose, "NotConverged", "no") for j in jobs]

    with pytest.raises(FESolveError, match="NotConverged"):
        DirectFE(failing, in_contact).loads(np.array([0.06]), np.array([0.0]))


def test_verify_run_agrees_with_itself_and_sees_a_stiffer_foot(tmp_path):
    spec = parse_job("[simulation]\ndt = 3.4e-4")
    write_json(tmp_path / "job.json", spec.to_dict())
    x = np.full(32, 0.5)
    x[4:8] = 1.0  # vasti on: a real push
    write_json(tmp_path / "result.json", {"parameters": list(x)})
    same = verify_run(tmp_path, AnalyticFoot(), DirectFE(AnalyticSolve(), in_contact))
    assert same["jump_height_difference"] == 0.0
    assert all(v == 0.0 for v in same["rms"].values())
    assert same["fe_solves"] > 1000
    stiff = verify_run(tmp_path, AnalyticFoot(1.2e8), DirectFE(AnalyticSolve(), in_contact))
    assert stiff["rms"]["force"] > 1.0 and 0 < stiff["rms_relative"]["force"] < 0.5
    assert stiff["jump_height_difference"] != 0.0
    with np.load(tmp_path / "verify.npz") as f:
        assert f["fe_loads"].shape[1:] == (2, 4)


class NoSquatFoot(AnalyticFoot):
    """A surrogate-like foot that refuses the static squat's first pose (feet flat, 1 mm deep),
    as a surrogate refused a Newton step of a squat solved on it (PoseOutsideEnvelope)."""

    def loads(self, y, theta, rates=None):
        start = Model.from_preset("gerritsen").sole_depth - 1e-3
        if np.any((np.asarray(y) == start) & (np.asarray(theta) == 0.0)):
            raise ValueError("the squat was solved on the surrogate")
        return super().loads(y, theta)


def test_verify_run_starts_both_simulations_from_the_jobs_initial_state(tmp_path):
    spec = parse_job("[simulation]\ndt = 3.4e-4")
    write_json(tmp_path / "job.json", spec.to_dict())
    x = np.full(32, 0.5)
    write_json(tmp_path / "result.json", {"parameters": list(x)})
    # no initial state in RUN yet: the squat is solved on direct FE and kept
    first = verify_run(tmp_path, AnalyticFoot(), DirectFE(AnalyticSolve(), in_contact))
    assert (tmp_path / "initial_state.npz").exists()
    # read back: the squat is solved neither on the surrogate nor on FE
    again = verify_run(tmp_path, NoSquatFoot(), DirectFE(AnalyticSolve(), in_contact))
    assert again["jump_height_difference"] == first["jump_height_difference"] == 0.0
    assert again["jump_height_fe"] == first["jump_height_fe"]
    assert 0 < again["fe_solves"] < first["fe_solves"]


class PathDependentSolve(AnalyticSolve):
    """As an FE solver at its tolerance: a solve warm-started within 10 um / 0.01 degree of its
    pose reaches the exact answer; from farther away (or cold) its force and moment are off by
    up to 0.2 N and 0.02 N m, as if its path had ended elsewhere (the sign set by the start)."""

    def __call__(self, jobs):
        out = []
        for j, res in zip(jobs, super().__call__(jobs), strict=True):
            start = j.warm_start["pose"] if j.warm_start is not None else (np.inf, np.inf)
            if np.hypot((j.pose[0] - start[0]) / 1e-5, (j.pose[1] - start[1]) / 1.75e-4) >= 1:
                sign = np.sin(1e9 * j.pose[0] + 1e8 * j.pose[1])  # unrelated for nearby poses
                v = np.array(res.values)
                v[:2] += (0.2 * sign, 0.02 * sign)
                res = dataclasses.replace(res, values=tuple(v))
            out.append(res)
        return out


def test_initial_state_on_a_direct_fe_foot_whose_answers_depend_on_their_path():
    """The finite-difference Jacobian of the static equilibrium takes 1e-7 m and 1e-6 rad steps:
    only solves warm-started from the unperturbed pose's solution differ smoothly (a full jump
    job once stopped in its initial state, FE answers of different paths 0.13 N apart)."""
    model = Model.from_preset()
    exact = initial_state(model, AnalyticFoot())
    solve = PathDependentSolve()
    init = initial_state(model, DirectFE(solve, in_contact))
    assert init.max_acceleration < 1e-5
    assert abs(init.x[1] - exact.x[1]) < 1e-5  # the path errors move the squat by < 10 um
    assert abs(init.x[2] - exact.x[2]) < 1e-3
