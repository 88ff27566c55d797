"""Bounded maximisation of a simulated objective by SQP (SciPy SLSQP), with batched gradients.

The optimiser decides *what* to simulate; an `Evaluate` callable decides how (it runs a batch of
parameter vectors as lock-step simulations and returns one `Evaluation` per row).

- SLSQP minimises ``-objective`` in metres with ``ftol`` [m] (the paper: 1e-4 m). SLSQP's stop
  test is absolute: the objective changed by less than ftol, or the predicted decrease is below
  it, **or the QP step norm (in parameter units) is below it**. The last makes the objective's
  unit matter: in mm, ftol = 0.1 would stop on any step shorter than 0.1 in excitation, which
  stopped a test problem 1.3 mm short of its maximum; in metres it converges.
- Gradients: one-sided finite differences with step ``h`` per parameter, taken forward unless
  that leaves the box, then backward. The nominal point and its 32 perturbations are simulated
  as **one batch** (only those not simulated before: every simulated vector is cached by its
  exact bits, so no simulation is ever repeated).
- Function values SLSQP asks for outside a gradient (its line search) are single simulations.
- Optional inequality constraint ``envelope_margin(x) >= min_margin`` [m] (the foot model's
  envelope, coordinator.foot.EnvelopeClamp): its value comes with each simulation, its gradient
  from the same finite-difference batch as the objective's, so it costs no simulation. SLSQP
  is given ``min_margin + margin_slack``: it settles on a constraint to within its tolerance,
  on either side, and the slack keeps its iterates feasible.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize


@dataclass(frozen=True)
class Evaluation:
    """One forward simulation: its objective [m] and what it cost."""

    objective: float
    fe_calls: int = 0  # foot-load queries answered by a new FE solve
    surrogate_hits: int = 0  # ... answered by the surrogate's regression
    exact: int = 0  # ... answered exactly (no contact, zero loads)
    envelope_margin: float = 1.0  # m, least talus height above the foot envelope's edge


Evaluate = Callable[[np.ndarray], Sequence[Evaluation]]  # X[n, p] -> n evaluations


@dataclass(frozen=True)
class Call:
    """A record of one simulation in optimisation order."""

    index: int  # function call number, 0-based
    iteration: int  # SQP iteration: k = the gradient at iterate k and the line search after it
    kind: str  # "nominal" (iterate of a gradient batch), "gradient", or "line" (line search)
    x: np.ndarray
    evaluation: Evaluation


@dataclass(frozen=True)
class Iterate:
    """State after one SQP iteration (iteration 0 is the start point)."""

    iteration: int
    x: np.ndarray
    objective: float  # m
    call: int  # index of the call that simulated x
    calls: int  # function calls so far
    elapsed: float  # s since the optimisation (or its resumption) started


@dataclass
class Optimization:
    """Result and history of a run."""

    x: np.ndarray
    objective: float
    iterations: int
    success: bool
    message: str
    calls: list[Call] = field(default_factory=list)
    iterates: list[Iterate] = field(default_factory=list)


class Stop(Exception):
    """Raised by a progress callback to end the optimisation early (e.g. a cancelled job)."""


def gradient_points(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, h: float) -> np.ndarray:
    """Rows: x, then x + s_i e_i with s_i = +h, or -h where x_i + h would leave the box."""
    steps = np.where(x + h <= upper, h, -h)
    if np.any(x + steps < lower):
        raise ValueError(f"finite-difference step {h} does not fit in the bounds")
    points = np.repeat(x[None, :], x.size + 1, axis=0)
    points[1 + np.arange(x.size), np.arange(x.size)] += steps
    return points


class _Cached:
    """Simulates through `evaluate`, remembering every vector so none is simulated twice."""

    def __init__(self, evaluate: Evaluate, calls: list[Call]):
        self.evaluate = evaluate
        self.calls = calls
        self.cache: dict[bytes, Call] = {}
        self.iteration = 0

    def get(self, X: np.ndarray, kinds: Sequence[str]) -> list[Call]:
        keys = [x.tobytes() for x in X]
        todo, seen = [], set()
        for i, k in enumerate(keys):
            if k not in self.cache and k not in seen:
                todo.append(i)
                seen.add(k)
        if todo:
            evals = self.evaluate(X[todo])
            if len(evals) != len(todo):
                raise RuntimeError(f"evaluate returned {len(evals)} results for {len(todo)} rows")
            for i, e in zip(todo, evals, strict=True):
                call = Call(len(self.calls), self.iteration, kinds[i], X[i].copy(), e)
                self.cache[keys[i]] = call
                self.calls.append(call)
        return [self.cache[k] for k in keys]


class _Problem:
    """SLSQP's view of the simulations: objective, envelope constraint and their gradients (one
    finite-difference batch per iterate), and the iterates recorded as they are accepted."""

    def __init__(
        self,
        sim: _Cached,
        bounds: tuple[np.ndarray, np.ndarray],
        fd_step: float,
        start_iteration: int,
        min_margin: float | None,
        margin_slack: float,
        progress: Callable[[Iterate, list[Call]], None] | None,
        x0: np.ndarray,
    ):
        self.sim = sim
        self.lo, self.hi = bounds
        self.fd_step = fd_step
        self.start_iteration = start_iteration
        self.min_margin, self.margin_slack = min_margin, margin_slack
        self.progress = progress
        self.gradients: dict[bytes, np.ndarray] = {}  # SLSQP asks for the gradient at x0 twice
        self.margin_gradients: dict[bytes, np.ndarray] = {}
        self.t0 = time.perf_counter()
        self.iterates: list[Iterate] = []
        # the best iterate is the best feasible one (any, until one is feasible)
        self.best_x, self.best_objective, self.best_feasible = x0.copy(), -np.inf, False

    def fun(self, x: np.ndarray) -> float:
        (c,) = self.sim.get(x[None, :], ["line"])
        return -c.evaluation.objective

    def jac(self, x: np.ndarray) -> np.ndarray:
        # SLSQP asks for a gradient only at accepted iterates (x0, then after each line
        # search), so a new gradient request starts an iteration; its callback would be no
        # use here, it fires on the line search's first trial point, accepted or not
        key = x.tobytes()
        if key not in self.gradients:
            self.sim.iteration = self.start_iteration + len(self.gradients)
            points = gradient_points(x, self.lo, self.hi, self.fd_step)
            kinds = ["nominal"] + ["gradient"] * x.size
            batch = self.sim.get(points, kinds)
            f = np.array([c.evaluation.objective for c in batch])
            g = np.array([c.evaluation.envelope_margin for c in batch])
            steps = points[1 + np.arange(x.size), np.arange(x.size)] - x
            self.gradients[key] = -(f[1:] - f[0]) / steps
            self.margin_gradients[key] = (g[1:] - g[0]) / steps
            self.record(x, self.sim.iteration)
        return self.gradients[key].copy()

    def margin(self, x: np.ndarray) -> float:
        (c,) = self.sim.get(x[None, :], ["line"])
        return c.evaluation.envelope_margin - self.min_margin - self.margin_slack

    def margin_jac(self, x: np.ndarray) -> np.ndarray:
        self.jac(x)
        return self.margin_gradients[x.tobytes()].copy()

    def record(self, x: np.ndarray, iteration: int) -> None:
        (c,) = self.sim.get(x[None, :], ["line"])
        e = c.evaluation
        elapsed = time.perf_counter() - self.t0
        it = Iterate(iteration, x.copy(), e.objective, c.index, len(self.sim.calls), elapsed)
        self.iterates.append(it)
        feasible = self.min_margin is None or e.envelope_margin >= self.min_margin
        if (feasible, e.objective) > (self.best_feasible, self.best_objective):
            self.best_x, self.best_objective, self.best_feasible = x.copy(), e.objective, feasible
        if self.progress is not None:
            self.progress(it, self.sim.calls)

    def solve(self, x0: np.ndarray, ftol: float, max_iterations: int) -> tuple[bool, str]:
        """SLSQP from x0: (success, message); a `Stop` from the progress callback ends it."""
        try:
            # the start point's nominal + perturbations as one batch, before SLSQP asks singly
            self.jac(x0)
            res = minimize(
                self.fun,
                x0,
                jac=self.jac,
                method="SLSQP",
                bounds=list(zip(self.lo, self.hi, strict=True)),
                constraints=[{"type": "ineq", "fun": self.margin, "jac": self.margin_jac}]
                if self.min_margin is not None
                else (),
                options={
                    "ftol": ftol,
                    "maxiter": max(max_iterations - self.start_iteration, 1),
                },
            )
            success, message = bool(res.success), str(res.message)
            # SLSQP's last x has been simulated (its last function value); a converged run ends
            # on it without a gradient, so it becomes the last iterate here
            x_end = np.asarray(res.x, dtype=float)
            if x_end.tobytes() != self.iterates[-1].x.tobytes():
                self.sim.iteration = self.iterates[-1].iteration + 1
                self.record(x_end, self.sim.iteration)
        except Stop as stop:  # no further simulation: return the best iterate so far
            success, message = False, f"stopped: {stop}"
        return success, message


def maximize(
    evaluate: Evaluate,
    x0: np.ndarray,
    lower: float | np.ndarray,
    upper: float | np.ndarray,
    *,
    ftol: float = 1e-4,
    fd_step: float = 0.01,
    max_iterations: int = 100,
    progress: Callable[[Iterate, list[Call]], None] | None = None,
    start_iteration: int = 0,
    min_margin: float | None = None,
    margin_slack: float = 0.0,
) -> Optimization:
    """Maximise evaluate(x).objective within [lower, upper] by SLSQP, subject to
    evaluate(x).envelope_margin >= min_margin when min_margin is given (SLSQP asks for
    min_margin + margin_slack).

    `progress(iterate, calls)` is called once at the start point and after every SQP iteration;
    it may raise `Stop`. `start_iteration` numbers the iterations of a resumed run.
    """
    x0 = np.asarray(x0, dtype=float)
    lo = np.broadcast_to(np.asarray(lower, dtype=float), x0.shape).copy()
    hi = np.broadcast_to(np.asarray(upper, dtype=float), x0.shape).copy()
    if np.any(x0 < lo) or np.any(x0 > hi):
        raise ValueError("x0 lies outside the bounds")
    calls: list[Call] = []
    problem = _Problem(
        _Cached(evaluate, calls),
        (lo, hi),
        fd_step=fd_step,
        start_iteration=start_iteration,
        min_margin=min_margin,
        margin_slack=margin_slack,
        progress=progress,
        x0=x0,
    )
    success, message = problem.solve(x0, ftol, max_iterations)
    iterates = problem.iterates
    return Optimization(
        x=problem.best_x,
        objective=float(problem.best_objective),
        iterations=iterates[-1].iteration if iterates else start_iteration,
        success=success,
        message=message,
        calls=calls,
        iterates=iterates,
    )
