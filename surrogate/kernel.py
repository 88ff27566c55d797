"""Compiled kernels of lazy learning: the neighbour index (a k-d tree plus a scan of the points
added since it was built) and the whole predict of a batch (neighbours, line test, fit cache,
fresh fits, guards, prediction) in one call.

The algorithm is surrogate.lazy's (its docstring); this module is its arithmetic, one neighbour
set at a time in scalar loops. Per query numpy spent its time on the overhead of ~100 small
array operations; here a cached-fit query costs about a microsecond. Every fit of a set is the
same sequence of operations whatever batch it is in, so a cached fit is bit for bit a refit.
Compiled without fastmath or parallelism: results are deterministic and independent of threads.

Points are 2D. Distances are L1, |dx| + |dy| (one formula everywhere, so candidates from
the tree and from the scan compare exactly); neighbours are ordered by (distance, insertion
index). The tree prunes a node only when its box's distance exceeds the current k-th distance:
rounding is monotonic, so the box's distance never exceeds that of a point inside it, and a node
that could hold a tie is always visited. The answer is exactly that of a brute-force scan.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LEAF = 8  # points per k-d tree leaf
LINE_TOLERANCE = 1e-6  # surrogate.lazy.shared_line
SINGULAR = 1e-12  # det <= SINGULAR * prod(diag): a singular normal matrix
ROOM = 1e-12  # 1 - h_ii <= ROOM: a point that decides its own fit (PRESS undefined)
N_OUT = 4
N_GATED = 2  # outputs 0 and 1 (force, moment) decide FE; their inverses are kept for h_q
LINEAR, QUADRATIC = 0, 1

# float parameters of predict_batch, in this order
F_TOL0, F_TOL1, F_RIDGE, F_GUARD_DIST, F_GUARD_LEV = range(5)
# int parameters of predict_batch, in this order
I_MODEL, I_KMIN, I_KMAX, I_RMSE, I_LINES, I_CACHE, I_MAX_CACHE = range(7)


# ---------------------------------------------------------------- neighbour index


@njit(cache=True)
def _select(perm, pts, dim, lo, hi, kth):
    """Reorder perm[lo:hi] so that position kth holds the kth smallest pts[., dim] (Hoare)."""
    hi -= 1
    while hi > lo:
        mid = (lo + hi) // 2
        a, b, c = pts[perm[lo], dim], pts[perm[mid], dim], pts[perm[hi], dim]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while pts[perm[i], dim] < pivot:
                i += 1
            while pts[perm[j], dim] > pivot:
                j -= 1
            if i <= j:
                t = perm[i]
                perm[i] = perm[j]
                perm[j] = t
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            return


@njit(cache=True)
def build_tree(points, n):
    """k-d tree over points[:n, 2]: (tree-ordered points, their indices, node boxes
    [x lo, x hi, y lo, y hi], node info [start, end, first child or -1])."""
    perm = np.arange(n)
    cap = 2 * (n // ((LEAF + 1) // 2) + 1) + 1
    box = np.empty((cap, 4))
    info = np.empty((cap, 3), dtype=np.int64)
    count = 0
    if n > 0:
        info[0, 0], info[0, 1], info[0, 2] = 0, n, -1
        count = 1
    node = 0
    while node < count:
        start, end = info[node, 0], info[node, 1]
        x_lo, x_hi, y_lo, y_hi = np.inf, -np.inf, np.inf, -np.inf
        for t in range(start, end):
            x, y = points[perm[t], 0], points[perm[t], 1]
            x_lo, x_hi = min(x_lo, x), max(x_hi, x)
            y_lo, y_hi = min(y_lo, y), max(y_hi, y)
        box[node, 0], box[node, 1], box[node, 2], box[node, 3] = x_lo, x_hi, y_lo, y_hi
        if end - start > LEAF:
            dim = 0 if x_hi - x_lo >= y_hi - y_lo else 1
            mid = start + (end - start) // 2
            _select(perm, points, dim, start, end, mid)
            info[node, 2] = count
            info[count, 0], info[count, 1], info[count, 2] = start, mid, -1
            info[count + 1, 0], info[count + 1, 1], info[count + 1, 2] = mid, end, -1
            count += 2
        node += 1
    tpts = np.empty((n, 2))
    for t in range(n):
        tpts[t, 0] = points[perm[t], 0]
        tpts[t, 1] = points[perm[t], 1]
    return tpts, perm, box[:count].copy(), info[:count].copy()


@njit(cache=True, inline="always")
def _offer(dist, index, bd, bi, cnt, k):
    """Insert (dist, index) into the sorted best lists bd, bi of cnt <= k entries."""
    if cnt == k:
        last = bd[k - 1]
        if dist > last or (dist == last and index > bi[k - 1]):
            return cnt
        j = k - 1
    else:
        j = cnt
        cnt += 1
    while j > 0 and (bd[j - 1] > dist or (bd[j - 1] == dist and bi[j - 1] > index)):
        bd[j] = bd[j - 1]
        bi[j] = bi[j - 1]
        j -= 1
    bd[j] = dist
    bi[j] = index
    return cnt


@njit(cache=True, inline="always")
def _box(qx, qy, box, node):
    """L1 distance of (qx, qy) to the box of node: a lower bound of its points' distances."""
    gx = 0.0
    if qx < box[node, 0]:
        gx = box[node, 0] - qx
    elif qx > box[node, 1]:
        gx = qx - box[node, 1]
    gy = 0.0
    if qy < box[node, 2]:
        gy = box[node, 2] - qy
    elif qy > box[node, 3]:
        gy = qy - box[node, 3]
    return gx + gy


@njit(cache=True)
def knn(q, k, points, n, tpts, tid, box, info, bd, bi, stack, stack_lb):
    """The k nearest of points[:n] to q (tree over points[:len(tid)], scan of the rest) into
    bd, bi ordered by (distance, index); returns how many (min(k, n))."""
    qx, qy = q[0], q[1]
    cnt = 0
    if k == 0:
        return 0
    kth = np.inf  # the k-th distance once there are k
    n_tree = tid.shape[0]
    for i in range(n_tree, n):  # the scan first: it tightens the bound before the tree
        dist = abs(points[i, 0] - qx) + abs(points[i, 1] - qy)
        if dist <= kth:
            cnt = _offer(dist, i, bd, bi, cnt, k)
            if cnt == k:
                kth = bd[k - 1]
    if n_tree == 0:
        return cnt
    stack[0] = 0
    stack_lb[0] = _box(qx, qy, box, 0)
    top = 1
    while top:
        top -= 1
        if stack_lb[top] > kth:
            continue
        node = stack[top]
        child = info[node, 2]
        if child < 0:
            for t in range(info[node, 0], info[node, 1]):
                dist = abs(tpts[t, 0] - qx) + abs(tpts[t, 1] - qy)
                if dist <= kth:
                    cnt = _offer(dist, tid[t], bd, bi, cnt, k)
                    if cnt == k:
                        kth = bd[k - 1]
            continue
        la = _box(qx, qy, box, child)
        lb = _box(qx, qy, box, child + 1)
        near, far, l_near, l_far = child, child + 1, la, lb
        if lb < la:
            near, far, l_near, l_far = child + 1, child, lb, la
        if l_far <= kth:  # the farther below, visited after the nearer
            stack[top], stack_lb[top] = far, l_far
            top += 1
        if l_near <= kth:
            stack[top], stack_lb[top] = near, l_near
            top += 1
    return cnt


@njit(cache=True)
def knn_batch(queries, k, points, n, tpts, tid, box, info):
    """knn for every row of queries: indices int64[m, k'] and distances float64[m, k']."""
    k = min(k, n)
    m = queries.shape[0]
    idx = np.empty((m, k), dtype=np.int64)
    dist = np.empty((m, k))
    stack = np.empty(2 * info.shape[0] + 2, dtype=np.int64)
    stack_lb = np.empty(2 * info.shape[0] + 2)
    for r in range(m):
        knn(queries[r], k, points, n, tpts, tid, box, info, dist[r], idx[r], stack, stack_lb)
    return idx, dist


# ---------------------------------------------------------------- local fits


@njit(cache=True, inline="always")
def _regressors(dx, dy, model, z):
    z[0] = 1.0
    z[1] = dx
    z[2] = dy
    if model == QUADRATIC:
        z[3] = dx * dx
        z[4] = dx * dy
        z[5] = dy * dy


@njit(cache=True)
def _inverse3(a, inv):
    """inv = a^-1 of a symmetric 3x3 a by cofactors; returns whether a is (near) singular."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    c12 = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    # det relative to the diagonal product is scale-free: ~0 means collinear neighbours
    singular = not (det > SINGULAR * (a[0, 0] * a[1, 1] * a[2, 2]))
    s = 1.0 if singular else det
    inv[0, 0], inv[0, 1], inv[0, 2] = c00 / s, c01 / s, c02 / s
    inv[1, 0], inv[1, 1], inv[1, 2] = c01 / s, c11 / s, c12 / s
    inv[2, 0], inv[2, 1], inv[2, 2] = c02 / s, c12 / s, c22 / s
    return singular


@njit(cache=True)
def _inverse(a, inv):
    """inv = a^-1 of a symmetric p x p a (p = 3 by cofactors, else closed form or LU, and the
    identity where singular, as lazy's reference did); returns whether a is singular."""
    p = a.shape[0]
    if p == 3:
        return _inverse3(a, inv)
    diag = 1.0
    for i in range(p):
        diag *= a[i, i]
    if p == 2:
        det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
        if not (det > SINGULAR * diag):
            inv[0, 0], inv[0, 1], inv[1, 0], inv[1, 1] = 1.0, 0.0, 0.0, 1.0
            return True
        inv[0, 0], inv[0, 1] = a[1, 1] / det, -a[0, 1] / det
        inv[1, 0], inv[1, 1] = -a[1, 0] / det, a[0, 0] / det
        return False
    singular = not (np.linalg.det(a) > SINGULAR * diag)
    if singular:
        inv[:, :] = np.eye(p)
    else:
        inv[:, :] = np.linalg.inv(a)
    return singular


@njit(cache=True)
def _line_inverse(a, u, v, model, inv, t, b, b_inv):
    """inv = T'(T a T')^-1 T, the model along the line (u, v) (lazy._line_inverse); returns
    whether the reduced normal matrix is singular."""
    r, p = t.shape
    t[:, :] = 0.0
    t[0, 0] = 1.0
    t[1, 1], t[1, 2] = u, v
    if model == QUADRATIC:
        t[2, 3], t[2, 4], t[2, 5] = u * u, 2.0 * u * v, v * v
    for i in range(r):
        for j in range(r):
            s = 0.0
            for m in range(p):
                tm = t[i, m]
                if tm != 0.0:
                    for n in range(p):
                        s += tm * a[m, n] * t[j, n]
            b[i, j] = s
    singular = _inverse(b, b_inv)
    for m in range(p):
        for n in range(p):
            s = 0.0
            for i in range(r):
                for j in range(r):
                    s += t[i, m] * b_inv[i, j] * t[j, n]
            inv[m, n] = s
    return singular


@njit(cache=True)
def shared_line(x, k, q):
    """(u, v, on) of the points x[:k] and the query q (lazy.shared_line): the principal axis
    of the points, and whether they and q lie on it within LINE_TOLERANCE of their extent."""
    cx, cy = 0.0, 0.0
    for i in range(k):
        cx += x[i, 0]
        cy += x[i, 1]
    cx /= k
    cy /= k
    sxx, sxy, syy = 0.0, 0.0, 0.0
    for i in range(k):
        dx, dy = x[i, 0] - cx, x[i, 1] - cy
        sxx += dx * dx
        sxy += dx * dy
        syy += dy * dy
    phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    u, v = math.cos(phi), math.sin(phi)
    s_lo, s_hi, off = np.inf, -np.inf, 0.0
    for i in range(k):
        dx, dy = x[i, 0] - cx, x[i, 1] - cy
        s = dx * u + dy * v
        s_lo = min(s_lo, s)
        s_hi = max(s_hi, s)
        off = max(off, abs(-dx * v + dy * u))
    reach = LINE_TOLERANCE * (s_hi - s_lo)
    off_q = abs(-(q[0] - cx) * v + (q[1] - cy) * u)
    return u, v, (reach > 0.0) and (off <= reach) and (off_q <= reach)


@njit(cache=True)
def fit(x, y, m, rx, ry, model, k_min, ridge, u, v, on, coef, mse, kk, inverse, w):
    """Winning local models of the ordered neighbour set x[:m], y[:m] (about (rx, ry)), every k
    in [k_min, m] (lazy.fit_neighbourhoods): coef[p, 4] coefficients, mse[4] MSE_LOO, kk[4] the
    k, inverse[4, p, p] the inverse normal matrix of the winner; on: fit along the line (u, v)
    where the k nearest are collinear. w: scratch (_Work)."""
    z, a, b, inv, theta, a3, inv3, t, br, br_inv, cur = w
    p = z.shape[1]
    for i in range(m):
        _regressors(x[i, 0] - rx, x[i, 1] - ry, model, z[i])
    a[:, :] = 0.0
    b[:, :] = 0.0
    for r in range(p):
        a[r, r] = ridge
    for i in range(m):
        zi = z[i]
        for r in range(p):
            for c in range(p):
                a[r, c] += zi[r] * zi[c]
            for o in range(N_OUT):
                b[r, o] += zi[r] * y[i, o]
        k = i + 1
        if k < k_min:
            continue
        singular = _inverse(a, inv)
        if on:
            if model == LINEAR:
                collinear = singular
            else:
                for r in range(3):
                    for c in range(3):
                        a3[r, c] = a[r, c]
                collinear = _inverse3(a3, inv3)
            if collinear:
                singular = _line_inverse(a, u, v, model, inv, t, br, br_inv)
        for r in range(p):
            for o in range(N_OUT):
                s = 0.0
                for c in range(p):
                    s += inv[r, c] * b[c, o]
                theta[r, o] = s
        # PRESS: residual / (1 - h_ii) of every point in the fit of k
        for o in range(N_OUT):
            cur[o] = 0.0
        degenerate = singular
        for j in range(k):
            zj = z[j]
            h = 0.0
            for r in range(p):
                s = 0.0
                for c in range(p):
                    s += inv[r, c] * zj[c]
                h += zj[r] * s
            room = 1.0 - h
            if room <= ROOM:
                degenerate = True
                break
            wgt = 1.0 / room
            for o in range(N_OUT):
                f = 0.0
                for r in range(p):
                    f += zj[r] * theta[r, o]
                e = (y[j, o] - f) * wgt
                cur[o] += e * e
        for o in range(N_OUT):
            val = np.inf if degenerate else cur[o] / k
            best = mse[o]
            # the first minimum, as np.argmin: ties go to the smaller k, a NaN wins
            if k == k_min or (not np.isnan(best) and (np.isnan(val) or val < best)):
                mse[o] = val
                kk[o] = k
                for r in range(p):
                    coef[r, o] = theta[r, o]
                    for c in range(p):
                        inverse[o, r, c] = inv[r, c]


@njit(cache=True)
def work(p, k_max):
    """Scratch arrays of fit for p parameters and up to k_max neighbours."""
    r = 3 if p == 6 else 2
    return (
        np.empty((k_max, p)),
        np.empty((p, p)),
        np.empty((p, N_OUT)),
        np.empty((p, p)),
        np.empty((p, N_OUT)),
        np.empty((3, 3)),
        np.empty((3, 3)),
        np.empty((r, p)),
        np.empty((r, r)),
        np.empty((r, r)),
        np.empty(N_OUT),
    )


@njit(cache=True)
def fit_batch(x, y, ref, along, model, k_min, ridge):
    """fit for each of n sets x[n, m, 2], y[n, m, 4] about ref[n, 2], along a line where
    along[n, 2] != 0: (coef[n, p, 4], mse[n, 4], k[n, 4], inverse[n, 4, p, p])."""
    n, m = x.shape[0], x.shape[1]
    p = 3 if model == LINEAR else 6
    coef = np.empty((n, p, N_OUT))
    mse = np.empty((n, N_OUT))
    kk = np.zeros((n, N_OUT), dtype=np.int64)
    inverse = np.empty((n, N_OUT, p, p))
    w = work(p, m)
    for s in range(n):
        u, v = along[s, 0], along[s, 1]
        on = u != 0.0 or v != 0.0
        fit(x[s], y[s], m, ref[s, 0], ref[s, 1], model, k_min, ridge, u, v, on,
            coef[s], mse[s], kk[s], inverse[s], w)  # fmt: skip
    return coef, mse, kk, inverse


# ---------------------------------------------------------------- fit cache


@njit(cache=True, inline="always")
def _hash(m, on, bi):
    h = 1469598103934665603 ^ (2 * m + on)
    for i in range(m):
        h = (h * 1099511628211) ^ bi[i]
    return h ^ (h >> 29)


@njit(cache=True)
def _lookup(table, keys, state, m, on, bi, add):
    """Entry of the ordered set bi[:m] with its on-line flag; -1 if absent and not add, else a
    new entry (state[0] entries in use, state[1] += 1 per new one)."""
    mask = table.shape[0] - 1
    slot = _hash(m, on, bi) & mask
    while True:
        e = table[slot]
        if e < 0:
            break
        if keys[e, 0] == m and keys[e, 1] == on:
            same = True
            for i in range(m):
                if keys[e, 2 + i] != bi[i]:
                    same = False
                    break
            if same:
                return e
        slot = (slot + 1) & mask
    if not add:
        return -1
    e = state[0]
    state[0] += 1
    state[1] += 1
    table[slot] = e
    keys[e, 0] = m
    keys[e, 1] = on
    for i in range(m):
        keys[e, 2 + i] = bi[i]
    return e


@njit(cache=True)
def rehash(table, keys, count):
    """Fill an empty table (all -1) with entries 0..count-1."""
    mask = table.shape[0] - 1
    for e in range(count):
        m, on = keys[e, 0], keys[e, 1]
        slot = _hash(m, on, keys[e, 2:]) & mask
        while table[slot] >= 0:
            slot = (slot + 1) & mask
        table[slot] = e


# ---------------------------------------------------------------- predict


@njit(cache=True)
def predict_batch(
    poses, offset, scale, fpar, ipar,
    points, values, n,
    tpts, tid, box, info,
    table, keys, c_coef, c_mse, c_k, c_inv, c_ref, state,
    out_values, out_mse, out_k, out_need, out_nearest, stats,
):  # fmt: skip
    """LazyLearner.predict of poses[b, 2] on points[:n] (normalised) and values[:n], into the
    out_ arrays. Cache arrays: table (open addressing, -1 empty), keys[e] = [m, on, indices],
    the winning fits c_*[e] (c_inv: outputs 0 and 1 only) and state[0] entries in use; the
    caller makes room for b new entries. stats += [fits computed, fits reused]."""
    model, k_min, k_max = ipar[I_MODEL], ipar[I_KMIN], ipar[I_KMAX]
    rmse, lines, use_cache, max_cache = (
        ipar[I_RMSE],
        ipar[I_LINES],
        ipar[I_CACHE],
        ipar[I_MAX_CACHE],
    )
    tol0, tol1, ridge = fpar[F_TOL0], fpar[F_TOL1], fpar[F_RIDGE]
    guard_dist, guard_lev = fpar[F_GUARD_DIST], fpar[F_GUARD_LEV]
    nb = poses.shape[0]
    p = 3 if model == LINEAR else 6
    m = min(k_max, n)
    qs = np.empty((nb, 2))
    for r in range(nb):
        qs[r, 0] = (poses[r, 0] - offset[0]) * scale[0]
        qs[r, 1] = (poses[r, 1] - offset[1]) * scale[1]
    stack = np.empty(2 * info.shape[0] + 2, dtype=np.int64)
    stack_lb = np.empty(2 * info.shape[0] + 2)
    if n < k_min:
        bd1, bi1 = np.empty(1), np.empty(1, dtype=np.int64)
        for r in range(nb):
            out_nearest[r] = -1
            if n:
                knn(qs[r], 1, points, n, tpts, tid, box, info, bd1, bi1, stack, stack_lb)
                out_nearest[r] = bi1[0]
            for o in range(N_OUT):
                out_values[r, o] = np.nan
                out_mse[r, o] = np.inf
                out_k[r, o] = 0
            out_need[r] = True
        return
    bi = np.empty((nb, m), dtype=np.int64)
    bd = np.empty((nb, m))
    along = np.empty((nb, 3))  # u, v, on
    x = np.empty((m, 2))
    y = np.empty((m, N_OUT))
    for r in range(nb):
        knn(qs[r], m, points, n, tpts, tid, box, info, bd[r], bi[r], stack, stack_lb)
        along[r, 2] = 0.0
        if lines:
            for i in range(k_min):
                x[i, 0] = points[bi[r, i], 0]
                x[i, 1] = points[bi[r, i], 1]
            u, v, on = shared_line(x, k_min, qs[r])
            along[r, 0], along[r, 1], along[r, 2] = u, v, 1.0 if on else 0.0
    w = work(p, m)
    entry = np.empty(nb, dtype=np.int64)
    fresh = np.zeros(nb, dtype=np.bool_)  # row r is the first of its (new) entry: fit it
    if use_cache:
        state[1] = 0
        for r in range(nb):
            entry[r] = _lookup(table, keys, state, m, int(along[r, 2]), bi[r], False)
            if entry[r] < 0:
                entry[r] = _lookup(table, keys, state, m, int(along[r, 2]), bi[r], True)
                fresh[r] = True
        if state[0] > max_cache:  # full: start afresh, with this batch's sets only
            table[:] = -1
            state[0] = 0
            for r in range(nb):
                entry[r] = _lookup(table, keys, state, m, int(along[r, 2]), bi[r], False)
                fresh[r] = entry[r] < 0
                if fresh[r]:
                    entry[r] = _lookup(table, keys, state, m, int(along[r, 2]), bi[r], True)
    coef = np.empty((p, N_OUT))
    mse = np.empty(N_OUT)
    kk = np.empty(N_OUT, dtype=np.int64)
    inverse = np.empty((N_OUT, p, p))
    dq = np.empty(p)
    computed = 0
    for r in range(nb):
        q0, q1 = qs[r, 0], qs[r, 1]
        if use_cache and not fresh[r]:
            e = entry[r]
            rx, ry = c_ref[e, 0], c_ref[e, 1]
            coef[:, :] = c_coef[e]
            mse[:] = c_mse[e]
            kk[:] = c_k[e]
            inverse[:N_GATED] = c_inv[e]
        else:
            for i in range(m):
                x[i, 0] = points[bi[r, i], 0]
                x[i, 1] = points[bi[r, i], 1]
                for o in range(N_OUT):
                    y[i, o] = values[bi[r, i], o]
            # centred on the nearest, a function of the set (cacheable); ridge: on q
            rx, ry = (q0, q1) if ridge != 0.0 else (x[0, 0], x[0, 1])
            on = along[r, 2] != 0.0
            fit(x, y, m, rx, ry, model, k_min, ridge, along[r, 0], along[r, 1], on,
                coef, mse, kk, inverse, w)  # fmt: skip
            computed += 1
            if use_cache:
                e = entry[r]
                c_coef[e, :, :] = coef
                c_mse[e, :] = mse
                c_k[e, :] = kk
                c_inv[e, :, :, :] = inverse[:N_GATED]
                c_ref[e, 0], c_ref[e, 1] = rx, ry
        cf, cm, ck, ci = coef, mse, kk, inverse
        _regressors(q0 - rx, q1 - ry, model, dq)
        for o in range(N_OUT):
            s = 0.0
            for c in range(p):
                s += dq[c] * cf[c, o]
            out_values[r, o] = s
            out_mse[r, o] = cm[o]
            out_k[r, o] = ck[o]
        s0 = math.sqrt(cm[0]) if rmse else cm[0]
        s1 = math.sqrt(cm[1]) if rmse else cm[1]
        need = s0 > tol0 or s1 > tol1 or bd[r, 0] > guard_dist
        if not need and guard_lev < np.inf:
            for o in range(N_GATED):
                h = 0.0
                for a_ in range(p):
                    s = 0.0
                    for c in range(p):
                        s += ci[o, a_, c] * dq[c]
                    h += dq[a_] * s
                if h > guard_lev:
                    need = True
        out_need[r] = need
        out_nearest[r] = bi[r, 0]
    stats[0] += computed
    stats[1] += nb - computed
