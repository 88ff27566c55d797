"""The initial static squat and the muscles' optimal steady state."""

import numpy as np
import pytest
from analytic_foot import AnalyticFoot

from coordinator.dynamics import foot_poses, state_rate
from coordinator.initial import (
    InitialStateError,
    _muscle_forces,
    initial_state,
    steady_state_activations,
)
from coordinator.model import Model
from coordinator.muscles import passive_moments


@pytest.fixture(scope="module", params=["gerritsen", "gait2de"])
def squat(request):
    model = Model.from_preset(request.param)
    foot = AnalyticFoot()
    return model, foot, initial_state(model, foot)


def test_squat_is_static(squat):
    model, foot, init = squat
    assert init.max_acceleration < 1e-6
    assert init.max_ce_velocity < 1e-9
    rate, poses, loads = state_rate(model, init.x[None], init.u0[None], foot)
    assert np.abs(rate[0, 9:18]).max() < 1e-6  # q''
    assert np.abs(rate[0, 18:]).max() < 1e-9  # CE velocities and da/dt
    np.testing.assert_allclose(loads[0, :, 0].sum(), model.total_mass * model.gravity, rtol=1e-9)


def test_squat_posture_and_muscles(squat):
    model, _, init = squat
    x = init.x
    np.testing.assert_allclose(x[3:6], model.squat_joint_angles)
    np.testing.assert_array_equal(x[3:6], x[6:9])
    np.testing.assert_array_equal(x[9:18], 0.0)
    np.testing.assert_array_equal(x[34:], init.u0)  # steady state: activation = excitation
    lo, hi = model.excitation_bounds
    assert np.all(init.u0 >= lo) and np.all(init.u0 <= hi)
    assert np.any(init.u0 > lo + 0.01)  # something holds the squat
    # CoM above the foot, between heel and toe, at the centre of pressure
    pose = foot_poses(model, x[None, :9])[0, 0]
    assert 0.06 < pose[0] < model.sole_depth and abs(pose[1]) < 0.2
    assert 0.5 < init.com[1] < 0.9
    assert init.standing_com_y - init.com[1] > 0.15


def test_steady_state_is_the_constrained_minimum(squat):
    """KKT: on the muscles off their bounds, grad sum(u^2) = 2u lies in the span of the moment
    constraint gradients; and re-solving for the same moments returns the same u."""
    model, _, init = squat
    joints = init.x[3:9]
    lo, hi = model.excitation_bounds
    forces = _muscle_forces(model, joints, init.u0)
    h = 1e-7
    dforce = (_muscle_forces(model, joints, init.u0 + h) - forces) / h
    jac = model.muscles.moment_arms.T * dforce  # d(moments)/du
    free = (init.u0 > lo + 1e-9) & (init.u0 < hi - 1e-9)
    assert free.sum() >= 3
    grad = 2 * init.u0[free]
    lam, *_ = np.linalg.lstsq(jac[:, free].T, grad, rcond=None)
    assert np.abs(jac[:, free].T @ lam - grad).max() < 1e-4 * np.abs(grad).max()
    # bound multipliers of the muscles at the lower bound must push up (cost rises off the bound)
    at_lo = init.u0 <= lo + 1e-9
    assert np.all(2 * init.u0[at_lo] - jac[:, at_lo].T @ lam >= -1e-4)
    moments = forces @ model.muscles.moment_arms + passive_moments(
        model.passive, joints, 0 * joints
    )
    np.testing.assert_allclose(steady_state_activations(model, joints, moments), init.u0, atol=1e-6)


def test_standing_reference_height_closed_form(squat):
    """Upright, feet flat on the Winkler foot: each foot sinks d with k d^2 L = m g / 2."""
    model, foot, init = squat
    d = np.sqrt(model.total_mass * model.gravity / 2 / (foot.k * model.foot_length))
    assert init.standing_com_y == pytest.approx(1.04400 - d, abs=5e-5)


def test_economical_in_foot_calls(squat):
    _, _, init = squat
    # per Newton iteration one call for the residual and one for the Jacobian's perturbed poses
    assert init.foot_calls <= 2 * init.newton_iterations + 2
    assert init.newton_iterations <= 10


def test_works_with_a_much_stiffer_foot():
    model = Model.from_preset()
    stiff = AnalyticFoot(stiffness=1e10)
    init = initial_state(model, stiff)
    assert init.max_acceleration < 1e-6
    pose = foot_poses(model, init.x[None, :9])[0, 0]
    assert model.sole_depth - pose[0] < 1e-3  # sinks less than 1 mm


def test_infeasible_steady_state_is_a_typed_error():
    model = Model.from_preset()
    moments = np.array([0.0, 5000.0, 0.0, 0.0, 5000.0, 0.0])  # no one extends a knee that hard
    with pytest.raises(InitialStateError, match="steady state"):
        steady_state_activations(model, np.tile(model.squat_joint_angles, 2), moments)


@pytest.mark.slow
def test_squat_on_the_fe_foot():
    """The real FE foot (coarse mesh) as a job's initial state has it (DirectFE, warm-started
    from the nearest recent solution): still a static squat."""
    from coordinator.verify import DirectFE
    from services.contract import FEResult
    from workers.foot import FootModel
    from workers.foot.model import FootState

    fe = FootModel.from_level("coarse")

    def solve(jobs):
        out = []
        for j in jobs:
            warm = FootState.from_arrays(j.warm_start) if j.warm_start is not None else None
            sol = fe.solve(*j.pose, warm_start=warm)
            state = sol.state.to_arrays() if sol.state is not None else None
            out.append(FEResult(tuple(sol.values), sol.seconds, sol.newton_iterations, "", state))
        return out

    class FE(DirectFE):
        calls = 0

        def loads(self, y, theta, rates=None):
            self.calls += 1
            return super().loads(y, theta)

    model = Model.from_preset()
    foot = FE(solve, fe.in_contact)
    init = initial_state(model, foot)
    assert init.max_acceleration < 1e-6 and init.max_ce_velocity < 1e-9
    assert foot.calls == init.foot_calls <= 30
    pose = foot_poses(model, init.x[None, :9])[0, 0]
    assert 0.06 < pose[0] < 0.07 and abs(pose[1]) < 0.05
