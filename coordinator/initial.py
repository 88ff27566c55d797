"""The initial state: a static squat on the feet and the optimal steady state of the muscles.

As in the paper (Methods): the joint angles of the squat are fixed (model data
`initial_squat_deg`, the same on both sides); the vertical position and the trunk angle are
solved so that the model rests on its feet with zero accelerations; then the muscle states
(activations = the excitations u0, CE lengths isometric) come from the steady state that
minimises sum(u^2) while producing exactly the joint moments that equilibrium needs (u within
the excitation bounds).

Foot calls are the expensive part (with the FE foot each may be a solve), so the rigid-body
equilibrium is a Newton iteration in the foot pose (ankle height, foot angle) whose
finite-difference Jacobian comes in a second batched `loads` call after the residual's (so a
direct FE foot warm-starts the perturbed poses from the unperturbed solutions), for the squat
and the upright reference posture (whose CoM height is the jump-height datum) together, one
pose per posture since both feet are in the same pose.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from coordinator.dynamics import centre_of_mass, foot_poses, state_rate, static_forces
from coordinator.foot import FootLoads, checked_loads
from coordinator.model import N_MUSCLES, N_Q, N_STATES, Model
from coordinator.muscles import (
    isometric_length,
    mtu_length,
    passive_moments,
    see_force,
)

STEP_Y, STEP_THETA = 1e-7, 1e-6  # finite-difference steps of the pose Jacobian [m, rad]
MAX_MOVE_Y, MAX_MOVE_THETA = 2e-3, 0.05  # Newton step limits, so a stiff foot cannot throw it off


class InitialStateError(RuntimeError):
    """No static equilibrium or no feasible muscle steady state was found."""


@dataclass(frozen=True)
class InitialState:
    """x: float64[50] state at t = 0; u0: float64[16] excitations holding it (= activations)."""

    x: np.ndarray
    u0: np.ndarray
    standing_com_y: float  # CoM height standing upright on the same feet [m], the jump datum
    com: np.ndarray  # squat CoM (x, y, vx, vy)
    foot_calls: int  # foot.loads calls spent, including the final check
    newton_iterations: int
    max_acceleration: float  # max |q''| at x [m/s^2, rad/s^2], the check of the equilibrium
    max_ce_velocity: float  # max |dl/dt| at x [Lceopt/s]


def posture(model: Model, joint_angles: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """q [P, 9]: both legs at joint_angles [P, 3], the feet at pose [P, 2] (ankle y, angle)."""
    joint_angles, pose = np.atleast_2d(joint_angles), np.atleast_2d(pose)
    q = np.zeros((len(pose), N_Q))
    q[:, 2] = pose[:, 1] - joint_angles.sum(axis=1)
    q[:, 3:6] = joint_angles
    q[:, 6:9] = joint_angles
    q[:, 1] = pose[:, 0] - foot_poses(model, q)[:, 0, 0]
    return q


def _pose_step(r: np.ndarray, r0: np.ndarray, free: bool) -> np.ndarray:
    """The Newton step in the pose (ankle y, foot angle) from the scaled residual r0 and the
    residuals r at the perturbed poses, within the step limits (free: the foot angle is solved
    too)."""
    if free:
        jac = np.stack(((r[0] - r0) / STEP_Y, (r[1] - r0) / STEP_THETA), axis=1)
    else:
        jac = np.array([[(r[0, 0] - r0[0]) / STEP_Y]])
    if abs(np.linalg.det(jac)) < 1e-12:  # not in contact yet: push the feet down
        return np.array([-MAX_MOVE_Y, 0.0])
    s = np.zeros(2)
    s[: len(r0)] = -np.linalg.solve(jac, r0)
    return s / max(abs(s[0]) / MAX_MOVE_Y, abs(s[1]) / MAX_MOVE_THETA, 1.0)


def static_equilibrium(
    model: Model,
    foot: FootLoads,
    joint_angles: np.ndarray,
    free_angle: np.ndarray,
    tol: float = 1e-10,
    max_iter: int = 60,
) -> tuple[np.ndarray, int, int]:
    """q [P, 9] of postures [P, 3] at rest on both feet.

    With free_angle[p] the ankle height and the foot (so the trunk) angle are solved for vertical
    force and moment balance (zero accelerations: the squat); otherwise the feet stay flat and only
    the ankle height is solved so that the feet carry body weight (the upright reference, whose
    moment balance is left to the ankle muscles). Returns (q, foot calls, iterations); tol is
    relative to body weight and to body weight x 0.1 m.
    """
    joint_angles = np.atleast_2d(np.asarray(joint_angles, dtype=float))
    free = np.broadcast_to(np.asarray(free_angle, dtype=bool), (len(joint_angles),))
    n = len(joint_angles)
    weight = model.total_mass * model.gravity
    scale = np.array([weight, 0.1 * weight])
    pose = np.tile([model.sole_depth - 1e-3, 0.0], (n, 1))  # feet flat, 1 mm deep
    h = np.array([[STEP_Y, 0.0], [0.0, STEP_THETA]])  # finite-difference steps of the Jacobian
    todo = np.ones(n, dtype=bool)
    best, best_pose = np.full(n, np.inf), pose.copy()
    step, alpha = np.zeros((n, 2)), np.ones(n)
    calls = 0

    def residuals(rows: np.ndarray, poses: np.ndarray) -> np.ndarray:
        nonlocal calls
        loads = checked_loads(foot, poses)
        calls += 1
        q = posture(model, joint_angles[rows], poses)
        both = np.repeat(loads[:, None, :2], 2, axis=1)  # the same pose on both feet
        return static_forces(model, q, both[..., 0], both[..., 1])[:, 1:3] / scale

    for it in range(1, max_iter + 1):
        idx = np.flatnonzero(todo)
        res = residuals(idx, pose[idx])
        newton = []  # postures that improved: a new Newton step from here
        for k, i in enumerate(idx):
            r0 = res[k] if free[i] else res[k, :1]
            if np.abs(r0).max() < tol:
                todo[i] = False
                continue
            norm = float(r0 @ r0)
            if norm >= best[i] and alpha[i] > 1e-4:  # worse: backtrack along the Newton step
                alpha[i] *= 0.5
                pose[i] = best_pose[i] + alpha[i] * step[i]
                continue
            best[i], best_pose[i], alpha[i] = norm, pose[i], 1.0
            newton.append((i, r0))
        if newton:
            # the perturbed poses in a call of their own, after the unperturbed ones: a direct FE
            # foot then warm-starts them from those (an FE answer depends on its path at the
            # solver's tolerance, far more than a finite-difference step moves it)
            width = [2 if free[i] else 1 for i, _ in newton]
            rows = np.repeat([i for i, _ in newton], width)
            trial = np.concatenate(
                [pose[i] + h[:w] for (i, _), w in zip(newton, width, strict=True)]
            )
            dres = residuals(rows, trial)
            start = np.concatenate(([0], np.cumsum(width)))
            for k, (i, r0) in enumerate(newton):
                step[i] = _pose_step(dres[start[k] : start[k + 1]], r0, free[i])
                pose[i] = pose[i] + step[i]
        if not todo.any():
            return posture(model, joint_angles, pose), calls, it
    raise InitialStateError(
        f"no static equilibrium within {max_iter} Newton iterations; scaled residuals "
        f"{best.tolist()}, poses (ankle y, foot angle) {pose.tolist()}"
    )


def _muscle_forces(model: Model, joint_angles: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Isometric tendon forces [N] of the 16 muscles at activations a [16] (v = 0)."""
    m = model.muscles
    l = isometric_length(m, joint_angles, a)
    return m.fmax * see_force(m, mtu_length(m, joint_angles), l)


def steady_state_activations(
    model: Model, joint_angles: np.ndarray, moments: np.ndarray, tol: float = 1e-10
) -> np.ndarray:
    """Activations a [16] (= excitations) minimising sum(a^2) within the excitation bounds such
    that the isometric muscle moments plus the passive moments equal `moments` [6] [N m].

    SLSQP finds the active set; a Newton iteration on the free muscles (minimum-norm correction)
    then meets the moments to `tol` N m.
    """
    lo, hi = model.excitation_bounds
    arms = model.muscles.moment_arms
    need = moments - passive_moments(model.passive, joint_angles, np.zeros(6))

    def residual(a: np.ndarray) -> np.ndarray:
        return _muscle_forces(model, joint_angles, a) @ arms - need

    def jacobian(a: np.ndarray) -> np.ndarray:  # forces depend on their own activation only
        h = 1e-7
        df = (
            _muscle_forces(model, joint_angles, a + h) - _muscle_forces(model, joint_angles, a)
        ) / h
        return arms.T * df

    sol = minimize(
        lambda a: float(a @ a),
        np.full(N_MUSCLES, 0.1),
        jac=lambda a: 2.0 * a,
        bounds=[(lo, hi)] * N_MUSCLES,
        constraints=[{"type": "eq", "fun": residual, "jac": jacobian}],
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 200},
    )
    a = np.clip(sol.x, lo, hi)
    for _ in range(20):
        r = residual(a)
        if np.abs(r).max() < tol:
            return a
        free = (a > lo + 1e-9) & (a < hi - 1e-9)
        jac = jacobian(a)[:, free]
        a[free] -= np.linalg.lstsq(jac, r, rcond=None)[0]
        a = np.clip(a, lo, hi)
    raise InitialStateError(
        f"no muscle steady state within the excitation bounds [{lo}, {hi}] gives the joint "
        f"moments {moments.tolist()} N m at joint angles {joint_angles.tolist()} rad "
        f"(residual {residual(a).tolist()} N m)"
    )


def initial_state(model: Model, foot: FootLoads) -> InitialState:
    """The static squat with its optimal muscle steady state, and the standing CoM height."""
    postures = np.stack((model.squat_joint_angles, np.zeros(3)))
    q, calls, iterations = static_equilibrium(model, foot, postures, free_angle=[True, False])
    standing_com_y = float(centre_of_mass(model, q[1], np.zeros(N_Q))[0, 1])
    q = q[:1]
    pose = foot_poses(model, q)[0, 0]
    loads = checked_loads(foot, pose[None, :])
    calls += 1
    both = np.repeat(loads[:, None, :2], 2, axis=1)
    moments = -static_forces(model, q, both[..., 0], both[..., 1])[0, 3:]
    joints = q[0, 3:]
    a = steady_state_activations(model, joints, moments)
    x = np.zeros(N_STATES)
    x[:N_Q] = q[0]
    x[18 : 18 + N_MUSCLES] = isometric_length(model.muscles, joints, a)
    x[18 + N_MUSCLES :] = a
    rate, _, _ = state_rate(model, x[None, :], a[None, :], foot)
    calls += 1
    return InitialState(
        x=x,
        u0=a.copy(),
        standing_com_y=standing_com_y,
        com=centre_of_mass(model, q, np.zeros_like(q))[0],
        foot_calls=calls,
        newton_iterations=iterations,
        max_acceleration=float(np.abs(rate[0, N_Q : 2 * N_Q]).max()),
        max_ce_velocity=float(np.abs(rate[0, 18 : 18 + N_MUSCLES]).max()),
    )


def cached_initial_state(model: Model, foot: FootLoads, path: Path) -> InitialState:
    """initial_state(model, foot), kept in `path` (npz) and read from it when it exists."""
    if path.exists():
        with np.load(path) as f:
            scalars = {k: f[k].item() for k in f.files if f[k].ndim == 0}
            return InitialState(**{k: f[k] for k in f.files if f[k].ndim > 0}, **scalars)
    init = initial_state(model, foot)
    tmp = path.with_name(path.stem + ".tmp.npz")
    np.savez(tmp, **{k: np.asarray(v) for k, v in asdict(init).items()})
    tmp.replace(path)
    return init
