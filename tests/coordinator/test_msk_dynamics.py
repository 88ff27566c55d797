"""Equations of motion: mass matrix, a numerical Lagrangian, conservation laws in flight."""

import numpy as np
import pytest

from coordinator import dynamics
from coordinator.model import N_MUSCLES, N_Q, N_STATES, Model

MODEL = Model.from_preset("gerritsen")
RNG = np.random.default_rng(7)


def random_states(n: int) -> tuple[np.ndarray, np.ndarray]:
    q = RNG.uniform(-1.0, 1.0, (n, N_Q))
    q[:, :2] = RNG.uniform(-0.5, 1.5, (n, 2))
    qd = RNG.uniform(-3.0, 3.0, (n, N_Q))
    return q, qd


def complex_step(fun, q: np.ndarray, direction: np.ndarray, h: float = 1e-30) -> np.ndarray:
    """Directional derivative of a real-analytic function of q, exact to round-off."""
    return np.imag(fun(q + 1j * h * direction)) / h


def kinetic_from_points(q: np.ndarray, qd: np.ndarray) -> float:
    """Kinetic energy from CoM velocities (complex-step derivatives of the CoM positions) and
    body angular velocities only."""
    v = complex_step(lambda z: dynamics.point_positions(MODEL, z)[0, :7], q, qd)
    omega = MODEL.kin.angle_map @ qd
    return 0.5 * (MODEL.kin.masses @ (v**2).sum(axis=1)) + 0.5 * MODEL.kin.inertias @ omega**2


def potential(q: np.ndarray) -> np.ndarray:
    return MODEL.gravity * (dynamics.point_positions(MODEL, q)[0, :7, 1] @ MODEL.kin.masses)


def test_mass_matrix_symmetric_positive_definite_total_mass():
    q, _ = random_states(50)
    mass = dynamics.mass_matrix(MODEL, q)
    assert np.abs(mass - mass.transpose(0, 2, 1)).max() < 1e-12
    assert np.linalg.eigvalsh(mass).min() > 1e-4
    np.testing.assert_allclose(mass[:, 0, 0], 75.0, rtol=1e-14)
    np.testing.assert_allclose(mass[:, 1, 1], 75.0, rtol=1e-14)
    assert np.abs(mass[:, 0, 1]).max() == 0.0


def test_kinetic_energy_matches_point_velocities():
    q, qd = random_states(10)
    kinetic, _ = dynamics.energy(MODEL, q, qd)
    for i in range(10):
        ref = kinetic_from_points(q[i], qd[i])
        assert abs(kinetic[i] - ref) < 1e-13 * ref


def test_equations_of_motion_match_numerical_lagrangian():
    """M q'' + dM/dt q' - dT/dq + dV/dq = Q_ext, with T, V and the virtual work of the external
    loads built from point positions only (complex-step and finite differences), never from the
    Jacobians under test."""
    q_all, qd_all = random_states(4)
    h = 1e-6
    eye = np.eye(N_Q)
    ankles = [MODEL.kin.points.index("R.ankle"), MODEL.kin.points.index("L.ankle")]
    for q, qd in zip(q_all, qd_all, strict=True):
        tau = RNG.uniform(-100, 100, 6)
        force, moment = RNG.uniform(0, 1500, 2), RNG.uniform(-80, 80, 2)
        qdd = dynamics.accelerations(MODEL, q[None], qd[None], tau[None], force[None], moment[None])

        def momentum(qq, vv):  # dT/dq'; T is quadratic in q', so a unit central difference is exact
            return np.array(
                [
                    (kinetic_from_points(qq, vv + e) - kinetic_from_points(qq, vv - e)) / 2
                    for e in eye
                ]
            )

        mass = np.array([(momentum(q, qd + e) - momentum(q, qd - e)) / 2 for e in eye])
        dmass_qd = (momentum(q + h * qd, qd) - momentum(q - h * qd, qd)) / (2 * h)
        dt_dq = np.array(
            [(kinetic_from_points(q + h * e, qd) - kinetic_from_points(q - h * e, qd)) / (2 * h)
             for e in eye]
        )  # fmt: skip
        dv_dq = np.array([complex_step(potential, q, e) for e in eye])
        ankle_dy = np.array(
            [complex_step(lambda z: dynamics.point_positions(MODEL, z)[0, ankles, 1], q, e)
             for e in eye]
        )  # fmt: skip
        q_ext = ankle_dy @ force + MODEL.kin.angle_map[[3, 6]].T @ moment
        q_ext[3:] += tau
        lhs = mass @ qdd[0] + dmass_qd - dt_dq + dv_dq
        scale = np.abs(mass @ qdd[0]).max() + np.abs(dv_dq).max()
        assert np.abs(lhs - q_ext).max() < 1e-7 * scale
        np.testing.assert_allclose(mass, dynamics.mass_matrix(MODEL, q)[0], atol=1e-12)


def rk4_flight(q0, qd0, dt, t_end):
    """Gravity only, no muscles, no ground, no passive moments."""

    def rate(x):
        q, qd = x[:, :N_Q], x[:, N_Q:]
        zero6, zero2 = np.zeros((len(x), 6)), np.zeros((len(x), 2))
        return np.concatenate((qd, dynamics.accelerations(MODEL, q, qd, zero6, zero2, zero2)), 1)

    x = np.concatenate((q0, qd0), axis=1)
    out = [x]
    for _ in range(int(round(t_end / dt))):
        k1 = rate(x)
        k2 = rate(x + 0.5 * dt * k1)
        k3 = rate(x + 0.5 * dt * k2)
        k4 = rate(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.stack(out, axis=1)


@pytest.fixture(scope="module")
def flight():
    q0 = np.array([[0.0, 0.68, -0.57, 1.57, -1.57, 0.57, 1.2, -0.8, 0.2]])
    qd0 = np.array([[1.0, 2.5, 1.0, 3.0, -5.0, 8.0, -4.0, 6.0, -3.0]])
    dt = 2e-4
    return rk4_flight(q0, qd0, dt, 0.5)[0], dt


def test_flight_energy_conserved(flight):
    traj, _ = flight
    kinetic, pot = dynamics.energy(MODEL, traj[:, :N_Q], traj[:, N_Q:])
    total = kinetic + pot
    assert abs(kinetic[-1] - kinetic[0]) > 1.0  # energy really is exchanged between T and V
    assert np.abs(total - total[0]).max() < 1e-6 * abs(total[0])


def test_flight_momentum_and_com_ballistic(flight):
    traj, dt = flight
    t = np.arange(len(traj)) * dt
    com = dynamics.centre_of_mass(MODEL, traj[:, :N_Q], traj[:, N_Q:])
    np.testing.assert_allclose(com[:, 2], com[0, 2], atol=1e-10)  # horizontal momentum
    np.testing.assert_allclose(com[:, 3], com[0, 3] - MODEL.gravity * t, atol=1e-9)
    np.testing.assert_allclose(
        com[:, 1], com[0, 1] + com[0, 3] * t - 0.5 * MODEL.gravity * t**2, atol=1e-9
    )
    # angular momentum about the whole-body CoM
    pts = dynamics.point_positions(MODEL, traj[:, :N_Q])[:, :7]
    h = 1e-6
    vel = (
        dynamics.point_positions(MODEL, traj[:, :N_Q] + h * traj[:, N_Q:])[:, :7]
        - dynamics.point_positions(MODEL, traj[:, :N_Q] - h * traj[:, N_Q:])[:, :7]
    ) / (2 * h)
    r = pts - com[:, None, :2]
    v = vel - com[:, None, 2:]
    omega = traj[:, N_Q:] @ MODEL.kin.angle_map.T
    ang = (MODEL.kin.masses * (r[..., 0] * v[..., 1] - r[..., 1] * v[..., 0])).sum(1)
    ang += omega @ MODEL.kin.inertias
    assert np.abs(ang - ang[0]).max() < 1e-7 * np.abs(ang).max()
    assert np.abs(omega[-1] - omega[0]).max() > 0.1  # the segments do exchange momentum


def test_com_acceleration_is_gravity_at_random_states():
    q, qd = random_states(20)
    zero2 = np.zeros((20, 2))
    tau = RNG.uniform(-200, 200, (20, 6))  # internal moments cannot move the CoM
    qdd = dynamics.accelerations(MODEL, q, qd, tau, zero2, zero2)
    h = 1e-5
    v_plus = dynamics.centre_of_mass(MODEL, q + h * qd, qd + h * qdd)[:, 2:]
    v_minus = dynamics.centre_of_mass(MODEL, q - h * qd, qd - h * qdd)[:, 2:]
    acc = (v_plus - v_minus) / (2 * h)
    np.testing.assert_allclose(acc[:, 0], 0.0, atol=1e-5)
    np.testing.assert_allclose(acc[:, 1], -MODEL.gravity, atol=1e-5)


def test_foot_force_accelerates_com_by_f_over_m():
    q, qd = random_states(5)
    force = np.tile([300.0, 450.0], (5, 1))
    qdd = dynamics.accelerations(MODEL, q, qd, np.zeros((5, 6)), force, np.zeros((5, 2)))
    h = 1e-5
    v_plus = dynamics.centre_of_mass(MODEL, q + h * qd, qd + h * qdd)[:, 3]
    v_minus = dynamics.centre_of_mass(MODEL, q - h * qd, qd - h * qdd)[:, 3]
    np.testing.assert_allclose((v_plus - v_minus) / (2 * h), 750.0 / 75.0 - 9.81, atol=1e-5)


def test_batched_equals_single():
    q, qd = random_states(33)
    tau = RNG.uniform(-200, 200, (33, 6))
    f, m = RNG.uniform(0, 900, (33, 2)), RNG.uniform(-50, 50, (33, 2))
    batch = dynamics.accelerations(MODEL, q, qd, tau, f, m)
    for i in range(33):
        one = dynamics.accelerations(
            MODEL, q[i : i + 1], qd[i : i + 1], tau[i : i + 1], f[i : i + 1], m[i : i + 1]
        )
        assert np.abs(one[0] - batch[i]).max() <= 1e-12 * (1 + np.abs(batch[i]).max())


def test_pose_rates_are_time_derivatives_of_foot_poses():
    """The rates passed to the foot (where its path goes next) are d/dt of foot_poses along
    q' (complex step: exact to round-off)."""
    q, qd = random_states(20)
    u = np.full((20, N_MUSCLES), 0.3)
    seen = {}

    class Recorder:
        def loads(self, y, theta, rates=None):
            seen["rates"] = rates
            return np.zeros((len(y), 4))

    x = np.full((20, N_STATES), 0.1)
    x[:, :N_Q], x[:, N_Q : 2 * N_Q] = q, qd
    dynamics.state_rate(MODEL, x, u, Recorder())
    for i in range(20):
        want = complex_step(lambda z: dynamics.foot_poses(MODEL, z)[0], q[i], qd[i])
        np.testing.assert_allclose(seen["rates"].reshape(20, 2, 2)[i], want, rtol=0, atol=1e-12)
