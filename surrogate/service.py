"""`fefarm surrogate --db PATH [--mesh LEVEL]`: batched lazy-learning queries over Zenoh.

Queryable `fefarm/<ns>/surrogate/query`:
  request  {"poses": float64[n, 2] (talus_height m, foot_angle rad), "known": int (optional),
            "ahead": float64[n, L, 2] (optional: lookahead candidates per pose, surrogate.core),
            "info": bool (optional: add fingerprint, mesh, bounds and settings to the reply)}
  reply    {"values": float64[n, 4], "source": [str], "loo_mse": float64[n, 4] (-1: no fit),
            "nearest": int64[n] (a hit's nearest point, else -1), "ahead_points": int64[a]
            (indices of the lookahead points this query added), "fe_seconds": float (wall
            time of its FE rounds), "n_points": int,
            "points": {"start", "poses", "values"}}
`points` holds the database from index `known` on, and comes only when `known` is sent;
`known` is how many points the caller's read replica holds, so a
replica is exactly the service's database after every reply (deterministic for one job). A request
with no poses is a pure sync. Misses are solved on the farm (surrogate.dispatch) in deterministic
rounds (surrogate.core), stored and committed, published on `…/surrogate/points`, then answered.
Queries are handled one at a time: each one sees the database the previous one left.
Errors: SchemaError (bad message), PoseOutsideEnvelope (names the pose), FESolveError.
Status (`…/status/surrogate/<id>`): points per fingerprint, hit rate, FE count, workers
idle/busy, queue length, settings.
"""

from __future__ import annotations

import argparse
import functools
import sys
import threading
from dataclasses import asdict
from typing import Any

import numpy as np

from services.codec import ENCODING, SchemaError, array, field, pack
from services.contract import LazySettings
from services.runtime import Service, one_blas_thread
from surrogate.core import MAX_LOOKAHEAD, Surrogate
from surrogate.dispatch import Dispatcher
from surrogate.lazy import LazyLearner
from surrogate.store import Store, StoreError
from workers.foot import FootShape

MAX_BATCH = 100_000


def settings_from_args(args: argparse.Namespace):

    return LazySettings.from_preset(
        args.preset,
        tol_force=args.tol_force,
        tol_moment=args.tol_moment,
        k_min=args.k_min,
        k_max=args.k_max,
        statistic=args.statistic,
    )


class SurrogateService:
    """The service's state and handlers, separate from the process plumbing."""

    def __init__(self, surrogate, dispatcher, store, publisher, model) -> None:
        self.surrogate = surrogate
        self.dispatcher = dispatcher
        self.store = store
        self.publisher = publisher
        self.model = model
        self.mesh = model.level
        self._lock = threading.Lock()

    def check_poses(self, poses: np.ndarray) -> None:
        """Raise the model's PoseOutsideEnvelope naming the first pose outside its envelope."""
        for i in _suspects(self.model, poses):
            try:
                self.model.check_pose(float(poses[i, 0]), float(poses[i, 1]))
            except Exception as exc:
                raise type(exc)(f"pose {i}: {exc}") from None

    def info(self) -> dict[str, Any]:
        s = self.surrogate.learner.settings
        return {
            "fingerprint": self.surrogate.table.fingerprint,
            "mesh": self.mesh,
            "bounds": [list(b) for b in self.surrogate.learner.bounds],
            "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(s).items()},
            "round_size": self.surrogate.round_size,
            "separation": self.surrogate.separation,
            "warm_radius": self.surrogate.warm_radius,
        }

    def query(self, body: dict[str, Any], ctx=None) -> dict[str, Any]:

        poses = field(body, "poses", array, shape=(None, 2), finite=True, max_rows=MAX_BATCH)
        known = field(body, "known", int, default=None, lo=0)
        want_info = field(body, "info", bool, default=False)
        ahead = field(body, "ahead", array, default=None, shape=(len(poses), None, 2),
                      finite=True, max_rows=MAX_BATCH)  # fmt: skip
        if ahead is not None and ahead.shape[1] > MAX_LOOKAHEAD:
            raise SchemaError(f"field 'ahead': at most {MAX_LOOKAHEAD} candidates per pose, "
                              f"got {ahead.shape[1]}")  # fmt: skip
        self.check_poses(poses)
        with self._lock:
            result = self.surrogate.query(poses, self.dispatcher.solve, ahead)
            learner = self.surrogate.learner
            n_points = len(learner)
            new = result.new_points
            if len(new):
                self.publisher.put(
                    {
                        "start": new.start,
                        "poses": learner.poses_at(np.arange(new.start, new.stop)),
                        "values": learner.values_at(np.arange(new.start, new.stop)),
                    }
                )
            reply = {
                "values": result.values,
                "source": result.source,
                "loo_mse": np.where(np.isinf(result.loo_mse), -1.0, result.loo_mse),
                "nearest": result.nearest,
                "ahead_points": result.ahead_points,
                "fe_seconds": result.solve_seconds,
                "n_points": n_points,
            }
            if want_info:
                reply.update(self.info())
            if known is not None:
                rows = np.arange(min(known, n_points), n_points)
                reply["points"] = {
                    "start": int(rows[0]) if len(rows) else n_points,
                    "poses": learner.poses_at(rows),
                    "values": learner.values_at(rows),
                }
        return reply

    def status(self) -> dict[str, Any]:
        c = self.surrogate.counters
        contact = c.hits + c.fe
        return {
            **self.info(),
            "points": self.store.fingerprints(),
            "queries": c.queries,
            "poses": c.poses,
            "hits": c.hits,
            "fe": c.fe,
            "exact": c.exact,
            "solves": c.solves,
            "ahead_solves": c.ahead_solves,
            "ahead_failed": c.ahead_failed,
            "rounds": c.rounds,
            "hit_rate": round(c.hits / contact, 4) if contact else None,
            **self.dispatcher.status(),
        }


def _suspects(model, poses: np.ndarray) -> np.ndarray:
    """Indices of the poses a vectorised filter (ranges, and heel/ball indentation against the
    envelope's knots) cannot clear; the model's check_pose has the final word."""
    env = model.envelope
    (ylo, yhi), (tlo, thi) = env["talus_height"], env["foot_angle"]
    y, theta = poses[:, 0], poses[:, 1]
    suspect = ~((y > ylo) & (y <= yhi) & (theta >= tlo) & (theta <= thi))
    deepest = np.interp(theta, *env["max_indentation"])
    suspect |= model.indentation(poses, toes=False) > deepest
    return np.flatnonzero(suspect)


def inside_envelope(model, poses: np.ndarray) -> np.ndarray:
    """bool[m]: whether the FE model can be asked for each pose (lookahead candidates outside
    its envelope are skipped, not refused)."""
    ok = np.ones(len(poses), dtype=bool)
    for i in _suspects(model, poses):
        try:
            model.check_pose(float(poses[i, 0]), float(poses[i, 1]))
        except Exception:
            ok[i] = False
    return ok


class _Publisher:
    def __init__(self, session, key: str) -> None:

        self._pub = session.declare_publisher(key, encoding=ENCODING)
        self._pack = pack

    def put(self, body: dict[str, Any]) -> None:
        self._pub.put(self._pack(body))


def cmd_surrogate(args: argparse.Namespace) -> int:

    one_blas_thread()

    try:
        settings = settings_from_args(args)
    except ValueError as e:
        print(f"fefarm surrogate: invalid settings: {e}", file=sys.stderr)
        return 2
    model = FootShape.from_level(args.mesh)
    try:
        store = Store(args.db)
        table = store.table(model.fingerprint)
    except StoreError as e:
        print(f"fefarm surrogate: --db: {e}", file=sys.stderr)
        return 2
    learner = LazyLearner(settings, contact_bounds(model))
    surrogate = Surrogate.from_table(
        learner,
        model.in_contact,
        table,
        round_size=args.round_size,
        separation=args.separation,
        warm_radius=args.warm_radius,
        admissible=functools.partial(inside_envelope, model),
    )
    with Service.from_args(args, "surrogate") as svc:
        dispatcher = Dispatcher(
            svc.session,
            svc.keys,
            model.fingerprint,
            time_limit=args.time_limit,
            stall_timeout=args.stall_timeout,
            job_timeout=args.time_limit + 60,
        )
        app = SurrogateService(
            surrogate, dispatcher, store, _Publisher(svc.session, svc.keys.surrogate_points), model
        )
        queries = svc.serve(svc.keys.surrogate_query, app.query, concurrency=4)
        svc.serve_status(app.status)
        svc.ready(
            extra={"db": str(args.db), "points": len(learner), "fingerprint": model.fingerprint}
        )
        try:
            svc.wait()
        finally:
            dispatcher.drain()  # with the router gone, no worker will come back to finish it
            queries.close()  # the query in hand finishes on the dispatcher before it goes
            dispatcher.close()
    store.close()
    return 0


def contact_bounds(model) -> tuple[tuple[float, float], tuple[float, float]]:
    """Normalisation ranges: the poses where the foot can touch the ground inside the envelope.

    foot_angle spans the envelope; talus_height spans [lowest onset - deepest indentation,
    highest onset] over that range of angles (the envelope's own 0..1 m would squash every
    contact pose into 2 % of the talus axis and make the Manhattan metric all angle)."""
    env = model.envelope
    lo, hi = env["foot_angle"]
    theta = np.linspace(lo, hi, 181)
    onset = model.indentation(np.column_stack([np.zeros_like(theta), theta]))
    deepest = np.interp(theta, *env["max_indentation"])
    return ((float((onset - deepest).min()), float(onset.max())), (float(lo), float(hi)))
