"""The adaptive surrogate on analytic contact-like loads: accuracy, FE counts, determinism."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from services.contract import FEJob, FEResult, FESolveError
from surrogate.core import Surrogate, lookahead_candidates
from surrogate.lazy import LazyLearner, LazySettings
from surrogate.store import Store

BOUNDS = ((0.03, 0.11), (-0.6, 0.6))
K = 1000.0 / 0.008**1.5  # 1000 N at 8 mm of penetration (a soft heel pad)
HEEL, TOE, SOLE = -0.06, 0.15, 0.07


def corners(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    y, t = pose[:, 0], pose[:, 1]
    xh, yh = HEEL * np.cos(t) + SOLE * np.sin(t), y + HEEL * np.sin(t) - SOLE * np.cos(t)
    xt, yt = TOE * np.cos(t) + SOLE * np.sin(t), y + TOE * np.sin(t) - SOLE * np.cos(t)
    return xh, yh, xt, yt


def loads(pose: np.ndarray) -> np.ndarray:
    """Two penalty contacts (heel, toe): a kink at touch-down and steep 1.5-power growth."""
    xh, yh, xt, yt = corners(pose)
    fh, ft = K * np.maximum(0.0, -yh) ** 1.5, K * np.maximum(0.0, -yt) ** 1.5
    return np.column_stack([fh + ft, xh * fh + xt * ft, 1e3 * (fh + ft), 2e3 * np.maximum(fh, ft)])


def in_contact(pose: np.ndarray) -> np.ndarray:
    _, yh, _, yt = corners(pose)
    return np.minimum(yh, yt) < 0.0


class Counting:
    """Runner doing `loads` on a thread pool; counts solves."""

    def __init__(self, threads: int = 1) -> None:
        self.threads = threads
        self.jobs: list[FEJob] = []

    def __call__(self, jobs):
        self.jobs.extend(jobs)

        def one(job: FEJob):
            if job.pose[0] < 0.0:
                return FESolveError(job.pose, "NotConverged", "test")
            return FEResult(tuple(loads(np.array([job.pose]))[0]), 0.0, 3, f"t{self.threads}")

        with ThreadPoolExecutor(self.threads) as pool:
            return list(pool.map(one, jobs))


def trajectories(n_sims: int, steps: int, seed: int, spread: float = 1.0) -> np.ndarray:
    """Smooth random pose paths, float64[steps, n_sims, 2], in and out of contact."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, steps)[:, None]
    a = rng.uniform(0.5, 1.5, (3, n_sims)) * spread
    y = 0.075 + 0.005 * np.sin(2 * np.pi * (1.3 * t + a[0])) + 0.002 * np.sin(11 * t * a[1])
    th = 0.08 * np.sin(2 * np.pi * (0.7 * t + a[2])) * a[1]
    return np.stack([y, th], axis=-1)


def run(sur: Surrogate, path: np.ndarray, runner) -> tuple[np.ndarray, np.ndarray]:
    out, src = [], []
    for poses in path:
        r = sur.query(poses, runner)
        out.append(r.values)
        src.append(r.source)
    return np.array(out), np.array(src)


def true_hit_mse(settings: LazySettings, seed: int) -> tuple[np.ndarray, int, int]:
    sur = Surrogate(LazyLearner(settings, BOUNDS), in_contact)
    runner = Counting()
    path = trajectories(8, 600, seed=seed)
    got, src = run(sur, path, runner)
    true = loads(path.reshape(-1, 2)).reshape(got.shape)
    hit = src == "surrogate"
    assert (got[src == "exact"] == 0.0).all() and (src == "exact").any()
    assert (got[src == "fe"] == true[src == "fe"]).all()
    return np.mean((got - true)[hit][:, :2] ** 2, axis=0), len(runner.jobs), int(hit.sum())


def family(n: int, steps: int, seed: int) -> np.ndarray:
    """n smooth perturbations of one path (simulations of one optimisation), [steps, n, 2]."""
    rng = np.random.default_rng(seed)
    base = trajectories(1, steps, seed)[:, 0]
    t = np.linspace(0.0, 1.0, steps)[:, None, None]
    amp = rng.normal(0.0, 1.0, (1, n, 2)) * [1e-3, 1e-2]
    phase = rng.uniform(0.0, 2 * np.pi, (1, n, 2))
    return base[:, None, :] + amp * np.sin(2 * np.pi * t + phase)


@pytest.mark.parametrize("seed", [1, 2])
def test_true_error_within_tolerance_once_the_region_is_populated(seed: int) -> None:
    """32 lock-step simulations fill the database, then 8 new ones are checked against the truth:
    guarded, the true MSE of the hits is within both tolerances and FE runs on a few % of poses
    (the paper: 5 %); the paper preset extrapolates beside the paths and misses by far."""
    sims = family(40, 600, seed)
    out = {}
    for name in ("guarded", "paper"):
        settings = getattr(LazySettings, name)()
        sur = Surrogate(LazyLearner(settings, BOUNDS), in_contact)
        runner = Counting()
        run(sur, sims[:, :32], runner)
        warm = len(runner.jobs)
        got, src = run(sur, sims[:, 32:], runner)
        true = loads(sims[:, 32:].reshape(-1, 2)).reshape(got.shape)
        hit = src == "surrogate"
        contact = (src != "exact").sum()
        mse = np.mean((got - true)[hit][:, :2] ** 2, axis=0)
        out[name] = (mse, (len(runner.jobs) - warm) / contact)
        print(
            f"\nseed {seed} {name}: {warm} FE to fill, then FE on "
            f"{100 * out[name][1]:.1f} % of {contact} contact poses; true MSE of hits "
            f"force {mse[0]:.3g} N^2, moment {mse[1]:.3g} (N m)^2"
        )
    tol = np.asarray(LazySettings.guarded().tolerances)
    assert (out["guarded"][0] <= tol).all()
    assert out["guarded"][1] < 0.05
    assert (out["paper"][0] > 100 * tol).all()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_cold_start_error_within_tolerance(seed: int) -> None:
    """From an empty database, 8 unrelated paths: the true MSE of the hits is within both
    tolerances with the guarded preset. With the leverage guard alone the moment misses its
    tolerance (queries walk off the end of a fit whose neighbours all lie behind them, where
    PRESS sees no error); the distance guard closes that at a few more FE solves."""
    from dataclasses import replace

    guarded = LazySettings.guarded()
    mse, calls, hits = true_hit_mse(guarded, seed=seed)
    lev_mse, lev_calls, _ = true_hit_mse(replace(guarded, guard_distance=None), seed=seed)
    print(
        f"\ncold, seed {seed}: {calls} FE calls, {hits} hits, true MSE force {mse[0]:.3g}, "
        f"moment {mse[1]:.3g}; leverage guard alone: {lev_calls} FE, moment {lev_mse[1]:.3g}"
    )
    assert (mse <= np.asarray(guarded.tolerances)).all()
    assert lev_mse[1] > guarded.tolerances[1]
    assert hits > calls and calls < 1.5 * lev_calls


def test_rounds_solve_lock_step_batches_like_sequential_runs() -> None:
    """33 lock-step copies of a path (finite-difference perturbations): rounds cost about what
    33 simulations one after another cost, solving every miss of a batch at once far more."""
    base = trajectories(1, 150, seed=2)
    path = base + np.linspace(0.0, 2e-6, 33)[None, :, None]  # [steps, 33, 2]
    counts = {}
    for name, kwargs in (("rounds", {}), ("at_once", {"round_size": None, "separation": 0.0})):
        sur = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS), in_contact, **kwargs)
        runner = Counting()
        run(sur, path, runner)
        counts[name] = len(runner.jobs)
    sequential = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS), in_contact)
    runner = Counting()
    for sim in range(33):
        run(sequential, path[:, sim : sim + 1], runner)
    counts["sequential"] = len(runner.jobs)
    print(f"\nFE solves for 33 x 150 lock-step poses: {counts}")
    assert counts["rounds"] <= 2 * counts["sequential"]
    assert counts["at_once"] >= 5 * counts["rounds"]


def test_results_do_not_depend_on_worker_count() -> None:
    path = trajectories(6, 120, seed=3)
    answers = []
    for threads in (1, 2, 5):
        sur = Surrogate(LazyLearner(LazySettings.paper(), BOUNDS), in_contact, round_size=3)
        got, src = run(sur, path, Counting(threads))
        answers.append((got, src, sur.learner.poses, sur.learner.values))
    for other in answers[1:]:
        for a, b in zip(answers[0], other, strict=True):
            np.testing.assert_array_equal(a, b)


def test_store_is_written_and_a_restart_gives_the_same_answers(tmp_path) -> None:
    path = trajectories(4, 80, seed=4)
    table = Store(tmp_path / "db.sqlite").table("analytic")
    sur = Surrogate(LazyLearner(LazySettings.paper(), BOUNDS), in_contact, table)
    run(sur, path, Counting())
    assert len(table) == len(sur.learner) > 7
    again = Surrogate.from_table(
        LazyLearner(LazySettings.paper(), BOUNDS),
        in_contact,
        Store(tmp_path / "db.sqlite").table("analytic"),
    )
    probe = path[40] + 1e-6
    runner = Counting()
    a = sur.query(probe, runner)
    b = again.query(probe, runner)
    np.testing.assert_array_equal(a.values, b.values)
    assert a.source == b.source


def test_identical_pose_reuses_the_stored_point_and_no_contact_is_exact() -> None:
    sur = Surrogate(LazyLearner(LazySettings.paper(), BOUNDS), in_contact)
    runner = Counting()
    pose = np.array([[0.066, 0.05]])
    first = sur.query(pose, runner)
    second = sur.query(pose, runner)  # < k_min points: still a miss, but identical pose
    assert len(runner.jobs) == 1 and first.source == second.source == ["fe"]
    np.testing.assert_array_equal(first.values, second.values)
    air = sur.query(np.array([[0.2, 0.0]]), runner)
    assert air.source == ["exact"] and (air.values == 0).all() and len(sur.learner) == 1


def test_a_pose_an_ulp_from_a_stored_one_is_solved_once_then_reused() -> None:
    """Two stored poses an ulp apart normalise to one point, where the neighbour search returns
    the older: the newer, asked again, must still be found (a job stored a pose twice so)."""
    sur = Surrogate(LazyLearner(LazySettings.paper(), BOUNDS), in_contact)
    runner = Counting()
    p0 = np.array([[0.06568801, 0.00389209]])
    p1 = np.array([[p0[0, 0], np.nextafter(p0[0, 1], 1.0)]])  # foot_angle one ulp up
    assert (sur.learner.normalise(p0) == sur.learner.normalise(p1)).all()
    sur.query(p0, runner)
    sur.query(p1, runner)
    again = sur.query(p1, runner)
    assert len(runner.jobs) == 2 and len(sur.learner) == 2 and again.source == ["fe"]
    assert sur.counters.reused == 1
    assert sur.query(np.array([[-0.0 + p0[0, 0], 0.0]]), runner).source == ["fe"]
    assert sur.query(np.array([[p0[0, 0], -0.0]]), runner).source == ["fe"]
    assert len(runner.jobs) == 3 and sur.counters.reused == 2  # -0.0 and 0.0: one pose


def test_failed_solve_is_raised_after_storing_the_others() -> None:
    sur = Surrogate(LazyLearner(LazySettings.paper(), BOUNDS), lambda p: np.ones(len(p), bool))
    with pytest.raises(FESolveError, match="NotConverged"):
        sur.query(np.array([[0.06, 0.0], [-0.01, 0.0], [0.05, 0.1]]), Counting())
    assert len(sur.learner) == 2


def test_duplicate_poses_get_the_answer_of_each_copy() -> None:
    sims = family(6, 200, seed=5)
    a = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS), in_contact)
    b = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS), in_contact)
    for poses in sims:
        both_feet = np.repeat(poses, 2, axis=0)  # rows 2 i, 2 i + 1: the same pose
        ra, rb = a.query(both_feet, Counting()), b.query(poses, Counting())
        np.testing.assert_array_equal(ra.values[::2], rb.values)
        np.testing.assert_array_equal(ra.values[1::2], rb.values)
        assert ra.source[::2] == rb.source == ra.source[1::2]
    assert a.counters.poses == 2 * b.counters.poses and a.counters.solves == b.counters.solves


def ahead_of(path: np.ndarray, lookahead: int, spacing: float = 0.006) -> np.ndarray:
    """Lookahead candidates [steps, n, L, 2] along each pose's finite-difference rate."""
    rate = np.gradient(path, axis=0)
    learner = LazyLearner(LazySettings.guarded(), BOUNDS)
    return np.stack(
        [
            lookahead_candidates(learner, p, r, lookahead, spacing)
            for p, r in zip(path, rate, strict=True)
        ]
    )


def run_ahead(sur: Surrogate, path: np.ndarray, runner, lookahead: int):
    ahead = ahead_of(path, lookahead)
    results = [sur.query(poses, runner, ahead[i]) for i, poses in enumerate(path)]
    return np.array([r.values for r in results]), results


def test_lookahead_fills_rounds_and_saves_rounds():
    """Lock-step simulations miss as one cluster; lookahead solves that many more poses per
    round along the path, so the same path needs fewer rounds, and most lookahead points serve
    a later hit as its nearest point."""
    path = trajectories(1, 400, seed=3).repeat(4, axis=1)  # 4 sims in lock step
    path[:, 1:] += 1e-7 * np.arange(1, 4)[:, None]  # the finite-difference perturbations
    rounds, solves = {}, {}
    for lookahead in (0, 1):
        sur = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS), in_contact)
        _, results = run_ahead(sur, path, Counting(), lookahead)
        rounds[lookahead] = sum(r.rounds for r in results)
        solves[lookahead] = sur.counters.solves
        if lookahead:
            added = np.concatenate([r.ahead_points for r in results])
            assert sur.counters.ahead_solves == len(added) > 0.3 * rounds[1]
            used = {int(i) for r in results for i in r.nearest if i >= 0}
            assert len(set(added.tolist()) - used) < 0.4 * len(added)
    assert rounds[1] < 0.6 * rounds[0] and solves[1] < 1.1 * solves[0]


def test_lookahead_same_answers_for_any_worker_count_and_skips_what_it_must():
    """Round composition, lookahead included, is a function of the query and the database: 1 and
    8 threads give identical answers and databases. Candidates outside `admissible`, off the
    ground, or that the database already answers are not solved; a failed lookahead solve is
    dropped without failing the query."""
    path = trajectories(3, 300, seed=5)
    outs = []
    for threads in (1, 8):
        sur = Surrogate(
            LazyLearner(LazySettings.guarded(), BOUNDS),
            in_contact,
            admissible=lambda p: p[:, 1] < 0.05,  # a made-up envelope edge in foot_angle
        )
        runner = Counting(threads)
        values, _ = run_ahead(sur, path, runner, 4)
        outs.append((values, sur.learner.poses, sur.learner.values))
        solved = np.array([j.pose for j in runner.jobs])
        ahead = np.asarray(sur.learner.poses_at(np.arange(len(sur.learner))))
        assert len(solved) == len(ahead)  # every solve became a point (none failed here)
    for a, b in zip(outs[0], outs[1], strict=True):
        np.testing.assert_array_equal(a, b)

    # inadmissible candidates are never solved; misses themselves always are
    sur = Surrogate(
        LazyLearner(LazySettings.guarded(), BOUNDS), in_contact, admissible=lambda p: p[:, 0] > 9
    )
    runner = Counting()
    _, results = run_ahead(sur, path, runner, 4)
    asked = {tuple(p) for p in path.reshape(-1, 2)}
    assert sur.counters.ahead_solves == 0 and all(j.pose in asked for j in runner.jobs)

    # a failing lookahead solve (negative talus height in Counting) is dropped
    sur = Surrogate(LazyLearner(LazySettings.guarded(), BOUNDS), lambda p: np.ones(len(p), bool))
    poses = np.array([[0.07, 0.0]])
    ahead = np.array([[[0.07, 0.0], [-0.01, 0.0], [0.071, 0.01]]])
    r = sur.query(poses, Counting(), ahead)
    assert r.source == ["fe"] and len(r.ahead_points) == 1  # [0.07, 0] is the miss itself
    assert sur.counters.ahead_failed == 1
    np.testing.assert_array_equal(sur.learner.poses, [[0.07, 0.0], [0.071, 0.01]])

    with pytest.raises(ValueError, match="ahead must be"):
        sur.query(poses, Counting(), ahead[0])


def test_lookahead_candidates_step_along_the_rate_in_normalised_l1():
    learner = LazyLearner(LazySettings.guarded(), BOUNDS)
    poses = np.array([[0.07, 0.1], [0.08, 0.0]])
    rates = np.array([[-0.02, 0.3], [0.0, 0.0]])  # m/s, rad/s; the second at rest
    cand = lookahead_candidates(learner, poses, rates, 3, 0.006)
    assert cand.shape == (2, 3, 2)
    steps = np.abs(learner.normalise(cand[0]) - learner.normalise(poses[0])).sum(axis=1)
    np.testing.assert_allclose(steps, [0.006, 0.012, 0.018], rtol=1e-12)
    moved = cand[0] - poses[0]
    np.testing.assert_allclose(moved / np.linalg.norm(moved, axis=1)[:, None],
                               np.tile(rates[0] / np.linalg.norm(rates[0]), (3, 1)))  # fmt: skip
    np.testing.assert_array_equal(cand[1], np.tile(poses[1], (3, 1)))
