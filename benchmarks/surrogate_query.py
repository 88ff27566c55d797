"""Lazy-learning predict latency in process: the compiled LazyLearner against the numpy reference
(tests/surrogate/lazy_reference.py), at 1e3, 1e4, 1.4e5 and 1e6 random points in [0, 1]^2.

Per size and implementation: median over repeats of one `predict` call on random poses, (a) with
fresh fits (cache cleared before every call) and (b) with the fit cache warm (the neighbour sets
seen before, as in consecutive RK4 stages), for batch 1 and 66 (one RK stage of a lock-step SQP
gradient: 33 simulations x 2 feet); (c) 66 nearby poses walked along a smooth path (1e-5
normalised per stage), which mixes reuse and new fits as a simulation does. Then the recorded
batches of real simulations (tests/surrogate/data/recorded_batches.npz, database <= 929 points)
replayed, time per predict call. Writes benchmarks/results/surrogate_query.json.
Run: flock /tmp/fefarm-heavy.lock scripts/with-venv python benchmarks/surrogate_query.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from machine import describe

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from surrogate.lazy import LazyLearner, LazySettings  # noqa: E402
from tests.surrogate import lazy_reference  # noqa: E402

BOUNDS = ((0.0, 1.0), (0.0, 1.0))
IMPLEMENTATIONS = {"numpy": lazy_reference.LazyLearner, "compiled": LazyLearner}
RESULT = ROOT / "benchmarks/results/surrogate_query.json"


def field(p: np.ndarray) -> np.ndarray:
    return np.column_stack([np.sin(5 * p[:, 0]) * 1e3, p[:, 1] ** 2, p[:, 0], p[:, 1]])


def median_us(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e6)


def sizes_row(n: int, make, seed: int) -> dict:
    rng = np.random.default_rng(seed)  # the same points and poses for both implementations
    learner = make(LazySettings.paper(), BOUNDS)
    pts = rng.random((n, 2))
    t = time.perf_counter()
    learner.add(pts, field(pts))
    row = {"points": n, "load_s": round(time.perf_counter() - t, 3)}
    for batch in (1, 66):
        q = rng.random((batch, 2))

        def fresh(q=q, learner=learner):
            learner._cache.clear()
            learner.predict(q)

        learner.predict(q)
        row[f"fresh_b{batch}_us"] = round(median_us(fresh, 200), 1)
        row[f"cached_b{batch}_us"] = round(median_us(lambda q=q: learner.predict(q), 400), 1)
    start = rng.random(2) * 0.8 + 0.1
    offsets = rng.normal(0, 1e-6, (66, 2))
    learner._cache.clear()
    before = learner.stats.computed, learner.stats.reused
    stages = [start + offsets + k * np.array([1e-5, 7e-6]) for k in range(400)]
    t = time.perf_counter()
    for q in stages:
        learner.predict(q)
    row["path_b66_us"] = round((time.perf_counter() - t) / len(stages) * 1e6, 1)
    computed = learner.stats.computed - before[0]
    reused = learner.stats.reused - before[1]
    row["path_reuse_fraction"] = round(reused / (computed + reused), 3)
    return row


def recorded_row(make) -> dict:
    """Replay of the recorded batches as recorded (growing database), then again on the final
    database with every fit cached."""
    with np.load(ROOT / "tests/surrogate/data/recorded_batches.npz") as f:
        d = {k: f[k] for k in f.files}
    learner = make(LazySettings.guarded(), tuple(map(tuple, d["bounds"])))
    batches = [d["poses"][a:b] for a, b in zip(d["offsets"][:-1], d["offsets"][1:], strict=True)]

    def timed() -> float:
        elapsed = []
        for q, n_db in zip(batches, d["n_db"], strict=True):
            if n_db > len(learner):
                learner.add(d["db_poses"][len(learner) : n_db], d["db_values"][len(learner) : n_db])
            t = time.perf_counter()
            learner.predict(q)
            elapsed.append(time.perf_counter() - t)
        return round(float(np.median(elapsed)) * 1e6, 1)

    as_recorded = timed()
    learner.add(d["db_poses"][len(learner) :], d["db_values"][len(learner) :])
    for q in batches:
        learner.predict(q)
    return {
        "batches": len(batches),
        "mean_batch": round(float(np.mean([len(q) for q in batches])), 1),
        "replay_us": as_recorded,
        "replay_cached_us": timed(),
    }


def commit() -> str:
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "surrogate"], cwd=ROOT, capture_output=True, text=True
    )
    return head.stdout.strip() + (" (surrogate/ modified)" if dirty.stdout.strip() else "")


def main() -> None:
    LazyLearner(LazySettings.paper(), BOUNDS).predict(np.zeros((1, 2)))  # compile or load
    rows = []
    for i, n in enumerate((1_000, 10_000, 140_000, 1_000_000)):
        for name, make in IMPLEMENTATIONS.items():
            rows.append({"implementation": name, **sizes_row(n, make, seed=i)})
    recorded = [{"implementation": k, **recorded_row(m)} for k, m in IMPLEMENTATIONS.items()]
    machine = describe()
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(
        json.dumps(
            {"machine": machine, "commit": commit(), "rows": rows, "recorded": recorded}, indent=1
        )
        + "\n"
    )
    print(f"lazy-learning predict latency (median us), {machine}")
    cols = ("load_s", "fresh_b1_us", "cached_b1_us", "fresh_b66_us", "cached_b66_us")
    head = ("load s", "fresh b1", "cached b1", "fresh b66", "cached b66", "path b66", "reuse")
    print(f"{'points':>9} {'impl':>9} " + " ".join(f"{h:>10}" for h in head))
    for r in rows:
        cells = [r[c] for c in cols] + [r["path_b66_us"], r["path_reuse_fraction"]]
        print(f"{r['points']:>9} {r['implementation']:>9} " + " ".join(f"{c:>10}" for c in cells))
    for r in recorded:
        print(
            f"recorded batches of real simulations ({r['batches']}, mean {r['mean_batch']} "
            f"poses), {r['implementation']}: {r['replay_us']} us per predict as recorded, "
            f"{r['replay_cached_us']} us with every fit cached"
        )
    print(f"written: {RESULT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
