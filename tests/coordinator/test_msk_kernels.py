"""The compiled RHS (coordinator.kernels through coordinator.dynamics) against the plain-numpy
reference of tests/coordinator/dynamics_reference.py, and the kernels' exact properties."""

import numpy as np
import pytest
from analytic_foot import AnalyticFoot
from dynamics_reference import accelerations as ref_accelerations
from dynamics_reference import chain as ref_chain
from dynamics_reference import generalized_forces as ref_forces
from dynamics_reference import state_rate as ref_state_rate

from coordinator import dynamics
from coordinator.model import N_MUSCLES, N_Q, N_STATES, Model

RNG = np.random.default_rng(23)
RTOL = 1e-12  # of each column's largest magnitude; measured ~1e-15


def random_full_states(n: int) -> tuple[np.ndarray, np.ndarray]:
    """States over the whole range a simulation visits (and beyond): joints past their ROM,
    CE lengths from slack to stretched (both force-velocity branches), activations including 0."""
    x = np.zeros((n, N_STATES))
    x[:, :N_Q] = RNG.uniform(-1.5, 1.5, (n, N_Q))
    x[:, 1] = RNG.uniform(0.6, 1.1, n)
    x[:, N_Q : 2 * N_Q] = RNG.uniform(-8.0, 8.0, (n, N_Q))
    x[:, 18:34] = RNG.uniform(0.4, 1.6, (n, N_MUSCLES))
    x[:, 34:] = RNG.uniform(0.0, 1.0, (n, N_MUSCLES))
    x[::5, 34:] = 0.0
    u = RNG.uniform(0.0, 1.0, (n, N_MUSCLES))
    return x, u


def on_the_ground(model: Model, x: np.ndarray) -> np.ndarray:
    """x with the hip height set so that the lower ankle is 60-75 mm up: that foot touches the
    analytic ground (its sole is 70 mm below the ankle) in most rows."""
    x = x.copy()
    x[:, 1] = 0.0
    ankles = dynamics.foot_poses(model, x[:, :N_Q])[:, :, 0].min(axis=1)
    x[:, 1] = RNG.uniform(0.06, 0.075, len(x)) - ankles
    return x


def assert_close_by_column(got: np.ndarray, want: np.ndarray, rtol: float = RTOL) -> None:
    got, want = got.reshape(len(got), -1), want.reshape(len(want), -1)
    scale = np.maximum(np.abs(want).max(axis=0), 1e-300)
    assert (np.abs(got - want) / scale).max() <= rtol


@pytest.mark.parametrize("preset", ["gerritsen", "gait2de"])
def test_state_rate_equals_numpy_reference(preset):
    model = Model.from_preset(preset)
    x, u = random_full_states(200)
    x = on_the_ground(model, x)
    dx, poses, loads = dynamics.state_rate(model, x, u, AnalyticFoot())
    want_dx, want_poses, want_loads = ref_state_rate(model, x, u, AnalyticFoot())
    assert_close_by_column(poses, want_poses)
    assert_close_by_column(loads, want_loads, 1e-9)  # k d^2 with d a difference of lengths
    assert np.count_nonzero(want_loads[:, :, 0]) > 50

    # the same loads into both, so that the comparison is of the dynamics alone
    class Fixed:
        def loads(self, y, theta, rates=None):
            return want_loads.reshape(-1, 4)

    dx, _, _ = dynamics.state_rate(model, x, u, Fixed())
    assert_close_by_column(dx, want_dx)


def test_chain_functions_equal_numpy_reference():
    model = Model.from_preset("gerritsen")
    x, _ = random_full_states(50)
    q, qd = x[:, :N_Q], x[:, N_Q : 2 * N_Q]
    ch = ref_chain(model, q, qd)
    assert_close_by_column(dynamics.mass_matrix(model, q), ch.mass)
    tau = RNG.uniform(-200, 200, (50, 6))
    force, moment = RNG.uniform(0, 1500, (50, 2)), RNG.uniform(-80, 80, (50, 2))
    want = ref_accelerations(model, q, qd, tau, force, moment)
    assert_close_by_column(dynamics.accelerations(model, q, qd, tau, force, moment), want)
    rest = ref_chain(model, q, np.zeros_like(q))
    assert_close_by_column(
        dynamics.static_forces(model, q, force, moment),
        ref_forces(model, rest, np.zeros((50, 6)), force, moment),
    )
    # the kernel's poses are the numpy (complex-capable) foot_poses
    _, _, poses, rates = dynamics._kinematics(model, q, qd)
    np.testing.assert_allclose(poses, dynamics.foot_poses(model, q), rtol=0, atol=1e-15)
    np.testing.assert_allclose(rates, ch.pose_rates, rtol=0, atol=1e-13)


def test_rows_are_independent_bit_for_bit():
    """Each row is computed alone: a simulation's RHS does not depend on its batch."""
    model = Model.from_preset("gerritsen")
    x, u = random_full_states(33)
    foot = AnalyticFoot()
    dx, _, _ = dynamics.state_rate(model, x, u, foot)
    for i in (0, 7, 32):
        one, _, _ = dynamics.state_rate(model, x[i : i + 1], u[i : i + 1], foot)
        np.testing.assert_array_equal(one[0], dx[i])


def test_left_right_symmetric_state_gives_exactly_symmetric_rates():
    model = Model.from_preset("gerritsen")
    x, u = random_full_states(40)
    for r, l, n in ((3, 6, 3), (12, 15, 3), (18, 26, 8), (34, 42, 8)):
        x[:, l : l + n] = x[:, r : r + n]
    x = on_the_ground(model, x)
    u[:, 8:] = u[:, :8]
    dx, poses, loads = dynamics.state_rate(model, x, u, AnalyticFoot())
    assert np.count_nonzero(loads[:, :, 0]) > 40
    np.testing.assert_array_equal(poses[:, 0], poses[:, 1])
    for r, l, n in ((3, 6, 3), (12, 15, 3), (18, 26, 8), (34, 42, 8)):
        np.testing.assert_array_equal(dx[:, r : r + n], dx[:, l : l + n])


def test_legs_do_not_couple_in_the_mass_matrix():
    """What the legs-first Cholesky order relies on for its exact symmetry."""
    model = Model.from_preset("gerritsen")
    x, _ = random_full_states(20)
    mass = dynamics.mass_matrix(model, x[:, :N_Q])
    assert np.all(mass[:, 3:6, 6:9] == 0.0)
    np.testing.assert_array_equal(mass, mass.transpose(0, 2, 1))
