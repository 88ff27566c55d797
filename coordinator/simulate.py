"""Forward simulation of a batch of jumps until take-off, lock-step with fixed-step RK4.

All simulations of a batch advance together, and each right-hand-side evaluation makes one
`foot.loads` call for every active simulation and both feet. RK4's first stage of a step is the
evaluation at the end of the previous one, so a step costs exactly 4 foot calls, and the loads at
every step end (recorded, and used for take-off detection) come for free.

Take-off: the first step end at which both feet carry no load (force <= takeoff_force, default 0).
The take-off instant is located inside that step by linear interpolation of the height of the
lowest heel or toe point, which crosses zero when the sole leaves the ground. From then on that
simulation is frozen and costs no foot queries; the batch ends when all have taken off, or at
t_max. The objective (Eq. 3) y + v_y^2 / (2 g) of the CoM is taken at the end of the take-off step:
in flight it is invariant (the CoM is ballistic), so no interpolation is needed for it. A
simulation that has not taken off by t_max reports took_off = False, takeoff_time = NaN and its
objective at t_max.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coordinator.dynamics import centre_of_mass, point_positions, state_rate
from coordinator.excitation import check_params, excitation_at, node_times, node_values
from coordinator.foot import FootLoads
from coordinator.initial import InitialState, initial_state
from coordinator.model import N_Q, N_STATES, Model

SOLE_POINTS = ("R.heel", "R.toe", "L.heel", "L.toe")


class SimulationError(RuntimeError):
    """A simulation produced non-finite states (e.g. too large a step)."""


@dataclass(frozen=True)
class SimulationResult:
    """Trajectories on the step-end grid t [T]; entries after a simulation's take-off are NaN."""

    t: np.ndarray  # [T] s
    states: np.ndarray  # [n, T, 50]
    foot_loads: np.ndarray  # [n, T, 2 feet (R, L), 4] force, moment, peak_pressure, peak_von_mises
    foot_poses: np.ndarray  # [n, T, 2, 2] ankle y [m], foot angle [rad]
    com: np.ndarray  # [n, T, 4] CoM x, y, vx, vy
    objective: np.ndarray  # [n] y + vy^2 / (2 g) at take-off [m]
    jump_height: np.ndarray  # [n] objective - standing CoM height [m]
    takeoff_time: np.ndarray  # [n] s, NaN if no take-off before t_max
    took_off: np.ndarray  # [n] bool
    steps: np.ndarray  # [n] RK4 steps integrated
    foot_calls: int  # foot.loads calls for the whole batch
    standing_com_y: float
    dt: float

    def save_npz(self, path: str | Path) -> None:
        np.savez_compressed(path, **{k: np.asarray(v) for k, v in self.__dict__.items()})


def _lowest_sole_point(model: Model, q: np.ndarray) -> np.ndarray:
    idx = [model.kin.points.index(p) for p in SOLE_POINTS]
    return point_positions(model, q)[:, idx, 1].min(axis=1)


def _objective(model: Model, x: np.ndarray) -> np.ndarray:
    """Eq. 3 at states x [m, 50]: CoM height + v_y^2 / (2 g) [m]."""
    com = centre_of_mass(model, x[:, :N_Q], x[:, N_Q : 2 * N_Q])
    return com[:, 1] + com[:, 3] ** 2 / (2.0 * model.gravity)


def _rk4_step(
    model: Model,
    foot: FootLoads,
    xa: np.ndarray,
    k1: np.ndarray,
    excitation: tuple[np.ndarray, np.ndarray],
    t: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One RK4 step from xa at t (k1: the rate there): the new states, and the rate, foot poses
    and loads at them (the next step's first stage)."""
    times, vals = excitation
    u_mid = excitation_at(times, vals, t + 0.5 * dt)
    u_end = excitation_at(times, vals, t + dt)
    k2, _, _ = state_rate(model, xa + 0.5 * dt * k1, u_mid, foot)
    k3, _, _ = state_rate(model, xa + 0.5 * dt * k2, u_mid, foot)
    k4, _, _ = state_rate(model, xa + dt * k3, u_end, foot)
    x_new = xa + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    k1, poses, loads = state_rate(model, x_new, u_end, foot)
    return x_new, k1, poses, loads


def _takeoff_fraction(model: Model, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Where in a step from q0 to q1 the lowest sole point crosses zero (linear), in [0, 1]."""
    c0 = _lowest_sole_point(model, q0)
    c1 = _lowest_sole_point(model, q1)
    return np.where(c1 > c0, np.clip(-c0 / np.where(c1 > c0, c1 - c0, 1.0), 0, 1), 1.0)


@dataclass
class _Integration:
    """What the lock-step integration produced, per simulation and per step end."""

    record: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]  # active, x, poses, loads
    objective: np.ndarray
    takeoff: np.ndarray
    steps: np.ndarray
    calls: int


def _integrate(
    model: Model,
    foot: FootLoads,
    x0: InitialState,
    params: np.ndarray,
    dt: float,
    t_max: float,
    takeoff_force: float,
) -> _Integration:
    """All simulations in lock-step from x0 until each has taken off, or t_max."""
    n = params.shape[0]
    times, values = node_times(model), node_values(params, x0.u0)
    n_steps = int(round(t_max / dt))

    xa = np.tile(x0.x, (n, 1))  # states of the active simulations, in ascending order
    active, vals = np.arange(n), values
    k1, poses, loads = state_rate(model, xa, excitation_at(times, vals, 0.0), foot)
    out = _Integration(
        record=[(active, xa, poses, loads)],
        objective=np.full(n, np.nan),
        takeoff=np.full(n, np.nan),
        steps=np.zeros(n, dtype=int),
        calls=1,
    )
    for step in range(n_steps):
        t = step * dt
        x_new, k1, poses, loads = _rk4_step(model, foot, xa, k1, (times, vals), t, dt)
        out.calls += 4
        if not np.all(np.isfinite(x_new)):
            bad = active[np.flatnonzero(~np.all(np.isfinite(x_new), axis=1))[0]]
            raise SimulationError(f"simulation {bad} has non-finite states at t={t + dt:.4f} s")
        out.steps[active] += 1
        out.record.append((active, x_new, poses, loads))
        off = loads[:, :, 0].max(axis=1) <= takeoff_force
        if off.any():
            done = active[off]
            frac = _takeoff_fraction(model, xa[off, :N_Q], x_new[off, :N_Q])
            out.takeoff[done] = t + frac * dt
            out.objective[done] = _objective(model, x_new[off])
            keep = ~off
            active, vals, k1, x_new = active[keep], vals[keep], k1[keep], x_new[keep]
            if active.size == 0:
                break
        xa = x_new
    if active.size:
        out.objective[active] = _objective(model, xa)
    return out


def _trajectories(
    model: Model, record: list, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The record on the step-end grid: states, foot loads, foot poses and CoM, NaN after each
    simulation's take-off."""
    n_t = len(record)
    states = np.full((n, n_t, N_STATES), np.nan)
    foot_loads = np.full((n, n_t, 2, 4), np.nan)
    foot_poses = np.full((n, n_t, 2, 2), np.nan)
    for j, (idx, xs, ps, ls) in enumerate(record):
        states[idx, j], foot_poses[idx, j], foot_loads[idx, j] = xs, ps, ls
    flat = states.reshape(-1, N_STATES)
    com = np.full((n * n_t, 4), np.nan)
    ok = np.isfinite(flat[:, 0])
    com[ok] = centre_of_mass(model, flat[ok, :N_Q], flat[ok, N_Q : 2 * N_Q])
    return states, foot_loads, foot_poses, com.reshape(n, n_t, 4)


def simulate(
    model: Model,
    excitations: np.ndarray,
    foot: FootLoads,
    x0: InitialState | None = None,
    dt: float = 2e-4,
    t_max: float = 1.0,
    takeoff_force: float = 0.0,
) -> SimulationResult:
    """Simulate excitations [n, 32] (coordinator.excitation layout) from x0 (default: the squat
    of initial_state(model, foot)) with RK4 at step dt until take-off or t_max."""
    params = check_params(model, excitations)
    if not (np.isfinite(dt) and dt > 0.0 and np.isfinite(t_max) and t_max > dt):
        raise ValueError(f"need 0 < dt < t_max, got dt={dt!r}, t_max={t_max!r}")
    if x0 is None:
        x0 = initial_state(model, foot)
    elif not isinstance(x0, InitialState):
        raise TypeError(f"x0 must be an InitialState from initial_state(), got {type(x0).__name__}")
    run = _integrate(model, foot, x0, params, dt, t_max, takeoff_force)
    states, foot_loads, foot_poses, com = _trajectories(model, run.record, params.shape[0])
    return SimulationResult(
        t=np.arange(len(run.record)) * dt,
        states=states,
        foot_loads=foot_loads,
        foot_poses=foot_poses,
        com=com,
        objective=run.objective,
        jump_height=run.objective - x0.standing_com_y,
        takeoff_time=run.takeoff,
        took_off=np.isfinite(run.takeoff),
        steps=run.steps,
        foot_calls=run.calls,
        standing_com_y=x0.standing_com_y,
        dt=dt,
    )
