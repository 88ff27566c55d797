"""Compiled kernels of the right-hand side: chain kinematics, muscles, M(q) q'' = Q.

The formulation of coordinator/dynamics.py (docstring there) and coordinator/muscles.py, written
as loops over the batch rows. NumPy spent the RHS on the overhead of ~100 small array operations
per call; here each row is a few thousand flops of straight-line code (benchmarks/dynamics.py
times both). Two kernels, because the foot (the surrogate, a Python call) needs the poses from
the first before the second can run:

- `kinematics`: per row the Jacobians J [9 points, 2, 9] of the 7 CoMs and the 2 ankles, the
  accelerations g - dJ/dt q' of those points, and the foot poses and their rates;
- `state_rates`: muscles, joint moments, M and Q from J, q'' by Cholesky, dx/dt [50].

Deterministic by construction: no fastmath (no reassociation), no parallel loops, no BLAS or
LAPACK (own Cholesky). Tables come from coordinator.dynamics (`_tables`): the chain's vectors and
index lists, the muscle parameters packed into arrays.

Left/right symmetry is exact: every per-leg quantity is computed by the same sequence of
operations for both legs (sums run over all coordinates in order, the other leg contributing
exact zeros), and the Cholesky factorisation eliminates the legs before the trunk (`perm`):
the two legs do not couple in M, so that order creates no fill between them and both legs' rows
are factored and substituted with the same arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

N_POINTS = 9  # 7 CoMs then the R and L ankle (Kinematics.paths rows)
N_BODIES = 7
N_Q = 9

# rows of the packed muscle table `mus` [MUS_ROWS, 16]
FMAX, LCEOPT, INV_WIDTH, SEE_SLACK, PEE_SLACK, L0, K_SEE, K_LIN = range(8)
MUS_ROWS = 8
# entries of the muscle constants `mus_c` (reciprocals and constant factors precomputed: the
# same formulas, fewer divisions and exponentials per muscle)
K_PEE, VMAX, VMAX_K, EXP_VMAX_K, HILL_A, INV_HILL_A, GMAX, DAMPING, ECC_C = range(9)
INV_T_ACT, INV_T_DEACT = 9, 10
MUS_C = 11
# entries of the passive joint constants `pas_c` (rom [2, 6] holds min, max)
K1, K2, B = range(3)


@njit(cache=True, error_model="numpy")
def _chain_row(q, qd, vec, vbody, amap, links, jac, gravity, cs, w, om2, J, acc, pos):
    """One state's Jacobians J [9, 2, 9], point accelerations g - dJ/dt q' [9, 2] and
    positions [9, 2]; cs, w, om2 are scratch."""
    n_b, n_q = amap.shape
    for b in range(n_b):
        phi = 0.0
        om = 0.0
        for i in range(n_q):
            phi += amap[b, i] * q[i]
            om += amap[b, i] * qd[i]
        cs[b, 0] = math.cos(phi)
        cs[b, 1] = math.sin(phi)
        om2[b] = om * om
    for k in range(vec.shape[0]):
        c, s = cs[vbody[k], 0], cs[vbody[k], 1]
        w[k, 0] = c * vec[k, 0] - s * vec[k, 1]
        w[k, 1] = s * vec[k, 0] + c * vec[k, 1]
    for p in range(J.shape[0]):  # J is zero outside its pattern (np.zeros in `kinematics`)
        J[p, 0, 0] = 1.0
        J[p, 1, 1] = 1.0
        pos[p, 0] = q[0]
        pos[p, 1] = q[1]
        acc[p, 0] = 0.0
        acc[p, 1] = 0.0
    for e in range(links.shape[0]):
        p, k = links[e, 0], links[e, 1]
        pos[p, 0] += w[k, 0]
        pos[p, 1] += w[k, 1]
        acc[p, 0] += om2[vbody[k]] * w[k, 0]  # centripetal: -dJ/dt q' = sum omega^2 R r
        acc[p, 1] += om2[vbody[k]] * w[k, 1]
    for p in range(J.shape[0]):
        acc[p, 1] -= gravity
    for e in range(jac.shape[0]):
        p, k, i = jac[e, 0], jac[e, 1], jac[e, 2]
        coef = amap[vbody[k], i]
        J[p, 0, i] -= coef * w[k, 1]  # z x w = (-w_y, w_x)
        J[p, 1, i] += coef * w[k, 0]


@njit(cache=True, error_model="numpy")
def kinematics(q, qd, vec, vbody, amap, links, jac, foot_bodies, gravity):
    """(J [N, 9, 2, 9], acc [N, 9, 2], poses [N, 2, 2], pose rates [N, 2, 2]) for q, q' [N, 9].

    Poses are (ankle y, foot angle) per foot (R, L); rates their time derivatives."""
    n = q.shape[0]
    n_b, n_q = amap.shape
    J = np.zeros((n, N_POINTS, 2, n_q))
    acc = np.empty((n, N_POINTS, 2))
    poses = np.empty((n, 2, 2))
    rates = np.empty((n, 2, 2))
    cs = np.empty((n_b, 2))
    w = np.empty((vec.shape[0], 2))
    om2 = np.empty(n_b)
    pos = np.empty((N_POINTS, 2))
    for r in range(n):
        _chain_row(
            q[r], qd[r], vec, vbody, amap, links, jac, gravity, cs, w, om2, J[r], acc[r], pos
        )
        for f in range(2):
            ankle = N_BODIES + f
            poses[r, f, 0] = pos[ankle, 1]
            y_rate = 0.0
            angle = 0.0
            angle_rate = 0.0
            for i in range(n_q):
                y_rate += J[r, ankle, 1, i] * qd[r, i]
                angle += amap[foot_bodies[f], i] * q[r, i]
                angle_rate += amap[foot_bodies[f], i] * qd[r, i]
            poses[r, f, 1] = angle
            rates[r, f, 0] = y_rate
            rates[r, f, 1] = angle_rate
    return J, acc, poses, rates


@njit(cache=True, error_model="numpy")
def _mass_row(J, masses, rot_inertia, cols, n_cols, M):
    """M = sum_b I_b C_b^T C_b (the constant rot_inertia) + sum_b m_b J_b^T J_b, both triangles;
    body b's Jacobian is nonzero only in its columns cols[b, :n_cols[b]] (ascending)."""
    n_q = M.shape[0]
    for i in range(n_q):
        for j in range(n_q):
            M[i, j] = rot_inertia[i, j]
    for b in range(N_BODIES):
        m = masses[b]
        for a in range(n_cols[b]):
            i = cols[b, a]
            jx, jy = J[b, 0, i], J[b, 1, i]
            for c in range(a, n_cols[b]):
                j = cols[b, c]
                M[i, j] += m * (jx * J[b, 0, j] + jy * J[b, 1, j])
    for i in range(n_q):
        for j in range(i + 1, n_q):
            M[j, i] = M[i, j]


@njit(cache=True, error_model="numpy")
def _forces_row(J, acc, tau, force, moment, masses, amap, foot_bodies, cols, n_cols, Q):
    """Q = sum_b J_b^T m_b (g - dJ_b/dt q') + ankle y-Jacobians^T force + C_foot^T moment, plus
    the joint moments tau [6] on their own coordinates."""
    for i in range(Q.shape[0]):
        Q[i] = 0.0
    for b in range(N_BODIES):
        ax, ay = masses[b] * acc[b, 0], masses[b] * acc[b, 1]
        for a in range(n_cols[b]):
            i = cols[b, a]
            Q[i] += J[b, 0, i] * ax + J[b, 1, i] * ay
    for f in range(2):
        p, fb = N_BODIES + f, foot_bodies[f]
        for a in range(n_cols[p]):
            i = cols[p, a]
            Q[i] += J[p, 1, i] * force[f]
        for a in range(n_cols[fb]):
            i = cols[fb, a]
            Q[i] += amap[fb, i] * moment[f]
    for j in range(tau.shape[0]):
        Q[3 + j] += tau[j]


@njit(cache=True, error_model="numpy")
def _cholesky_solve(M, Q, perm, A, inv, out):
    """out = M^-1 Q for symmetric positive definite M, factored A = L L^T in the order `perm`
    (A = M[perm][:, perm], lower triangle; inv = 1 / diag(L))."""
    n = M.shape[0]
    for a in range(n):
        for b in range(a + 1):
            A[a, b] = M[perm[a], perm[b]]
    for a in range(n):
        for b in range(a):
            s = A[a, b]
            for c in range(b):
                s -= A[a, c] * A[b, c]
            A[a, b] = s * inv[b]
        s = A[a, a]
        for c in range(a):
            s -= A[a, c] * A[a, c]
        d = math.sqrt(s)
        A[a, a] = d
        inv[a] = 1.0 / d
    for a in range(n):  # forward: L y = P Q, into out (by position)
        s = Q[perm[a]]
        for c in range(a):
            s -= A[a, c] * out[c]
        out[a] = s * inv[a]
    for a in range(n - 1, -1, -1):  # back: L^T z = y
        s = out[a]
        for c in range(a + 1, n):
            s -= A[c, a] * out[c]
        out[a] = s * inv[a]
    for a in range(n):  # z by position -> by coordinate
        A[a, 0] = out[a]
    for a in range(n):
        out[perm[a]] = A[a, 0]


@njit(cache=True, error_model="numpy")
def mass_matrices(J, masses, rot_inertia, cols, n_cols):
    """M [N, 9, 9] from J [N, 9, 2, 9]."""
    n, n_q = J.shape[0], J.shape[3]
    M = np.empty((n, n_q, n_q))
    for r in range(n):
        _mass_row(J[r], masses, rot_inertia, cols, n_cols, M[r])
    return M


@njit(cache=True, error_model="numpy")
def generalized_forces(J, acc, tau, force, moment, masses, amap, foot_bodies, cols, n_cols):
    """Q [N, 9] from J, acc, joint moments tau [N, 6], foot force and moment [N, 2]."""
    n, n_q = J.shape[0], J.shape[3]
    Q = np.empty((n, n_q))
    for r in range(n):
        _forces_row(
            J[r], acc[r], tau[r], force[r], moment[r], masses, amap, foot_bodies, cols, n_cols, Q[r]
        )
    return Q


@njit(cache=True, error_model="numpy")
def accelerations(
    J, acc, tau, force, moment, masses, rot_inertia, amap, foot_bodies, cols, n_cols, perm
):
    """q'' [N, 9] = M^-1 Q."""
    n, n_q = J.shape[0], J.shape[3]
    out = np.empty((n, n_q))
    M = np.empty((n_q, n_q))
    A = np.empty((n_q, n_q))
    Q = np.empty(n_q)
    inv = np.empty(n_q)
    for r in range(n):
        _mass_row(J[r], masses, rot_inertia, cols, n_cols, M)
        _forces_row(
            J[r], acc[r], tau[r], force[r], moment[r], masses, amap, foot_bodies, cols, n_cols, Q
        )
        _cholesky_solve(M, Q, perm, A, inv, out[r])
    return out


@njit(cache=True, error_model="numpy")
def _muscle_row(theta, l, a, u, mus, mus_c, arms, force, v, adot):
    """Tendon force [N], dl/dt [Lceopt/s], da/dt [1/s] of every muscle (coordinator.muscles:
    mtu_length, see_force, pee_force, ce_velocity, activation_rate)."""
    k_pee, vmax0, vk, exp_vk = mus_c[K_PEE], mus_c[VMAX], mus_c[VMAX_K], mus_c[EXP_VMAX_K]
    inv_a, gmax, beta, ecc_c = mus_c[INV_HILL_A], mus_c[GMAX], mus_c[DAMPING], mus_c[ECC_C]
    con_p = -beta * inv_a
    inv_t_act, inv_t_deact = mus_c[INV_T_ACT], mus_c[INV_T_DEACT]
    for m in range(l.shape[0]):
        mtu = 0.0
        for j in range(theta.shape[0]):
            mtu += theta[j] * arms[m, j]
        mtu = mus[L0, m] - mtu
        lm, am = l[m], a[m]
        e = mtu - lm * mus[LCEOPT, m] - mus[SEE_SLACK, m]
        f_see = e * (mus[K_LIN, m] + mus[K_SEE, m] * max(e, 0.0))
        d = lm - mus[PEE_SLACK, m]
        f_pee = d * (mus[K_LIN, m] * mus[LCEOPT, m] + k_pee * max(d, 0.0))
        f_ce = f_see - f_pee
        z = (lm - 1.0) * mus[INV_WIDTH, m]
        afl = am * math.exp(-(z * z))
        vmax = vmax0 * (1.0 - math.exp(-vk * am) + am * exp_vk)
        c = vmax * ecc_c
        # the force-velocity branch multiplied out: p v^2 + r v + s = 0 (ce_velocity)
        if f_ce < afl:
            p = con_p
            r = afl + beta * vmax + f_ce * inv_a
            s = vmax * (afl - f_ce)
        else:
            p = beta
            r = gmax * afl + beta * c - f_ce
            s = c * (afl - f_ce)
        qq = -0.5 * (r + math.copysign(np.sqrt(r * r - 4.0 * p * s), r))
        v[m] = s / qq if r > 0.0 else qq / p
        force[m] = mus[FMAX, m] * f_see
        um = u[m]
        adot[m] = (um - am) * (um * inv_t_act + (1.0 - um) * inv_t_deact)


@njit(cache=True, error_model="numpy")
def state_rates(
    x, u, loads, J, acc, masses, rot_inertia, amap, foot_bodies, cols, n_cols, perm, mus, mus_c,
    arms, pas_c, rom,
):  # fmt: skip
    """dx/dt [N, 50] from x [N, 50], u [N, 16], foot loads [N, 2, 4] and kinematics' J, acc."""
    n, n_q = x.shape[0], J.shape[3]
    n_m, n_j = arms.shape
    dx = np.empty(x.shape)
    force = np.empty(n_m)
    tau = np.empty(n_j)
    foot_f = np.empty(2)
    foot_m = np.empty(2)
    M = np.empty((n_q, n_q))
    A = np.empty((n_q, n_q))
    Q = np.empty(n_q)
    inv = np.empty(n_q)
    k1, k2, b = pas_c[K1], pas_c[K2], pas_c[B]
    o_l, o_a = 2 * n_q, 2 * n_q + n_m
    for r in range(n):
        xr = x[r]
        q, qd = xr[:n_q], xr[n_q : 2 * n_q]
        theta, omega = q[3 : 3 + n_j], qd[3 : 3 + n_j]
        _muscle_row(
            theta, xr[o_l:o_a], xr[o_a:], u[r], mus, mus_c, arms, force,
            dx[r, o_l:o_a], dx[r, o_a:],
        )  # fmt: skip
        for j in range(n_j):
            s = 0.0
            for m in range(n_m):
                s += force[m] * arms[m, j]
            over = max(theta[j] - rom[1, j], 0.0)
            under = max(rom[0, j] - theta[j], 0.0)
            tau[j] = s + (k2 * (under * under - over * over) - k1 * theta[j] - b * omega[j])
        for f in range(2):
            foot_f[f] = loads[r, f, 0]
            foot_m[f] = loads[r, f, 1]
        _mass_row(J[r], masses, rot_inertia, cols, n_cols, M)
        _forces_row(J[r], acc[r], tau, foot_f, foot_m, masses, amap, foot_bodies, cols, n_cols, Q)
        for i in range(n_q):
            dx[r, i] = qd[i]
        _cholesky_solve(M, Q, perm, A, inv, dx[r, n_q : 2 * n_q])
    return dx
