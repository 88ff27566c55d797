"""Plain-numpy reference of the 50-state right-hand side, for tests and benchmarks only.

An independent formulation of what coordinator.kernels compiles: the chain as batched matrix
products (sqrt(m) J stacked, M = W^T W), the muscles through the numpy functions of
coordinator.muscles, and q'' by np.linalg.solve. tests/coordinator/test_msk_kernels.py holds the
kernels to it at round-off; benchmarks/dynamics.py times it as the 'numpy' column.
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
    )


class Chain(NamedTuple):
    mass: np.ndarray  # [N, 9, 9]
    wj: np.ndarray  # sqrt(m_b) J_b, x rows of the 7 bodies then y rows, [N, 14, 9]
    accel_w: np.ndarray  # sqrt(m_b) (g - dJ_b/dt q'), same rows, [N, 14]
    ankle_jy: np.ndarray  # rotational part of the ankle y-Jacobians, [N, 2, 7]
    poses: np.ndarray  # foot poses (ankle y, foot angle) [N, 2, 2]
    pose_rates: np.ndarray  # their time derivatives [N, 2, 2] (m/s, rad/s)


def chain(model: Model, q: np.ndarray, qd: np.ndarray) -> Chain:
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
    return Chain(
        mass,
        wj,
        accel_w,
        ankle_jy,
        np.stack((ankle_y, foot_angle), axis=-1),
        np.stack((ankle_y_rate, foot_angle_rate), axis=-1),
    )


def generalized_forces(model: Model, ch: Chain, joint_moments, foot_force, foot_moment):
    """Q [N, 9]: gravity, velocity products, joint moments and foot loads."""
    tab = _tables(model)
    rhs = np.matmul(ch.wj.transpose(0, 2, 1), ch.accel_w[:, :, None])[:, :, 0]
    rhs += foot_moment @ tab.foot_angles
    rhs[:, 1] += foot_force.sum(axis=1)
    rhs[:, 2:] += np.matmul(foot_force[:, None, :], ch.ankle_jy)[:, 0]
    rhs[:, 3:] += joint_moments
    return rhs


def accelerations(model: Model, q, qd, joint_moments, foot_force, foot_moment) -> np.ndarray:
    ch = chain(model, q, qd)
    rhs = generalized_forces(model, ch, joint_moments, foot_force, foot_moment)
    return np.linalg.solve(ch.mass, rhs[:, :, None])[:, :, 0]


def state_rate(
    model: Model, x: np.ndarray, u: np.ndarray, foot: FootLoads
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dx/dt [N, 50], poses [N, 2, 2], loads [N, 2, 4]) as coordinator.dynamics.state_rate."""
    n = x.shape[0]
    q, qd = x[:, :N_Q], x[:, N_Q : 2 * N_Q]
    l, a = x[:, 18 : 18 + N_MUSCLES], x[:, 18 + N_MUSCLES :]
    ch = chain(model, q, qd)
    rates = ch.pose_rates.reshape(2 * n, 2)
    loads = checked_loads(foot, ch.poses.reshape(2 * n, 2), rates).reshape(n, 2, 4)
    force, v, adot = muscle_rates(model.muscles, q[:, 3:], l, a, u)
    tau = force @ model.muscles.moment_arms + passive_moments(model.passive, q[:, 3:], qd[:, 3:])
    rhs = generalized_forces(model, ch, tau, loads[:, :, 0], loads[:, :, 1])
    qdd = np.linalg.solve(ch.mass, rhs[:, :, None])[:, :, 0]
    return np.concatenate((qd, qdd, v, adot), axis=1), ch.poses, loads
