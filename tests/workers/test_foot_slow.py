"""Long validation of the FE foot (pytest -m slow): mesh convergence and the envelope grid."""

import numpy as np
import pytest

from coordinator.job import ENVELOPE_MARGIN
from workers.foot import FootModel, PoseOutsideEnvelope
from workers.foot.geometry import FootGeometry
from workers.foot.solver import SolverSettings

pytestmark = pytest.mark.slow

# (name, foot_angle [rad], heel/ball indentation [m]): heel, flat and forefoot loading
POSES = [("heel", 0.3, 0.006), ("flat", 0.0, 0.004), ("forefoot", -0.3, 0.006)]


def ball_height(model, theta, d):
    y0 = model.onset_height(theta)
    return y0 + model.indentation([[y0, theta]], toes=False)[0] - d


@pytest.fixture(scope="module")
def default_and_fine():
    return FootModel.from_level("default"), FootModel.from_level("fine")


@pytest.mark.parametrize("name, theta, d", POSES)
def test_default_mesh_is_converged_against_fine(default_and_fine, name, theta, d):
    a, b = (m.solve(ball_height(m, theta, d), theta, time_limit=600.0) for m in default_and_fine)
    rel = np.abs(a.values - b.values) / np.abs(b.values)
    assert rel[0] <= 0.02 and rel[1] <= 0.02, f"{name}: force/moment differ by {rel[:2]}"
    assert rel[2] <= 0.05 and rel[3] <= 0.05, f"{name}: peaks differ by {rel[2:]}"


# (talus_height step [m], foot_angle step [rad]) from a pose to a warm start's neighbour
NEIGHBOURS = ((5e-4, -np.deg2rad(1.0)), (5e-4, np.deg2rad(1.0)), (-5e-4, 0.0))


def assert_one_equilibrium(model, theta, d):
    """Warm solves from three solved neighbours land on the cold answer: same force, same toe
    angle (a second equilibrium of the free toe differs by 5-10 % in force, 0.01-0.03 rad)."""
    y = ball_height(model, theta, d)
    cold = model.solve(y, theta, time_limit=600.0)
    for dy, dth in NEIGHBOURS:
        near = model.solve(y + dy, theta + dth, time_limit=600.0)
        warm = model.solve(y, theta, warm_start=near.state, time_limit=600.0)
        assert warm.force == pytest.approx(cold.force, rel=5e-3), (dy, dth)
        assert warm.state.phalanx[2] == pytest.approx(cold.state.phalanx[2], abs=2e-3), (dy, dth)


@pytest.mark.parametrize("name, theta, d", POSES)
def test_default_mesh_poses_have_one_equilibrium(default_and_fine, name, theta, d):
    assert_one_equilibrium(default_and_fine[0], theta, d)


def test_forefoot_pose_has_one_equilibrium_and_the_same_answer_with_the_mtp_block_refined():
    """With the block's layers doubled (default mesh) the forefoot pose keeps one equilibrium,
    and the force moves by less than the 2 % of the mesh convergence bound (with the 0.5 mm
    joint clearance it had two, 5-6 % apart: docs/validation/fe_foot.md, One equilibrium)."""
    model = FootModel.from_level("default")
    refined = FootModel.from_level("default", geometry=FootGeometry(mtp_layers_fraction=2.0))
    assert_one_equilibrium(refined, -0.3, 0.006)
    a, b = (m.solve(ball_height(m, -0.3, 0.006), -0.3, time_limit=600.0) for m in (model, refined))
    assert b.force == pytest.approx(a.force, rel=0.02)


def test_envelope_grid_converges_cold_and_warm_and_edges_are_refused():
    """Every pose of a grid over the documented envelope (foot_angle -0.9..0.4 rad, heel/ball
    indentation up to max_indentation(theta)) converges from cold and from a state 0.5 mm and
    1 degree away; just beyond the envelope the pose is refused with a typed error."""
    model = FootModel.from_level("default")
    failures = []
    for th in np.linspace(-0.9, 0.4, 8):
        state = None
        for f in (0.3, 0.65, 1.0):
            y = ball_height(model, th, f * model.max_indentation(th))
            try:
                cold = model.solve(y, th, time_limit=120.0)
                th_n = max(th - np.deg2rad(1.0), -0.9)  # 0.5 mm higher, inside the envelope
                y_n = max(y + 5e-4, ball_height(model, th_n, model.max_indentation(th_n)))
                near = model.solve(y_n, th_n, time_limit=120.0)
                warm = model.solve(y, th, warm_start=near.state, time_limit=120.0)
            except Exception as e:  # noqa: BLE001 - collect every failing pose
                failures.append((th, f, repr(e)))
                continue
            # same equilibrium from both starts, within the Uzawa tolerance (jbar_tol 1e-3 moves
            # the force by up to ~0.5 % where the free toe is nearly unrestrained)
            if abs(warm.force - cold.force) > 1e-2 * abs(cold.force) + 1e-3:
                failures.append((th, f, f"warm {warm.force:.3f} N vs cold {cold.force:.3f} N"))
            if abs(cold.force - cold.contact_force) > 1e-3 * abs(cold.force):
                failures.append((th, f, "equilibrium"))
            if state is not None and not cold.force > state:  # force grows with indentation
                failures.append((th, f, f"force {cold.force:.3f} N not above {state:.3f} N"))
            state = cold.force
        y_out = ball_height(model, th, model.max_indentation(th) + 2e-4)
        with pytest.raises(PoseOutsideEnvelope, match="talus_height"):
            model.solve(y_out, th)
    assert not failures, failures


# 3 body weights (75 kg) shared by both feet [N a foot]
THREE_BODY_WEIGHTS = 3 * 75.0 * 9.81 / 2


def test_envelope_carries_three_body_weights_where_the_optimiser_stops():
    """At every knot of the envelope and half-way between knots (foot_angle -0.9 ... 0.4 rad),
    the deepest pose the jump optimiser may ask for, ENVELOPE_MARGIN inside the edge
    (coordinator/job.py), converges cold and carries 3 body weights on the foot."""
    model = FootModel.from_level("default")
    knots = np.asarray(model.envelope["max_indentation"][0])
    low = {}
    for th in np.sort(np.concatenate([knots, 0.5 * (knots[1:] + knots[:-1])])):
        d = model.max_indentation(th) - ENVELOPE_MARGIN
        force = model.solve(ball_height(model, th, d), th, time_limit=120.0).force
        if force < THREE_BODY_WEIGHTS:
            low[round(float(th), 4)] = round(force)
    assert not low, low


def test_cold_solve_where_the_full_jump_job_stopped():
    """At foot_angle -0.48 rad, 7.9 mm heel/ball indentation (default mesh) a cold path in
    growing increments, solved by plain Newton, carried the free toe past its snap-through onto
    a branch that folds at 7.8 mm (NotConverged: the full jump job of 2026-12-15 stopped there).
    Since the LDL^T factorisation (2026-12-17) that path gets through as well (233 Newton steps;
    571 with the previous Euler predictor): both it and the quasi-static cold path (increments of
    at most 0.5 mm of talus travel) must reach the same equilibrium, the toe on one branch."""
    th, d = -0.48, 0.0079
    old = SolverSettings(ramp_increment=1.0, chord_rate=0.0, path_rtol=SolverSettings().rtol)
    growing = FootModel.from_level("default", settings=old)
    model = FootModel.from_level("default")
    sol = model.solve(ball_height(model, th, d), th, time_limit=120.0)
    assert abs(sol.force - sol.contact_force) <= 1e-3 * sol.force
    assert 200.0 < sol.force < 400.0
    other = growing.solve(ball_height(growing, th, d), th, time_limit=120.0)
    assert other.force == pytest.approx(sol.force, rel=1e-3)
    assert other.state.phalanx[2] == pytest.approx(sol.state.phalanx[2], abs=1e-3)
