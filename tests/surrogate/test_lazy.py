"""Lazy learning: PRESS against brute-force refits, k selection, gating, cache exactness."""

import numpy as np
import pytest

import surrogate.lazy as lazy
from surrogate.lazy import LazyLearner, LazySettings, fit_neighbourhoods
from tests.surrogate import lazy_reference as reference

BOUNDS = ((0.0, 0.1), (-0.5, 0.5))


def loo_refit_mse(x: np.ndarray, y: np.ndarray, q: np.ndarray, ridge: float = 0.0) -> float:
    """Brute force: refit without point i, predict it, average the squared errors."""
    z = np.column_stack([np.ones(len(x)), x - q])
    errs = []
    for i in range(len(x)):
        keep = np.arange(len(x)) != i
        a = z[keep].T @ z[keep] + ridge * np.eye(3)
        theta = np.linalg.solve(a, z[keep].T @ y[keep])
        errs.append(y[i] - z[i] @ theta)
    return float(np.mean(np.square(errs)))


def random_neighbourhoods(n: int, m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.random((n, m, 2)) * 0.1
    y = np.stack(
        [
            np.sin(9 * x[..., 0]) + x[..., 1] ** 2 + 0.01 * rng.standard_normal((n, m))
            for _ in range(4)
        ],
        axis=-1,
    )
    return x, y


@pytest.mark.parametrize("k", [7, 11, 20])
def test_press_equals_brute_force_loo_for_each_k(k: int) -> None:
    x, y = random_neighbourhoods(5, k, seed=k)
    q = x[:, 0] + 0.003
    settings = LazySettings(k_min=k, k_max=k)
    coef, mse, kk, _ = fit_neighbourhoods(x, y, x[:, 0], settings)
    assert (kk == k).all()
    for j in range(5):
        for o in range(4):
            ref = loo_refit_mse(x[j], y[j, :, o], q[j])
            assert mse[j, o] == pytest.approx(ref, rel=1e-10, abs=1e-14)
            # centred elsewhere, the same plane: prediction at q agrees
            theta = np.linalg.lstsq(np.column_stack([np.ones(k), x[j] - q[j]]), y[j, :, o])[0]
            pred = coef[j, 0, o] + coef[j, 1:, o] @ (q[j] - x[j, 0])
            assert pred == pytest.approx(theta[0], rel=1e-10, abs=1e-12)


def test_k_selection_is_the_brute_force_argmin() -> None:
    x, y = random_neighbourhoods(6, 20, seed=3)
    _, mse, k, _ = fit_neighbourhoods(x, y, x[:, 0], LazySettings.paper())
    for j in range(6):
        for o in range(4):
            per_k = [loo_refit_mse(x[j, :kk], y[j, :kk, o], x[j, 0]) for kk in range(7, 21)]
            assert k[j, o] == 7 + int(np.argmin(per_k))
            assert mse[j, o] == pytest.approx(min(per_k), rel=1e-10)


def test_known_k_on_designed_surfaces() -> None:
    rng = np.random.default_rng(5)
    x = rng.random((1, 20, 2))
    plane = 3.0 + 2.0 * x[0, :, 0] - x[0, :, 1]
    # output 0: the 12 nearest lie exactly on y = 0, the rest far off -> MSE 0 for k <= 12, tie -> 7
    y0 = np.where(np.arange(20) < 12, 0.0, 5.0)
    # output 1: the first 7 carry alternating errors, the 13 beyond lie on the plane -> k = 20
    y1 = plane + np.where(np.arange(20) < 7, 0.3 * (-1.0) ** np.arange(20), 0.0)
    y = np.stack([y0, y1, plane, plane], axis=-1)[None]
    _, mse, k, _ = fit_neighbourhoods(x, y, x[:, 0], LazySettings.paper())
    assert k[0, 0] == 7 and mse[0, 0] == 0.0
    assert k[0, 1] == 20
    assert mse[0, 2] < 1e-25  # an exact plane


def loo_line_mse(s: np.ndarray, y: np.ndarray, degree: int) -> float:
    """Brute force along a line: refit the polynomial in s without point i, predict it."""
    z = np.vander(s, degree + 1, increasing=True)
    errs = []
    for i in range(len(s)):
        keep = np.arange(len(s)) != i
        theta = np.linalg.lstsq(z[keep], y[keep], rcond=None)[0]
        errs.append(y[i] - z[i] @ theta)
    return float(np.mean(np.square(errs)))


def on_a_line(n: int, m: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n sets of m points on sloped lines through [0, 1]^2 (s: offset along from the first)."""
    rng = np.random.default_rng(seed)
    origin = rng.random((n, 1, 2))
    angle = rng.uniform(-np.pi, np.pi, (n, 1))
    s = rng.uniform(-0.05, 0.05, (n, m))
    s -= s[:, :1]
    x = origin + s[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    return x, s, rng.random((n, 2))


def test_collinear_neighbours_of_a_query_on_their_line_fit_the_line_exactly() -> None:
    x, s, c = on_a_line(3, 10, seed=1)
    y = np.repeat((c[:, :1] + c[:, 1:] * s)[..., None], 4, axis=-1)  # linear along the line
    q = x[:, 0] + 0.0123 * (x[:, 1] - x[:, 0]) / np.abs(s[:, 1:2])  # on the line, s_q = 0.0123
    along = lazy.shared_line(x[:, :7], q)
    assert (np.abs(along).sum(axis=1) > 0).all()
    settings = LazySettings(k_min=7, k_max=10)
    coef, mse, k, _ = fit_neighbourhoods(x, y, x[:, 0], settings, along)
    dq = q - x[:, 0]
    pred = coef[:, 0] + np.einsum("ni,nio->no", dq, coef[:, 1:])
    s_q = np.sign(s[:, 1]) * 0.0123
    np.testing.assert_allclose(pred, np.repeat((c[:, 0] + c[:, 1] * s_q)[:, None], 4, 1), 1e-12)
    assert (mse < 1e-28).all() and (k >= 7).all()


@pytest.mark.parametrize(("model", "degree"), [("linear", 1), ("quadratic", 2)])
def test_press_along_a_line_equals_brute_force_loo(model: str, degree: int) -> None:
    x, s, _ = on_a_line(4, 20, seed=2)
    # none of them a polynomial of the model's degree along the line
    y = np.stack([np.sin(40 * s), np.cos(25 * s), np.exp(30 * s), s**3], axis=-1)
    q = x[:, 0]
    settings = LazySettings(k_min=8, k_max=20, model=model)
    _, mse, k, inverse = fit_neighbourhoods(x, y, q, settings, lazy.shared_line(x[:, :8], q))
    for j in range(4):
        for o in range(4):
            per_k = [loo_line_mse(s[j, :kk], y[j, :kk, o], degree) for kk in range(8, 21)]
            assert k[j, o] == 8 + int(np.argmin(per_k))
            assert mse[j, o] == pytest.approx(min(per_k), rel=1e-8)
            # leverage of a point on the line, z' inverse z = r'(R'R)^-1 r along it
            kk = k[j, o]
            r = np.vander(s[j, :kk], degree + 1, increasing=True)
            zq = reference._regressors(x[j, 5] - q[j], model)
            h = zq @ inverse[j, o] @ zq
            assert h == pytest.approx(r[5] @ np.linalg.solve(r.T @ r, r[5]), rel=1e-8)


def test_collinear_neighbours_of_a_query_off_their_line_give_infinite_error() -> None:
    x = np.zeros((2, 10, 2))
    x[:, :, 0] = np.linspace(0, 1, 10)  # all on a line: the slope across it is unknown
    y = np.repeat(x[..., :1], 4, axis=-1)
    q = np.array([[0.5, 0.0], [0.5, 1e-5]])  # on, and beside by 1e-5 of the extent 6/9
    along = lazy.shared_line(x[:, :7], q)
    np.testing.assert_array_equal(along, [[1.0, 0.0], [0.0, 0.0]])
    settings = LazySettings(k_min=7, k_max=10)
    _, mse, _, _ = fit_neighbourhoods(x, y, x[:, 0], settings, along)
    assert (mse[0] < 1e-28).all() and np.isinf(mse[1]).all()
    _, mse, _, _ = fit_neighbourhoods(x, y, x[:, 0], settings)  # the paper's rule
    assert np.isinf(mse).all()


def test_two_parallel_lines_stay_invalid_for_the_quadratic_model() -> None:
    x = np.zeros((1, 10, 2))
    x[0, :, 0] = np.arange(10) / 10
    x[0, 7:, 1] = 0.1  # 7 on one line and 3 on a parallel one: a conic, not a line
    y = np.repeat(x[..., :1] ** 2 + 5 * x[..., 1:], 4, axis=-1)
    along = np.array([[1.0, 0.0]])  # a query on the line of the 7 nearest
    for k, finite in ((7, True), (10, False)):  # 6x6 singular at both, collinear at 7 only
        s = LazySettings(k_min=k, k_max=k, model="quadratic")
        mse = fit_neighbourhoods(x[:, :k], y[:, :k], x[:, 0], s, along).mse
        assert np.isfinite(mse).all() == finite and (mse < 1e-26).all() == finite


def test_non_collinear_fits_are_bit_identical_with_the_line_extension() -> None:
    plane_x, plane_y = random_neighbourhoods(6, 20, seed=4)
    line_x, _, _ = on_a_line(3, 20, seed=5)
    x = np.concatenate([plane_x, line_x])
    y = np.concatenate([plane_y, plane_y[:3]])
    # a query on each line, and "on" flags for the planes too (their fits must not change)
    along = np.concatenate([np.tile([[0.6, 0.8]], (6, 1)), lazy.shared_line(line_x, line_x[:, 0])])
    for model in ("linear", "quadratic"):
        s = LazySettings(model=model, k_min=8)
        new = fit_neighbourhoods(x, y, x[:, 0], s, along)
        old = fit_neighbourhoods(x, y, x[:, 0], s)
        for a, b in zip(new, old, strict=True):
            np.testing.assert_array_equal(a[:6], b[:6])
        assert np.isinf(old.mse[6:]).all() and np.isfinite(new.mse[6:]).all()


def test_ridge_matches_ridge_normal_equations_centred_on_query() -> None:
    x, y = random_neighbourhoods(3, 9, seed=8)
    q = x[:, 0] + 0.01
    s = LazySettings(k_min=9, k_max=9, ridge=1e-3)
    coef, mse, _, _ = fit_neighbourhoods(x, y, q, s)
    for j in range(3):
        z = np.column_stack([np.ones(9), x[j] - q[j]])
        theta = np.linalg.solve(z.T @ z + 1e-3 * np.eye(3), z.T @ y[j])
        np.testing.assert_allclose(coef[j], theta, rtol=1e-10)
        for o in range(4):
            assert mse[j, o] == pytest.approx(loo_refit_mse(x[j], y[j, :, o], q[j], 1e-3), rel=1e-9)


def smooth_field(p: np.ndarray) -> np.ndarray:
    y, t = p[:, 0], p[:, 1]
    return np.column_stack([1000 * y + 50 * t, 3 * t - 20 * y, 1e4 * y, 1e4 * t])


def filled(n: int = 400, settings: LazySettings | None = None, seed: int = 0) -> LazyLearner:
    rng = np.random.default_rng(seed)
    learner = LazyLearner(settings or LazySettings.paper(), BOUNDS)
    p = np.column_stack([rng.uniform(0, 0.1, n), rng.uniform(-0.5, 0.5, n)])
    learner.add(p, smooth_field(p))
    return learner


def test_fewer_than_k_min_points_need_fe() -> None:
    learner = filled(6)
    pred = learner.predict(np.array([[0.05, 0.0], [0.02, 0.1]]))
    assert pred.need_fe.all() and np.isnan(pred.values).all()
    learner.add(np.array([[0.03, 0.2]]), smooth_field(np.array([[0.03, 0.2]])))
    assert not learner.predict(np.array([[0.05, 0.0]])).need_fe.any()  # planar data, 7 points


def test_linear_field_is_reproduced_and_accepted() -> None:
    learner = filled()
    q = np.array([[0.031, 0.12], [0.077, -0.3]])
    pred = learner.predict(q)
    np.testing.assert_allclose(pred.values, smooth_field(q), rtol=1e-9, atol=1e-9)
    assert not pred.need_fe.any()


def test_gate_uses_force_and_moment_only_and_statistic() -> None:
    learner = filled()
    q = np.array([[0.05, 0.05]])
    mse = learner.predict(q).loo_mse
    assert (mse[0, :2] < 1e-12).all()
    # a tolerance between MSE and RMSE separates the two statistics
    rng = np.random.default_rng(2)
    noisy = LazyLearner(LazySettings(tolerances=(1.0, 1.0)), BOUNDS)
    p = np.column_stack([rng.uniform(0, 0.1, 300), rng.uniform(-0.5, 0.5, 300)])
    noisy.add(p, smooth_field(p) + rng.normal(0, 0.5, (300, 4)) * [1, 1, 1e6, 1e6])
    pr = noisy.predict(q)
    assert (pr.loo_mse[0, :2] < 1.0).all() and not pr.need_fe[0]  # pressure noise ignored
    tight = LazyLearner(
        LazySettings(tolerances=(pr.loo_mse[0, 0] * 1.01, 1.0), statistic="rmse"), BOUNDS
    )
    tight.add(p, noisy.values)
    assert tight.predict(q).need_fe[0] == (np.sqrt(pr.loo_mse[0, 0]) > pr.loo_mse[0, 0] * 1.01)


def test_cache_reuse_is_bit_identical_and_counted() -> None:
    learner = filled()
    q = np.array([[0.04, 0.1], [0.041, 0.1001], [0.06, -0.2]])
    first = learner.predict(q)
    computed = learner.stats.computed
    second = learner.predict(q + 1e-9)  # same neighbour sets, different query positions
    assert learner.stats.computed == computed and learner.stats.reused >= 3
    np.testing.assert_array_equal(second.loo_mse, first.loo_mse)
    # along a path with inserts, cached answers equal refitting every query, bit for bit
    refit = LazyLearner(learner.settings, BOUNDS, reuse_fits=False)
    refit.add(learner.poses, learner.values)
    rng = np.random.default_rng(11)
    for step in range(60):
        path = q + step * np.array([2e-5, 3e-4])
        a, b = learner.predict(path), refit.predict(path)
        for name in ("values", "loo_mse", "k", "need_fe"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        if step % 10 == 9:
            new = path + rng.normal(0, 1e-4, path.shape)
            learner.add(new, smooth_field(new))
            refit.add(new, smooth_field(new))
    assert learner.stats.reused > learner.stats.computed


def test_a_full_cache_starts_afresh_and_keeps_answering(monkeypatch) -> None:
    """When the fit cache fills mid-batch, keys of that batch cached before are refitted too
    (a full job once died with KeyError here); answers stay those of refitting (to the last
    bit or so: a set fitted inside a batch of another size may round differently)."""
    import surrogate.lazy as lazy

    monkeypatch.setattr(lazy, "_MAX_CACHE", 5)
    learner = filled()
    refit = LazyLearner(learner.settings, BOUNDS, reuse_fits=False)
    refit.add(learner.poses, learner.values)
    rng = np.random.default_rng(3)
    old = np.array([[0.04, 0.1], [0.06, -0.2]])
    for _ in range(8):  # each batch: two poses seen before plus up to four new sets
        batch = np.vstack([old, rng.uniform([0.02, -0.4], [0.08, 0.4], (4, 2))])
        a, b = learner.predict(batch), refit.predict(batch)
        np.testing.assert_allclose(a.values, b.values, rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(a.loo_mse, b.loo_mse, rtol=1e-12)
        np.testing.assert_array_equal(a.need_fe, b.need_fe)
    assert len(learner._cache) <= 5 + 6


def test_query_centred_fit_gives_the_same_prediction() -> None:
    learner = filled(settings=LazySettings(tolerances=(1e9, 1e9)))
    rng = np.random.default_rng(4)
    q = np.column_stack([rng.uniform(0, 0.1, 20), rng.uniform(-0.5, 0.5, 20)])
    values = np.column_stack(
        [np.sin(40 * learner.poses[:, 0]), learner.poses[:, 1] ** 3, learner.poses]
    )
    curved = LazyLearner(learner.settings, BOUNDS)
    curved.add(learner.poses, values)
    pred = curved.predict(q)
    idx, _ = curved._index.query(curved.normalise(q), 20)
    x = curved._index.points[idx]
    coef, mse, k, _ = fit_neighbourhoods(x, values[idx], curved.normalise(q), curved.settings)
    np.testing.assert_allclose(pred.values, coef[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pred.loo_mse, mse, rtol=1e-6, atol=1e-20)


def test_extrapolation_is_accepted_in_paper_mode_and_caught_by_the_guard() -> None:
    rng = np.random.default_rng(6)
    p = np.column_stack([rng.uniform(0, 0.05, 400), rng.uniform(-0.5, 0.5, 400)])
    kink = np.column_stack([1e5 * np.maximum(0.0, p[:, 0] - 0.05), p[:, 1], p[:, 0], p[:, 0]])
    q = np.array([[0.08, 0.0]])  # far beyond the data, where the function bends
    paper = LazyLearner(LazySettings.paper(), BOUNDS)
    paper.add(p, kink)
    assert not paper.predict(q).need_fe[0]  # LOO cannot see extrapolation (docs/surrogate.md)
    guarded = LazyLearner(LazySettings(guard_distance=0.05), BOUNDS)
    guarded.add(p, kink)
    assert guarded.predict(q).need_fe[0]


def test_bad_input_is_named() -> None:
    learner = filled(20)
    with pytest.raises(ValueError, match="NaN"):
        learner.predict(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="k_min"):
        LazySettings(k_min=3)
    with pytest.raises(ValueError, match="bounds"):
        LazyLearner(LazySettings.paper(), ((0.1, 0.0), (0, 1)))


def test_quadratic_model_reproduces_a_quadratic() -> None:
    s = LazySettings(model="quadratic", k_min=8, k_max=20)
    rng = np.random.default_rng(9)
    learner = LazyLearner(s, BOUNDS)
    p = np.column_stack([rng.uniform(0, 0.1, 300), rng.uniform(-0.5, 0.5, 300)])
    u = learner.normalise(p)
    quad = 1 + u[:, 0] ** 2 - 3 * u[:, 0] * u[:, 1] + 2 * u[:, 1] ** 2
    learner.add(p, np.column_stack([quad] * 4))
    q = np.array([[0.05, 0.1]])
    uq = learner.normalise(q)[0]
    expect = 1 + uq[0] ** 2 - 3 * uq[0] * uq[1] + 2 * uq[1] ** 2
    assert learner.predict(q).values[0, 0] == pytest.approx(expect, rel=1e-9)


def curved_field(p: np.ndarray) -> np.ndarray:
    y, t = p[:, 0], p[:, 1]
    return np.column_stack([1e3 * np.sin(30 * y) + 50 * t, 3 * t**2 - 20 * y, 1e4 * y, 1e4 * t])


def edge_database(line: np.ndarray, interior: int = 0, seed: int = 0, **settings) -> LazyLearner:
    """Points of `line` (poses on an envelope edge) plus `interior` random ones above it."""
    rng = np.random.default_rng(seed)
    inside = np.column_stack([rng.uniform(0, 0.1, interior), rng.uniform(-0.3, 0.5, interior)])
    learner = LazyLearner(LazySettings(**settings), BOUNDS)
    p = np.vstack([line, inside])
    learner.add(p, curved_field(p))
    return learner


def test_queries_on_the_clamp_line_are_answered_from_the_database(monkeypatch) -> None:
    """foot_angle clipped to -0.4 rad: talus heights on that line, above it the interior."""
    rng = np.random.default_rng(7)
    line = np.column_stack([rng.uniform(0, 0.1, 200), np.full(200, -0.4)])
    learner = edge_database(line, interior=300)
    q = np.array([[0.0503, -0.4], [0.0711, -0.4]])
    pred = learner.predict(q)
    assert not pred.need_fe.any()
    assert (pred.loo_mse[:, :2] < [[5.0, 1e-20]]).all()
    # force: a line through a sine, within its PRESS estimate
    np.testing.assert_allclose(pred.values, curved_field(q), rtol=1e-3, atol=5.0)
    off = np.array([[0.0503, -0.399]])  # 1 mrad inside the envelope, neighbours on the line
    # the paper's rule (no fits along lines), on the numpy reference
    monkeypatch.setattr(reference, "shared_line", lambda x, q: np.zeros_like(q))
    paper = reference.LazyLearner(learner.settings, BOUNDS)
    paper.add(learner.poses, learner.values)
    assert paper.predict(q).need_fe.all()
    old, new = paper.predict(off), learner.predict(off)  # off the line: the paper's answer
    np.testing.assert_array_equal(new.k, old.k)
    np.testing.assert_array_equal(new.need_fe, old.need_fe)
    np.testing.assert_allclose(new.values, old.values, rtol=1e-10)
    np.testing.assert_allclose(new.loo_mse, old.loo_mse, rtol=1e-8)


def test_queries_on_a_sloped_edge_match_brute_force_and_off_it_need_fe() -> None:
    """Talus height lifted to lowest(theta) = 0.05 + 0.04 theta [m] (one linear segment)."""
    theta = np.random.default_rng(8).uniform(-0.5, 0.2, 150)
    learner = edge_database(np.column_stack([0.05 + 0.04 * theta, theta]), guard_leverage=2.0)
    t = np.array([0.0123, 0.45])  # inside the data's range and 0.25 rad beyond its end
    q = np.column_stack([0.05 + 0.04 * t, t])
    pred = learner.predict(np.vstack([q, q[:1] + [1e-4, 0.0]]))  # + 0.1 mm beside the edge
    assert pred.need_fe.tolist() == [False, True, True]  # the last two: h_q, off the line
    assert np.isinf(pred.loo_mse[2]).all() and np.isfinite(pred.loo_mse[:2]).all()
    u = learner.normalise(learner.poses) - learner.normalise(q[:1])
    order = np.argsort(np.abs(u).sum(axis=1), kind="stable")
    for o in range(4):
        near = order[: pred.k[0, o]]
        expect = loo_line_mse(theta[near], learner.values[near, o], 1)
        assert pred.loo_mse[0, o] == pytest.approx(expect, rel=1e-8)
    # a query beside q by 0.01 mm has the same neighbours but is off their line: fitted apart
    beside = q[:1] + [1e-5, 0.0]
    idx, _ = learner._index.query(learner.normalise(np.vstack([q[:1], beside])), 20)
    np.testing.assert_array_equal(idx[0], idx[1])
    assert np.isfinite(learner.predict(q[:1]).loo_mse).all()
    assert np.isinf(learner.predict(beside).loo_mse).all()  # not the cached on-line fit
    refit = LazyLearner(learner.settings, BOUNDS, reuse_fits=False)
    refit.add(learner.poses, learner.values)
    batch = np.vstack([q[:1], beside, q[:1] + [0.0, 1e-9]])
    a, b = learner.predict(batch), refit.predict(batch)
    for name in ("values", "loo_mse", "k", "need_fe"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
