"""Equations of motion M(q) q'' = Q of the 9-DOF planar chain, batched over simulations.

Derivation (Kane's method with segment Jacobians, planar open chain). Every CoM and the
ankle points are p = hip + sum_k R(phi_k) r_k over body-fixed vectors r_k on the way from the
hip. Absolute angles are linear in q (phi = C q), so the Jacobian column of a rotational
coordinate q_i is sum_k C[body(k), i] z x (R r_k), and the only velocity product is centripetal:
dJ/dt q' = -sum_k w_{body(k)}^2 R r_k. Then

    M = sum_b m_b J_b^T J_b + I_b C_b^T C_b
    Q = sum_b J_b^T m_b (g - dJ_b/dt q') + [0, 0, 0, joint moments]
        + J_ankle,y^T F_foot + C_foot^T M_foot

Joint moments act + on the distal, - on the proximal body, so each is the generalised force of its
own relative coordinate. The foot loads are the vertical force at the ankle point (+ up) and the
moment on the foot segment (CCW +), as in the coupling contract (docs/architecture.md).
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from coordinator.foot import FootLoads, checked_loads
from coordinator.model import FOOT_BODIES, N_MUSCLES, N_Q, Model
from coordinator.muscles import muscle_rates, passive_moments

N_DYN_POINTS = 9  # 7 CoMs then the R and L ankle, the first rows of Kinematics.paths


class _Tables(NamedTuple):
    vector_angles: np.ndarray  # [9, K]: body angle of each vector = q @ vector_angles
    rx: np.ndarray  # [K] body-fixed vectors, x and y
    ry: np.ndarray
    com_jac: np.ndarray  # [K, 7 * 7]: sqrt(m_b) x rotational Jacobian coefficients of the CoMs
    ankle_jac: np.ndarray  # [K, 2 * 7]: the same for the two ankles
    com_paths: np.ndarray  # [K, 7]: sqrt(m_b) x paths of the CoMs
    ankle_paths: np.ndarray  # [K, 2]
    translation: np.ndarray  # [14, 2]: sqrt(m_b) x translational Jacobian (x rows, then y rows)
    gravity_w: np.ndarray  # [14]: sqrt(m_b) g, x rows then y rows
    rot_inertia: np.ndarray  # [9, 9]
    foot_angles: np.ndarray  # [2, 9]: rows of the angle map for the two feet
    foot_vectors: list[int]  # one vector on each foot, whose angle is the foot angle
    sqrt_m: np.ndarray  # [7]


@lru_cache(maxsize=8)
def _tables(model: Model) -> _Tables:
    kin = model.kin
    paths = kin.paths[:N_DYN_POINTS]
    coeff = kin.angle_map[kin.vector_body][:, 2:]  # [K, 7]
    rot_jac = paths.T[:, :, None] * coeff[:, None, :]  # [K, P, 7]
    sqrt_m = np.sqrt(kin.masses)
    translation = np.zeros((14, 2))
    translation[:7, 0] = translation[7:, 1] = sqrt_m
    gravity_w = np.zeros(14)
    gravity_w[7:] = -model.gravity * sqrt_m
    n_vec = len(kin.vectors)
    return _Tables(
        vector_angles=kin.angle_map[kin.vector_body].T.copy(),
        rx=kin.vectors[:, 0].copy(),
        ry=kin.vectors[:, 1].copy(),
        com_jac=(rot_jac[:, :7] * sqrt_m[:, None]).reshape(n_vec, -1),
        ankle_jac=rot_jac[:, 7:9].reshape(n_vec, -1).copy(),
        com_paths=paths[:7].T * sqrt_m,
        ankle_paths=paths[7:9].T.copy(),
        translation=translation,
        gravity_w=gravity_w,
        rot_inertia=(kin.angle_map.T * kin.inertias) @ kin.angle_map,
        foot_angles=kin.angle_map[list(FOOT_BODIES)].copy(),
        foot_vectors=[int(np.flatnonzero(kin.vector_body == b)[0]) for b in FOOT_BODIES],
        sqrt_m=sqrt_m,
    )


def _world_vectors(model: Model, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Absolute body angles [N, 7] and the body vectors in the ground frame [N, 2, K]."""
    tab = _tables(model)
    ang = q @ tab.vector_angles
    c, s = np.cos(ang), np.sin(ang)
    w = np.stack((c * tab.rx - s * tab.ry, s * tab.rx + c * tab.ry), axis=1)
    return q @ model.kin.angle_map.T, w


def point_positions(model: Model, q: np.ndarray) -> np.ndarray:
    """Positions [N, P, 2] of every named point in model.kin.points (CoMs, joints, heel, toe)."""
    q = np.atleast_2d(q)
    _, w = _world_vectors(model, q)
    return q[:, None, :2] + np.einsum("ndk,pk->npd", w, model.kin.paths)


def foot_poses(model: Model, q: np.ndarray) -> np.ndarray:
    """(ankle height y, absolute foot angle theta) per foot, [N, 2 feet (R, L), 2]."""
    q = np.atleast_2d(q)
    phi, w = _world_vectors(model, q)
    y = q[:, 1:2] + w[:, 1] @ _tables(model).ankle_paths
    return np.stack((y, phi[:, list(FOOT_BODIES)]), axis=-1)


class _Chain(NamedTuple):
    mass: np.ndarray  # [N, 9, 9]
    wj: np.ndarray  # sqrt(m_b) J_b, x rows of the 7 bodies then y rows, [N, 14, 9]
    accel_w: np.ndarray  # sqrt(m_b) (g - dJ_b/dt q'), same rows, [N, 14]
    ankle_jy: np.ndarray  # rotational part of the ankle y-Jacobians, [N, 2, 7]
    poses: np.ndarray  # foot poses (ankle y, foot angle) [N, 2, 2]
    pose_rates: np.ndarray  # their time derivatives [N, 2, 2] (m/s, rad/s)


def _chain(model: Model, q: np.ndarray, qd: np.ndarray) -> _Chain:
    tab = _tables(model)
    n = q.shape[0]
    ang = q @ tab.vector_angles
    c, s = np.cos(ang), np.sin(ang)
    wx = c * tab.rx - s * tab.ry
    wy = s * tab.rx + c * tab.ry
    # z x w = (-wy, wx) gives the rotational Jacobian columns
    rot = (np.concatenate((-wy, wx)) @ tab.com_jac).reshape(2, n, 7, 7)
    wj = np.concatenate(
        (np.broadcast_to(tab.translation, (n, 14, 2)), rot.transpose(1, 0, 2, 3).reshape(n, 14, 7)),
        axis=2,
    )
    mass = np.matmul(wj.transpose(0, 2, 1), wj) + tab.rot_inertia
    om2 = (qd @ tab.vector_angles) ** 2
    centripetal = (np.concatenate((om2 * wx, om2 * wy)) @ tab.com_paths).reshape(2, n, 7)
    accel_w = centripetal.transpose(1, 0, 2).reshape(n, 14) + tab.gravity_w
    ankle_jy = (wx @ tab.ankle_jac).reshape(n, 2, 7)
    ankle_y = q[:, 1:2] + wy @ tab.ankle_paths
    foot_angle = ang[:, tab.foot_vectors]
    ankle_y_rate = qd[:, 1:2] + (ankle_jy @ qd[:, 2:, None])[:, :, 0]
    foot_angle_rate = qd @ tab.foot_angles.T
    return _Chain(
        mass,
        wj,
        accel_w,
        ankle_jy,
        np.stack((ankle_y, foot_angle), axis=-1),
        np.stack((ankle_y_rate, foot_angle_rate), axis=-1),
    )


def _generalized_forces(model: Model, ch: _Chain, joint_moments, foot_force, foot_moment):
    """Q [N, 9]: gravity, velocity products, joint moments and foot loads."""
    tab = _tables(model)
    rhs = np.matmul(ch.wj.transpose(0, 2, 1), ch.accel_w[:, :, None])[:, :, 0]
    rhs += foot_moment @ tab.foot_angles
    rhs[:, 1] += foot_force.sum(axis=1)
    rhs[:, 2:] += np.matmul(foot_force[:, None, :], ch.ankle_jy)[:, 0]
    rhs[:, 3:] += joint_moments
    return rhs


def _solve(model: Model, ch: _Chain, joint_moments, foot_force, foot_moment) -> np.ndarray:
    rhs = _generalized_forces(model, ch, joint_moments, foot_force, foot_moment)
    return np.linalg.solve(ch.mass, rhs[:, :, None])[:, :, 0]


def static_forces(model: Model, q: np.ndarray, foot_force: np.ndarray, foot_moment: np.ndarray):
    """Q [N, 9] at rest (q' = 0) with zero joint moments: what the joints and the ground must
    balance. Q[:, 1:3] = 0 is whole-body equilibrium; -Q[:, 3:] are the joint moments needed."""
    q = np.atleast_2d(q)
    ch = _chain(model, q, np.zeros_like(q))
    return _generalized_forces(model, ch, np.zeros((q.shape[0], 6)), foot_force, foot_moment)


def mass_matrix(model: Model, q: np.ndarray) -> np.ndarray:
    """M(q) [N, 9, 9]."""
    q = np.atleast_2d(q)
    return _chain(model, q, np.zeros_like(q)).mass


def accelerations(
    model: Model,
    q: np.ndarray,
    qd: np.ndarray,
    joint_moments: np.ndarray,
    foot_force: np.ndarray,
    foot_moment: np.ndarray,
) -> np.ndarray:
    """q'' [N, 9] from q, q' [N, 9], joint moments [N, 6] (R hip, knee, ankle, L ...) and the foot
    loads [N, 2] (R, L): vertical force at the ankle [N, + up], moment on the foot [N m, CCW +]."""
    q, qd = np.atleast_2d(q), np.atleast_2d(qd)
    return _solve(model, _chain(model, q, qd), joint_moments, foot_force, foot_moment)


def state_rate(
    model: Model, x: np.ndarray, u: np.ndarray, foot: FootLoads
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dx/dt [N, 50] of the full model with excitations u [N, 16], in one foot.loads call.

    Also returns the foot poses [N, 2, 2] (ankle y, foot angle) and loads [N, 2, 4] at x: the pose
    depends on q only, so it is known before the accelerations and queried once for all
    simulations and both feet. The foot is also told each pose's rate (where the path goes next;
    a surrogate may solve ahead of it).
    """
    n = x.shape[0]
    q, qd = x[:, :N_Q], x[:, N_Q : 2 * N_Q]
    l, a = x[:, 18 : 18 + N_MUSCLES], x[:, 18 + N_MUSCLES :]
    ch = _chain(model, q, qd)
    poses = ch.poses
    rates = ch.pose_rates.reshape(2 * n, 2)
    loads = checked_loads(foot, poses.reshape(2 * n, 2), rates).reshape(n, 2, 4)
    force, v, adot = muscle_rates(model.muscles, q[:, 3:], l, a, u)
    tau = force @ model.muscles.moment_arms + passive_moments(model.passive, q[:, 3:], qd[:, 3:])
    qdd = _solve(model, ch, tau, loads[:, :, 0], loads[:, :, 1])
    return np.concatenate((qd, qdd, v, adot), axis=1), poses, loads


def centre_of_mass(model: Model, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Whole-body CoM (x, y, vx, vy) [N, 4]."""
    q, qd = np.atleast_2d(q), np.atleast_2d(qd)
    tab = _tables(model)
    m = model.kin.masses
    pos = m @ point_positions(model, q)[:, :7]
    v = (_chain(model, q, qd).wj @ qd[:, :, None])[:, :, 0]  # sqrt(m_b) x CoM velocities
    momentum = np.stack((v[:, :7] @ tab.sqrt_m, v[:, 7:] @ tab.sqrt_m), axis=1)
    return np.concatenate((pos, momentum), axis=1) / m.sum()


def energy(model: Model, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(kinetic, gravitational potential with datum y = 0) [J], each [N]."""
    q, qd = np.atleast_2d(q), np.atleast_2d(qd)
    mass = mass_matrix(model, q)
    kinetic = 0.5 * np.einsum("ni,nij,nj->n", qd, mass, qd)
    y = point_positions(model, q)[:, :7, 1]
    return kinetic, model.gravity * (y @ model.kin.masses)
