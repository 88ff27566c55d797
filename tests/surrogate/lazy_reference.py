"""The numpy implementation of lazy learning and its neighbour index, kept as an independent
reference for the compiled kernel (surrogate/kernel.py): the same algorithm written with
vectorised numpy (einsum, batched matmul, LAPACK for the 6x6 and line inverses) and scipy's k-d
tree. Not part of the package; tests/surrogate/test_recorded.py and benchmarks/surrogate_query.py
compare the two.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from services.contract import N_OUTPUTS
from surrogate.lazy import GATED, FitStats, LazySettings, Prediction

# Tree candidates beyond k, so a tie at the k-th distance rarely forces the brute-force fallback.
_EXTRA = 4


class NeighbourIndex:
    """k nearest neighbours (L1) of query points among points appended over time."""

    def __init__(self, dim: int = 2, rebuild_every: int = 64) -> None:
        if rebuild_every < 1:
            raise ValueError(f"rebuild_every must be >= 1, got {rebuild_every}")
        self.dim = dim
        self.rebuild_every = rebuild_every
        self._points = np.empty((1024, dim))
        self._n = 0
        self._tree: cKDTree | None = None
        self._n_tree = 0
        self.rebuilds = 0

    def __len__(self) -> int:
        return self._n

    @property
    def points(self) -> np.ndarray:
        """The stored points, float64[n, dim], in insertion order (a read-only view)."""
        view = self._points[: self._n]
        view.flags.writeable = False
        return view

    def add(self, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=float).reshape(-1, self.dim)
        need = self._n + len(points)
        if need > len(self._points):
            grown = np.empty((max(need, 2 * len(self._points)), self.dim))
            grown[: self._n] = self._points[: self._n]
            self._points = grown
        self._points[self._n : need] = points
        self._n = need
        if self._n - self._n_tree >= self.rebuild_every:
            self._rebuild()

    def _rebuild(self) -> None:
        # Unbalanced, non-compact build: half the build time, same query cost (surrogate.md §3).
        self._tree = cKDTree(self._points[: self._n], balanced_tree=False, compact_nodes=False)
        self._n_tree = self._n
        self.rebuilds += 1

    @staticmethod
    def _l1(queries: np.ndarray, points: np.ndarray) -> np.ndarray:
        """L1 distances [n, c] of queries [n, d] to points [n or 1, c, d], summed over d in
        order: one formula for every distance, so tree and buffer candidates compare exactly."""
        dist = np.abs(points[..., 0] - queries[:, None, 0])
        for j in range(1, queries.shape[1]):
            dist += np.abs(points[..., j] - queries[:, None, j])
        return dist

    def query(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices int64[n, k'] and distances float64[n, k'] of the k' = min(k, len) nearest."""
        queries = np.asarray(queries, dtype=float).reshape(-1, self.dim)
        k = min(k, self._n)
        n = len(queries)
        if k == 0:
            return np.empty((n, 0), dtype=np.int64), np.empty((n, 0))
        kt = min(k + _EXTRA, self._n_tree) if self._tree is not None else 0
        # candidates: the tree's kt nearest, then every point added since the tree was built
        candidates = np.empty((n, kt + self._n - self._n_tree), dtype=np.int64)
        if kt:
            _, tree_idx = self._tree.query(queries, k=kt, p=1)
            candidates[:, :kt] = np.asarray(tree_idx).reshape(n, kt)
        candidates[:, kt:] = np.arange(self._n_tree, self._n)
        dist = self._l1(queries, self._points[candidates])
        rows = np.arange(n)[:, None]
        order = np.lexsort((candidates, dist), axis=1)[:, :k]
        idx, best = candidates[rows, order], dist[rows, order]
        if kt and kt < self._n_tree:
            # Points the tree did not return are at least as far as its farthest candidate; a
            # k-th distance that reaches that boundary may hide an earlier-inserted tie.
            boundary = dist[:, :kt].max(axis=1)
            unsure = np.flatnonzero(best[:, -1] >= boundary * (1.0 - 1e-12))
            if len(unsure):
                idx[unsure], best[unsure] = self._brute(queries[unsure], k)
        return idx, best

    def _brute(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        dist = self._l1(queries, self._points[None, : self._n])
        everything = np.broadcast_to(np.arange(self._n), dist.shape)
        order = np.lexsort((everything, dist), axis=1)[:, :k]
        return order, dist[np.arange(len(queries))[:, None], order]  # column j is point j


_MAX_CACHE = 200_000
LINE_TOLERANCE = 1e-6  # a query is on its neighbours' line within this x their extent along it


def _regressors(dx: np.ndarray, model: str) -> np.ndarray:
    """z = [1, dx, dy] (+ dx^2, dx dy, dy^2 for quadratic) for offsets dx[..., 2]."""
    ones = np.ones(dx.shape[:-1] + (1,))
    if model == "linear":
        return np.concatenate([ones, dx], axis=-1)
    a, b = dx[..., :1], dx[..., 1:]
    return np.concatenate([ones, dx, a * a, a * b, b * b], axis=-1)


def _inverse(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of symmetric matrices a[..., p, p] and a mask of the (near) singular ones."""
    p = a.shape[-1]
    diag = np.prod(np.diagonal(a, axis1=-2, axis2=-1), axis=-1)
    if p == 3:
        c00 = a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1]
        c01 = a[..., 1, 2] * a[..., 2, 0] - a[..., 1, 0] * a[..., 2, 2]
        c02 = a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]
        c11 = a[..., 0, 0] * a[..., 2, 2] - a[..., 0, 2] * a[..., 2, 0]
        c12 = a[..., 0, 1] * a[..., 2, 0] - a[..., 0, 0] * a[..., 2, 1]
        c22 = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
        det = a[..., 0, 0] * c00 + a[..., 0, 1] * c01 + a[..., 0, 2] * c02
        # det relative to the diagonal product is scale-free: ~0 means collinear neighbours.
        singular = ~(det > 1e-12 * diag)
        safe = np.where(singular, 1.0, det)
        inv = (
            np.stack(
                [
                    np.stack([c00, c01, c02], -1),
                    np.stack([c01, c11, c12], -1),
                    np.stack([c02, c12, c22], -1),
                ],
                -2,
            )
            / safe[..., None, None]
        )
        return inv, singular
    det = np.linalg.det(a)
    singular = ~(det > 1e-12 * diag)
    eye = np.broadcast_to(np.eye(p), a.shape)
    return np.linalg.inv(np.where(singular[..., None, None], eye, a)), singular


class Fit(NamedTuple):
    """Winning local models of n neighbour sets, per output."""

    coef: np.ndarray  # float64[n, p, 4]: coefficients about the centre (coef[:, 0]: value there)
    mse: np.ndarray  # float64[n, 4]: MSE_LOO
    k: np.ndarray  # int64[n, 4]
    # float64[n, 4, p, p]: (Z'Z + ridge I)^-1 of the winning k; for a fit along a line
    # T'(R'R)^-1 T (R = Z T', see _line_inverse), so z' inverse z = r'(R'R)^-1 r on the line
    inverse: np.ndarray


def shared_line(x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Unit direction float64[n, 2] of the line on which the points x[n, k, 2] and the query
    q[n, 2] all lie, 0 where they do not (or the points coincide).

    "On" means within LINE_TOLERANCE times the points' extent along the line. That is the
    resolution of `_inverse`'s singular test (det <= 1e-12 * diag flags perpendicular spreads
    up to ~1e-6 of the spread along), so the query is as much on the line as the flagged points
    are, and the cross slope it leaves unknown moves a prediction by at most 1e-6 * extent
    times that slope. The clamp's points lie on their line to round-off, ~1e-16.
    """
    centre = x.mean(axis=1)
    d = x - centre[:, None]
    cov = np.einsum("nki,nkj->nij", d, d)
    phi = 0.5 * np.arctan2(2.0 * cov[:, 0, 1], cov[:, 0, 0] - cov[:, 1, 1])  # principal axis
    along = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    normal = np.stack([-along[:, 1], along[:, 0]], axis=-1)
    s = np.einsum("nki,ni->nk", d, along)
    reach = LINE_TOLERANCE * (s.max(axis=1) - s.min(axis=1))
    off = np.abs(np.einsum("nki,ni->nk", d, normal)).max(axis=1)
    off_q = np.abs(np.einsum("ni,ni->n", q - centre, normal))
    on = (reach > 0) & (off <= reach) & (off_q <= reach)
    return np.where(on[:, None], along, 0.0)


def _reduction(along: np.ndarray, model: str) -> np.ndarray:
    """T[n, r, p] with T z = [1, s] (+ s^2 for quadratic), s = along . dx the offset along."""
    u, v = along[:, 0], along[:, 1]
    one, zero = np.ones_like(u), np.zeros_like(u)
    if model == "linear":
        rows = [[one, zero, zero], [zero, u, v]]
    else:
        rows = [
            [one, zero, zero, zero, zero, zero],
            [zero, u, v, zero, zero, zero],
            [zero, zero, zero, u * u, 2.0 * u * v, v * v],
        ]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def _line_inverse(
    a: np.ndarray, inv: np.ndarray, singular: np.ndarray, along: np.ndarray, model: str
) -> tuple[np.ndarray, np.ndarray]:
    """inv and singular of a[n, K, p, p] with the fits of collinear neighbours on the query's
    line (along[n, 2] != 0) replaced by the model along that line.

    R'R = T (Z'Z) T' is the normal matrix of the regressors along the line, r = T z. Storing
    T'(R'R)^-1 T in place of (Z'Z)^-1 makes theta, fitted values, leverages and PRESS downstream
    those of the reduced model, unchanged code; for a line through the centre it is the
    pseudo-inverse (Z'Z)^+ of the linear model.
    """
    # Collinear = the plane's 3x3 block singular; for quadratic a singular 6x6 alone may also
    # be points on a conic (two parallel lines), where a model along one line is wrong.
    collinear = singular if model == "linear" else _inverse(a[..., :3, :3])[1]
    line = collinear & along.any(axis=-1)[:, None]  # [n, K]
    if not line.any():
        return inv, singular
    t = _reduction(along, model)[:, None]  # [n, 1, r, p]
    t = np.broadcast_to(t, a.shape[:2] + t.shape[2:])[line]  # [L, r, p]
    tt = t.transpose(0, 2, 1)
    b_inv, b_singular = _inverse(t @ a[line] @ tt)
    inv, singular = inv.copy(), singular.copy()
    inv[line] = tt @ b_inv @ t
    singular[line] = b_singular
    return inv, singular


def fit_neighbourhoods(
    x: np.ndarray,
    y: np.ndarray,
    ref: np.ndarray,
    settings: LazySettings,
    along: np.ndarray | None = None,
) -> Fit:
    """Local fits of n ordered neighbour sets, every k in [k_min, m] at once.

    x float64[n, m, 2] neighbour inputs (normalised), y float64[n, m, 4] their outputs,
    ref float64[n, 2] the centre of the regressors. Returns per set and output the coefficients
    of the winning model (about ref), its MSE_LOO, its k and its inverse normal matrix.
    along float64[n, 2] (`shared_line`): where nonzero, the query lies on the line of its
    collinear neighbours, and their fits are made along that line instead of being invalid
    (MSE inf); the coefficients then hold only on the line. Requires m >= k_min.
    """
    n, m, _ = x.shape
    z = _regressors(x - ref[:, None, :], settings.model)  # [n, m, p]
    p = z.shape[-1]
    o = y.shape[-1]
    ks = np.arange(settings.k_min, m + 1)
    n_k = len(ks)
    zz = z[:, :, :, None] * z[:, :, None, :]  # [n, m, p, p]
    a = np.cumsum(zz, axis=1)[:, ks - 1]  # [n, K, p, p]: normal matrix of the k nearest
    b = np.cumsum(z[:, :, :, None] * y[:, :, None, :], axis=1)[:, ks - 1]  # [n, K, p, o]
    if settings.ridge:
        a = a + settings.ridge * np.eye(p)
    inv, singular = _inverse(a)
    if along is not None:
        inv, singular = _line_inverse(a, inv, singular, along, settings.model)
    theta = inv @ b  # [n, K, p, o]
    # Leverages and fitted values of every neighbour under every k, as two batched matmuls.
    leverage = zz.reshape(n, m, p * p) @ inv.reshape(n, n_k, p * p).transpose(0, 2, 1)  # [n,m,K]
    fitted = z @ theta.transpose(0, 2, 1, 3).reshape(n, p, n_k * o)  # [n, m, K*o]
    residual = (np.tile(y, (1, 1, n_k)) - fitted).reshape(n, m, n_k, o)
    inside = np.arange(m)[:, None] < ks[None, :]  # [m, K]: neighbour i is in the fit of k
    room = np.where(inside, 1.0 - leverage, 1.0)
    degenerate = singular | (room <= 1e-12).any(axis=1)  # [n, K]
    # PRESS: residual / (1 - h_ii) inside the fit of k, 0 outside (and where degenerate)
    weight = np.divide(1.0, room, out=np.zeros_like(room), where=inside & (room > 1e-12))
    mse = np.einsum("nmko,nmk->nko", residual**2, weight**2) / ks[:, None]  # [n, K, o]
    mse[degenerate] = np.inf
    best = np.argmin(mse, axis=1)  # first minimum: ties go to the smaller k
    rows = np.arange(n)[:, None]
    outs = np.arange(y.shape[-1])[None, :]
    # contiguous, as the cache's copies are: einsum's summation order follows the layout
    coef = np.ascontiguousarray(theta[rows, best, :, outs].transpose(0, 2, 1))  # [n, p, 4]
    return Fit(coef, mse[rows, best, outs], ks[best], inv[rows, best])


class LazyLearner:
    """A growing database of (pose, outputs) points answering lazy-learning predictions.

    bounds = ((y_lo, y_hi), (theta_lo, theta_hi)) fixes the normalisation of both inputs (m, rad);
    fixed bounds keep every neighbour set stable as the database grows. `reuse_fits=False` refits
    every query (same answers bit for bit; for measuring the cache).
    """

    def __init__(
        self,
        settings: LazySettings,
        bounds: tuple[tuple[float, float], tuple[float, float]],
        rebuild_every: int = 64,
        reuse_fits: bool = True,
    ) -> None:
        lo, hi = np.asarray(bounds, dtype=float).T
        if lo.shape != (2,) or not np.all(hi > lo):
            raise ValueError(f"bounds must be ((lo, hi), (lo, hi)) with hi > lo, got {bounds}")
        self.settings = settings
        self.reuse_fits = reuse_fits  # off only to measure what the cache saves
        self.bounds = ((float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])))
        self._offset = lo
        self._scale = np.asarray(settings.weights, dtype=float) / (hi - lo)
        self._index = NeighbourIndex(2, rebuild_every)
        self._values = np.empty((1024, N_OUTPUTS))
        self._poses = np.empty((1024, 2))
        # Fit cache: ordered neighbour set (bytes of its indices) -> slot in the arrays below.
        self._cache: dict[bytes, int] = {}
        p = settings.n_parameters
        self._c_fit = Fit(
            np.empty((0, p, N_OUTPUTS)),
            np.empty((0, N_OUTPUTS)),
            np.empty((0, N_OUTPUTS), dtype=np.int64),
            np.empty((0, N_OUTPUTS, p, p)),
        )
        self._c_ref = np.empty((0, 2))
        self.stats = FitStats()

    def __len__(self) -> int:
        return len(self._index)

    @property
    def poses(self) -> np.ndarray:
        return self._poses[: len(self)].copy()

    @property
    def values(self) -> np.ndarray:
        return self._values[: len(self)].copy()

    def nearest(self, poses: np.ndarray) -> np.ndarray:
        """Index of the nearest stored point per pose, int64[n] (-1 while empty)."""
        q = self.normalise(np.asarray(poses, dtype=float).reshape(-1, 2))
        if not len(self):
            return np.full(len(q), -1, dtype=np.int64)
        return self._index.query(q, 1)[0][:, 0]

    def poses_at(self, indices: np.ndarray) -> np.ndarray:
        return self._poses[np.asarray(indices)]

    def values_at(self, indices: np.ndarray) -> np.ndarray:
        return self._values[np.asarray(indices)]

    def normalise(self, poses: np.ndarray) -> np.ndarray:
        return (np.asarray(poses, dtype=float) - self._offset) * self._scale

    def add(self, poses: np.ndarray, values: np.ndarray) -> None:
        """Append points in the given order; their indices are len(self), len(self)+1, ..."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 2)
        values = np.asarray(values, dtype=float).reshape(-1, N_OUTPUTS)
        if len(poses) != len(values):
            raise ValueError(f"{len(poses)} poses but {len(values)} value rows")
        if not (np.isfinite(poses).all() and np.isfinite(values).all()):
            raise ValueError("points must be finite (NaN or inf in poses or values)")
        n0, n1 = len(self), len(self) + len(poses)
        if n1 > len(self._values):
            size = max(n1, 2 * len(self._values))
            self._values = np.resize(self._values, (size, N_OUTPUTS))
            self._poses = np.resize(self._poses, (size, 2))
        self._values[n0:n1] = values
        self._poses[n0:n1] = poses
        self._index.add(self.normalise(poses))

    def predict(self, poses: np.ndarray) -> Prediction:
        s = self.settings
        poses = np.asarray(poses, dtype=float).reshape(-1, 2)
        if not np.isfinite(poses).all():
            raise ValueError("poses must be finite (NaN or inf in talus_height or foot_angle)")
        n = len(poses)
        q = self.normalise(poses)
        values = np.full((n, N_OUTPUTS), np.nan)
        mse = np.full((n, N_OUTPUTS), np.inf)
        k = np.zeros((n, N_OUTPUTS), dtype=np.int64)
        if len(self) < s.k_min:
            return Prediction(values, mse, k, np.ones(n, dtype=bool), self.nearest(poses))
        idx, dist = self._index.query(q, s.k_max)
        x = self._index.points[idx]  # [n, m, 2]
        # the line the k_min nearest share with the query (ridge fits stay the toolbox's)
        along = None if s.ridge else shared_line(x[:, : s.k_min], q)
        if s.ridge:
            fit = fit_neighbourhoods(x, self._values[idx], q, s)
            ref = q
            self.stats.computed += n
        elif self.reuse_fits:
            fit, ref = self._cached_fits(idx, x, along)
        else:
            ref = x[:, 0]
            fit = fit_neighbourhoods(x, self._values[idx], ref, s, along)
            self.stats.computed += n
        dq = _regressors(q - ref, s.model)  # [n, p]
        values = np.einsum("np,npo->no", dq, fit.coef)
        mse, k = fit.mse, fit.k
        stat = mse if s.statistic == "mse" else np.sqrt(mse)
        need = (stat[:, GATED] > np.asarray(s.tolerances)).any(axis=1)
        if s.guard_distance is not None:
            need |= dist[:, 0] > s.guard_distance
        if s.guard_leverage is not None:
            inv = fit.inverse[:, list(GATED)]  # [n, 2, p, p]
            leverage = np.einsum("np,nopq,nq->no", dq, inv, dq)
            need |= (leverage > s.guard_leverage).any(axis=1)
        return Prediction(values, mse, k, need, idx[:, 0].copy())

    def _cached_fits(
        self, idx: np.ndarray, x: np.ndarray, along: np.ndarray
    ) -> tuple[Fit, np.ndarray]:
        """Fits of the ordered neighbour sets idx[n, m], computed once per distinct set and
        side of its line (along is a function of the set where nonzero)."""
        on = along.any(axis=1).tolist()
        keys = [row.tobytes() + bytes([flag]) for row, flag in zip(idx, on, strict=True)]
        slots = self._cache
        if len(slots) + len({key for key in keys if key not in slots}) > _MAX_CACHE:
            slots.clear()  # full: start afresh (before choosing what this batch must fit)
        first: dict[bytes, int] = {}  # equal keys inside one batch are fitted once
        for i, key in enumerate(keys):
            if key not in slots:
                first.setdefault(key, i)
        if first:
            rows = np.fromiter(first.values(), dtype=np.int64, count=len(first))
            ref = x[rows, 0]
            values = self._values[idx[rows]]
            fit = fit_neighbourhoods(x[rows], values, ref, self.settings, along[rows])
            start = len(slots)
            end = start + len(rows)
            self._grow_cache(end)
            for store, part in zip(self._c_fit, fit, strict=True):
                store[start:end] = part
            self._c_ref[start:end] = ref
            slots.update(zip(first, range(start, end), strict=True))
            self.stats.computed += len(rows)
        self.stats.reused += len(keys) - len(first)
        at = np.fromiter((slots[key] for key in keys), dtype=np.int64, count=len(keys))
        return Fit(*(store[at] for store in self._c_fit)), self._c_ref[at]

    def _grow_cache(self, size: int) -> None:
        if size <= len(self._c_ref):
            return
        size = max(size, 2 * len(self._c_ref), 256)
        self._c_fit = Fit(*(np.resize(a, (size, *a.shape[1:])) for a in self._c_fit))
        self._c_ref = np.resize(self._c_ref, (size, 2))
