"""The FE solver's linear algebra, two variants each, compared as ratios measured in one run.

1. Pre-order of the reduced tangent (`SymmetricOrdering`: reverse Cuthill-McKee, or the mesh's
   own numbering where that fills less) before qdldl's AMD, against the mesh's own numbering:
   factor nonzeros, refactorisation and triangular solve time (median of REPEATS), on the
   tangent of the stress-free foot at contact onset (the pattern, and so the cost, is the same
   at every pose); then warm solves of benchmarks/fe_solve.py's poses by two models, one with
   each order, alternating, REPEATS times (time as in 2.; coarse and default).
2. Bordered predictor rounds (`BorderedFactor`, up to `solver.MAX_BORDER` switching nodes)
   against a factorisation in every round: warm solves of benchmarks/fe_solve.py's poses,
   the two variants alternating pose by pose, REPEATS times; factorisations counted, time as
   the median per pose of the per-run ratio. The solutions are the same (checked).

    flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/fe_linear.py [LEVEL ...]
Writes benchmarks/results/fe_linear.json.
"""

from __future__ import annotations

import json
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import qdldl
from fe_solve import FRACTION, THETAS, ball_height
from machine import describe

from services.contract import MESH_LEVELS
from workers.foot import FootModel, reduced
from workers.foot import solver as fe_solver
from workers.foot.reduced import SymmetricOrdering

REPEATS = 7


def onset_tangent(model: FootModel):
    s = model.solver
    cfg = s.rigid(np.array([model.onset_height(0.0), 0.0]), np.zeros(s.asm.tissue_el.size))
    ev = s.asm.evaluate(cfg.u, cfg.lam)
    ev.joint = s.joint.evaluate(cfg.q, cfg.pose)
    return s._matrix(ev, cfg, np.zeros(s.contact.nodes.size, dtype=bool))


def factor_cost(upper) -> dict:
    ldl = qdldl.Solver(upper, upper=True)
    b = np.ones(upper.shape[0])
    t_update, t_solve = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        ldl.update(upper, upper=True)
        t_update.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ldl.solve(b)
        t_solve.append(time.perf_counter() - t0)
    return {
        "factor_nnz": int(ldl.factors()[0].nnz),
        "refactorise_s": float(np.median(t_update)),
        "solve_s": float(np.median(t_solve)),
    }


def ordering(level: str) -> dict:
    upper = onset_tangent(FootModel.from_level(level))
    native = factor_cost(upper)
    ordered = factor_cost(SymmetricOrdering(upper).apply(upper))
    ratio = {k: ordered[k] / native[k] for k in native}
    print(
        f"  {level:>8} n={upper.shape[0]:6d}  factor nonzeros {native['factor_nnz']:8d} -> "
        f"{ordered['factor_nnz']:8d} ({ratio['factor_nnz']:.3f})  refactorise "
        f"{native['refactorise_s'] * 1e3:7.2f} -> {ordered['refactorise_s'] * 1e3:7.2f} ms "
        f"({ratio['refactorise_s']:.3f})  solve {native['solve_s'] * 1e3:6.3f} -> "
        f"{ordered['solve_s'] * 1e3:6.3f} ms ({ratio['solve_s']:.3f})",
        flush=True,
    )
    return {"dofs": int(upper.shape[0]), "native": native, "ordered": ordered, "ratio": ratio}


def alternate(solve_a, solve_b) -> tuple[list, list, dict]:
    """REPEATS solves by each of two variants, alternating which goes first, and their answers
    checked equal; the solutions of each and the medians: a's time, b's, the per-run a/b."""
    a, b = [], []
    for rep in range(REPEATS):
        for solve, out in ((solve_a, a), (solve_b, b)) if rep % 2 else ((solve_b, b), (solve_a, a)):
            out.append(solve())
    assert abs(a[0].force - b[0].force) <= 1e-6 * abs(b[0].force), (a[0].force, b[0].force)
    return (
        a,
        b,
        {
            "a_s": float(np.median([x.seconds for x in a])),
            "b_s": float(np.median([x.seconds for x in b])),
            "ratio": float(np.median([x.seconds / z.seconds for x, z in zip(a, b, strict=True)])),
        },
    )


class OwnOrder(SymmetricOrdering):
    """The mesh's own numbering: no pre-order."""

    def __init__(self, upper):
        self.indptr_in, self.indices_in = upper.indptr.copy(), upper.indices.copy()
        self._set(upper, np.arange(upper.shape[0]))


def ordering_warm(level: str) -> dict:
    ordered, own = FootModel.from_level(level), FootModel.from_level(level)
    rows = []
    for th in THETAS:
        y = ball_height(ordered, th, FRACTION * ordered.max_indentation(th))
        near = {}
        for m in (ordered, own):
            # the pool makes its ordering at its first factorisation and keeps it
            reduced.SymmetricOrdering = OwnOrder if m is own else SymmetricOrdering
            near[id(m)] = m.solve(y + 5e-4, th + np.deg2rad(1.0), time_limit=120.0)
        reduced.SymmetricOrdering = SymmetricOrdering
        _, _, t = alternate(
            partial(ordered.solve, y, th, warm_start=near[id(ordered)].state, time_limit=120.0),
            partial(own.solve, y, th, warm_start=near[id(own)].state, time_limit=120.0),
        )
        rows.append(
            {"foot_angle": th, "ordered_s": t["a_s"], "own_s": t["b_s"], "ratio": t["ratio"]}
        )
    assert isinstance(own.solver._ldl._ordering, OwnOrder)
    res = {"poses": rows, "median_ratio": float(np.median([r["ratio"] for r in rows]))}
    print(
        f"  {level:>8} warm solves, own order -> pre-order: "
        + ", ".join(f"{r['own_s']:.3f} -> {r['ordered_s']:.3f} s" for r in rows)
        + f"; median ratio {res['median_ratio']:.3f}",
        flush=True,
    )
    return res


def bordered_solve(max_border: int, model: FootModel, y: float, th: float, warm):
    fe_solver.MAX_BORDER = max_border
    return model.solve(y, th, warm_start=warm, time_limit=120.0)


def bordering(level: str) -> dict:
    model = FootModel.from_level(level)
    model.assembler.warm_up()
    on = fe_solver.MAX_BORDER
    rows = []
    for th in THETAS:
        y = ball_height(model, th, FRACTION * model.max_indentation(th))
        near = model.solve(y + 5e-4, th + np.deg2rad(1.0), time_limit=120.0)
        warm = (model, y, th, near.state)
        bordered, plain, t = alternate(
            partial(bordered_solve, on, *warm), partial(bordered_solve, 0, *warm)
        )
        fe_solver.MAX_BORDER = on
        b, p = bordered[0], plain[0]
        rows.append(
            {
                "foot_angle": th,
                "bordered_s": t["a_s"],
                "plain_s": t["b_s"],
                "ratio": t["ratio"],
                "bordered_factorisations": b.stats["factorisations"],
                "plain_factorisations": p.stats["factorisations"],
                "bordered_rounds": b.stats["bordered"],
            }
        )
        r = rows[-1]
        print(
            f"  {level:>8} theta={th:+.2f}  factorisations {r['plain_factorisations']:3d} -> "
            f"{r['bordered_factorisations']:3d} ({r['bordered_rounds']} rounds bordered)  warm "
            f"{r['plain_s']:.3f} -> {r['bordered_s']:.3f} s, ratio {r['ratio']:.3f}",
            flush=True,
        )
    return {
        "poses": rows,
        "median_ratio": float(np.median([r["ratio"] for r in rows])),
        "factorisations": [
            sum(r["plain_factorisations"] for r in rows),
            sum(r["bordered_factorisations"] for r in rows),
        ],
    }


def main(levels: list[str]) -> None:
    machine = describe()
    print(f"machine: {machine}\n1. pre-order of the reduced tangent (native -> pre-order, ratio)")
    out = {"machine": machine, "repeats": REPEATS, "ordering": {}, "bordering": {}}
    for level in levels:
        out["ordering"][level] = ordering(level)
    for level in levels:
        if level != "fine":  # a warm fine solve takes ~10 s: not needed for a ratio
            out["ordering"][level]["warm"] = ordering_warm(level)
    print("2. predictor rounds: factorised in each -> bordered (warm solves, ratio)")
    for level in levels:
        if level != "fine":  # a warm fine solve takes ~10 s: not needed for a ratio
            out["bordering"][level] = res = bordering(level)
            f = res["factorisations"]
            print(
                f"  {level:>8} all poses: factorisations {f[0]} -> {f[1]}, "
                f"median time ratio {res['median_ratio']:.3f}",
                flush=True,
            )
    path = Path(__file__).parent / "results" / "fe_linear.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1:] or list(MESH_LEVELS))
