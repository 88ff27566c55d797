"""The adaptive surrogate: learner + store + an FE runner, answering batched pose queries.

The learner decides what to compute; the runner decides where. `Surrogate.query(poses, solve)`
answers each pose with source
- "exact": no contact by geometry (`in_contact` says so): all four outputs are exactly 0;
- "surrogate": the lazy-learning prediction, its error estimate within tolerance;
- "fe": an FE result (solved for this query, or an identical stored pose).

An FE job carries the stored state of the nearest point as a warm start when that point lies
within `warm_radius` (L1, normalised inputs); farther away a cold start from contact onset is
safer than a long continuation path.

Misses are solved in rounds. A round takes, in query order, up to `round_size` misses that lie
more than `separation` (L1, normalised inputs) from every pose already taken in that round; those
are solved together (in parallel by whoever runs `solve`), inserted in round order, and the rest
are predicted again, so a batch of 33 near-identical misses (lock-step simulations of one SQP
gradient) costs one solve, not 33. Round composition depends only on the query and the database,
never on how many workers exist or when they finish: results are identical with 1 or 100 workers.

Lookahead. A lock-step batch misses as one cluster, so a round would hold one solve while the
other workers idle. A query may therefore carry, for each pose, candidate poses ahead of it on its
path (`ahead[n, L, 2]`, e.g. the pose moved along its rate); a round then also solves, after its
chosen misses, each chosen miss's candidates that are in contact, admissible (`admissible`: inside
the FE model's envelope), more than `separation` from every pose of the round, and that the
database before the round could not answer. They join the database in round order like the
misses; one that fails to solve is dropped, since no answer depends on it. Which candidates are
solved is again a function of the query and the database alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.contract import FEJob, FEResult, Solve, pose_key
from surrogate.lazy import LazyLearner
from surrogate.store import PointRecord, PointTable

MAX_LOOKAHEAD = 64  # lookahead candidates per pose a query may carry
SOURCE_DTYPE = "<U9"  # "surrogate" | "fe" | "exact"


@dataclass(frozen=True)
class QueryResult:
    values: np.ndarray  # float64[n, 4]
    source: list[str]  # "surrogate" | "fe" | "exact" per pose
    loo_mse: np.ndarray  # float64[n, 4]: estimate at the decision (0 for exact, inf: no fit)
    new_points: range  # learner indices of the points this query added
    rounds: int
    nearest: np.ndarray  # int64[n]: a hit's nearest stored point at its decision, else -1
    ahead_points: np.ndarray  # int64[a]: learner indices of the lookahead points it added
    solve_seconds: float  # wall time spent in `solve` (the FE rounds)


@dataclass
class Counters:
    queries: int = 0
    poses: int = 0
    hits: int = 0
    fe: int = 0
    exact: int = 0
    reused: int = 0  # misses answered by an identical stored pose
    solves: int = 0
    rounds: int = 0
    ahead_solves: int = 0  # lookahead poses solved (included in solves)
    ahead_failed: int = 0  # lookahead solves that failed and were dropped
    solve_seconds: float = 0.0  # wall time in `solve`


class Surrogate:
    """Lazy learner + optional store + exact-zero geometry test."""

    def __init__(
        self,
        learner: LazyLearner,
        in_contact: Callable[[np.ndarray], np.ndarray],
        table: PointTable | None = None,
        round_size: int | None = 8,
        separation: float = 0.005,
        warm_radius: float = 0.02,
        admissible: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        if round_size is not None and round_size < 1:
            raise ValueError(f"round_size must be >= 1 or None, got {round_size}")
        self.learner = learner
        self.table = table
        self.in_contact = in_contact
        self.round_size = round_size
        self.separation = separation
        self.warm_radius = warm_radius
        self.admissible = admissible  # poses [m, 2] -> bool[m]; None: every pose
        self.counters = Counters()
        self._row_of: dict[bytes, int] = {}  # exact stored pose -> its row (first stored)

    @classmethod
    def from_table(
        cls, learner: LazyLearner, in_contact: Callable, table: PointTable, **kwargs
    ) -> Surrogate:
        """A surrogate whose learner starts with every point of the table, in stored order."""
        data = table.load()
        learner.add(data["poses"], data["values"])
        return cls(learner, in_contact, table, **kwargs)

    def warm_start(self, nearest: int) -> dict[str, np.ndarray] | None:
        if self.table is None or nearest < 0:
            return None
        return self.table.state(nearest)

    def query(
        self, poses: np.ndarray, solve: Solve, ahead: np.ndarray | None = None
    ) -> QueryResult:
        poses = np.asarray(poses, dtype=float).reshape(-1, 2)
        if not np.isfinite(poses).all():
            raise ValueError("poses must be finite (NaN or inf in talus_height or foot_angle)")
        n = len(poses)
        if ahead is not None:
            ahead = np.asarray(ahead, dtype=float)
            if ahead.ndim != 3 or ahead.shape[0] != n or ahead.shape[2] != 2:
                raise ValueError(f"ahead must be float64[{n}, L, 2], got shape {ahead.shape}")
            if not np.isfinite(ahead).all():
                raise ValueError("ahead poses must be finite")
        start = len(self.learner)
        # Equal poses (both feet of a symmetric jump) are answered once, in first-seen order, so
        # copies always get the same answer (and cost one neighbour search, not two).
        _, first, inverse = np.unique(poses, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        distinct = first[order]
        t_solve = self.counters.solve_seconds
        values, loo, source, nearest, rounds, added = self._query_distinct(
            poses[distinct], solve, None if ahead is None else ahead[distinct]
        )
        rows = rank[inverse.reshape(-1)]
        values, loo, source, nearest = values[rows], loo[rows], source[rows], nearest[rows]
        c = self.counters
        c.queries += 1
        c.poses += n
        c.rounds += rounds
        c.exact += int((source == "exact").sum())
        c.hits += int((source == "surrogate").sum())
        c.fe += int((source == "fe").sum())
        return QueryResult(
            values,
            source.tolist(),
            loo,
            range(start, len(self.learner)),
            rounds,
            nearest,
            np.asarray(added, dtype=np.int64),
            c.solve_seconds - t_solve,
        )

    def _query_distinct(self, poses: np.ndarray, solve: Solve, ahead: np.ndarray | None):
        n = len(poses)
        values = np.zeros((n, 4))
        loo = np.zeros((n, 4))
        source = np.full(n, "exact", dtype=SOURCE_DTYPE)
        nearest = np.full(n, -1, dtype=np.int64)
        added: list[int] = []  # learner indices of lookahead points
        contact = np.flatnonzero(np.asarray(self.in_contact(poses), dtype=bool).reshape(n))
        pending = contact
        rounds = 0
        while len(pending):
            pred = self.learner.predict(poses[pending])
            hit = pending[~pred.need_fe]
            values[hit] = pred.values[~pred.need_fe]
            loo[hit] = pred.loo_mse[~pred.need_fe]
            nearest[hit] = pred.nearest[~pred.need_fe]
            source[hit] = "surrogate"
            if not rounds:
                loo[pending] = pred.loo_mse
            miss = self._reuse_identical(pending[pred.need_fe], poses, values, source)
            if not len(miss):
                break
            rounds += 1
            chosen = self._round(miss, poses)
            extra = self._ahead(chosen, poses, ahead)
            added += self._solve_round(chosen, poses, solve, values, source, extra)
            pending = np.setdiff1d(miss, chosen, assume_unique=True)
        return values, loo, source, nearest, rounds, added

    def _reuse_identical(self, miss, poses, values, source) -> np.ndarray:
        """Misses at exactly a stored pose take its FE values: solving again would repeat it.
        Looked up by the pose's bits, not via the nearest neighbour: poses an ulp apart can
        normalise to one point, and the neighbour search then returns the older of the two."""
        known = len(self._row_of)
        for row, pose in enumerate(
            self.learner.poses_at(np.arange(known, len(self.learner))), known
        ):
            self._row_of.setdefault(pose_key(pose), row)
        rows = np.array([self._row_of.get(pose_key(poses[i]), -1) for i in miss], dtype=np.int64)
        same = rows >= 0
        values[miss[same]] = self.learner.values_at(rows[same])
        source[miss[same]] = "fe"
        self.counters.reused += int(same.sum())
        return miss[~same]

    def _round(self, miss: np.ndarray, poses: np.ndarray) -> np.ndarray:
        u = self.learner.normalise(poses[miss])
        limit = len(miss) if self.round_size is None else self.round_size
        chosen: list[int] = []
        for j in range(len(miss)):
            if len(chosen) == limit:
                break
            if not chosen or np.abs(u[chosen] - u[j]).sum(axis=1).min() > self.separation:
                chosen.append(j)
        return miss[chosen]

    def _ahead(self, chosen: np.ndarray, poses: np.ndarray, ahead: np.ndarray | None) -> np.ndarray:
        """float64[e, 2]: the lookahead poses this round solves besides `chosen` (class doc)."""
        if ahead is None or not ahead.shape[1]:
            return np.empty((0, 2))
        cand = ahead[chosen].reshape(-1, 2)  # each chosen miss's candidates, in path order
        ok = np.asarray(self.in_contact(cand), dtype=bool).reshape(len(cand))
        if self.admissible is not None:
            ok &= np.asarray(self.admissible(cand), dtype=bool).reshape(len(cand))
        if ok.any() and len(self.learner):
            ok[ok] = self.learner.predict(cand[ok]).need_fe
        taken = list(self.learner.normalise(poses[chosen]))
        extra = []
        for c, u in zip(cand[ok], self.learner.normalise(cand[ok]), strict=True):
            if np.abs(np.asarray(taken) - u).sum(axis=1).min() > self.separation:
                taken.append(u)
                extra.append(c)
        return np.asarray(extra, dtype=float).reshape(-1, 2)

    def _solve_round(self, chosen, poses, solve: Solve, values, source, extra) -> list[int]:
        """Solve the chosen misses and the lookahead poses `extra` together; insert every result
        in job order; return the learner indices of the lookahead points added."""
        targets = np.concatenate([poses[chosen], extra])
        nearest = self.learner.nearest(targets)
        near = np.zeros(len(targets), dtype=bool)
        if len(self.learner):
            gap = self.learner.normalise(targets) - self.learner.normalise(
                self.learner.poses_at(nearest)
            )
            near = np.abs(gap).sum(axis=1) <= self.warm_radius
        jobs = [
            FEJob(
                (float(p[0]), float(p[1])),
                self.warm_start(int(nearest[j])) if near[j] else None,
            )
            for j, p in enumerate(targets)
        ]
        t0 = time.perf_counter()
        results = list(solve(jobs))
        c = self.counters
        c.solve_seconds += time.perf_counter() - t0
        if len(results) != len(jobs):
            raise RuntimeError(f"solve returned {len(results)} results for {len(jobs)} jobs")
        c.solves += len(jobs)
        c.ahead_solves += len(extra)
        is_miss = np.arange(len(jobs)) < len(chosen)
        done = [j for j, r in enumerate(results) if isinstance(r, FEResult)]
        c.ahead_failed += sum(1 for j, r in enumerate(results) if not is_miss[j] and j not in done)
        added: list[int] = []
        if done:
            records = [
                PointRecord(
                    tuple(targets[j]),
                    tuple(results[j].values),
                    results[j].seconds,
                    results[j].newton_iterations,
                    results[j].worker,
                    results[j].state,
                )
                for j in done
            ]
            if self.table is not None:
                self.table.insert(records)  # committed before anyone sees the answer
            start = len(self.learner)
            self.learner.add(
                np.array([p.pose for p in records]), np.array([p.values for p in records])
            )
            added = [start + r for r, j in enumerate(done) if not is_miss[j]]
            rows = [chosen[j] for j in done if is_miss[j]]
            values[rows] = [results[j].values for j in done if is_miss[j]]
            source[rows] = "fe"
        failed = [r for j, r in enumerate(results) if is_miss[j] and not isinstance(r, FEResult)]
        if failed:
            raise failed[0]
        return added


def lookahead_candidates(
    learner: LazyLearner, poses: np.ndarray, rates: np.ndarray, lookahead: int, spacing: float
) -> np.ndarray:
    """float64[m, L, 2]: each pose moved 1..L times `spacing` (L1 distance in the learner's
    normalised inputs) along its rate float64[m, 2]; a pose at rest gives copies of itself,
    which a round skips (they are not `separation` from it)."""
    step = learner.normalise(rates) - learner.normalise(np.zeros(2))
    length = np.abs(step).sum(axis=1)
    moving = length > 0
    direction = np.zeros_like(rates)
    direction[moving] = rates[moving] / length[moving, None]  # pose per normalised L1 unit
    reach = spacing * np.arange(1, lookahead + 1)
    return poses[:, None, :] + reach[None, :, None] * direction[:, None, :]
