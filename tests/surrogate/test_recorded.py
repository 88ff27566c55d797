"""The compiled predict against the numpy reference (lazy_reference.py) on predict batches
recorded from real simulations (benchmarks/record_predict_batches.py: 33 lock-step jump
simulations per pass on the coarse FE foot behind an in-process Surrogate, 6 passes).

Each batch is replayed on the database as it was when the batch was asked (its first n_db
points). Decisions (need_fe), chosen k, nearest point and which fits are valid must be
identical. The two implementations sum in different orders (einsum, matmul and LAPACK vs scalar
loops), so a fit moves by a few ulps times the condition number of its normal matrix. Values and
the root of MSE_LOO (the RMS of leave-one-out residuals, linear in the outputs like the values)
must agree to TOL times the output's magnitude in the batch; measured: 1.2e-12 and 8.5e-12.
MSE_LOO itself is compared relatively only where it is above round-off (many fits of the FE
loads are exact to ~1e-10 of the load, MSE ~1e-15 N^2, where its relative error means nothing).
"""

from pathlib import Path

import numpy as np
import pytest

from surrogate.lazy import LazyLearner, LazySettings
from tests.surrogate import lazy_reference as reference

DATA = Path(__file__).parent / "data" / "recorded_batches.npz"
TOL = 1e-10


def recorded():
    with np.load(DATA) as f:
        return {k: f[k] for k in f.files}


def replay(make, data):
    """Predictions of every recorded batch by a learner from make(bounds), grown in order."""
    learner = make(tuple(map(tuple, data["bounds"])))
    out = []
    for b, n_db in enumerate(data["n_db"]):
        if n_db > len(learner):
            learner.add(
                data["db_poses"][len(learner) : n_db], data["db_values"][len(learner) : n_db]
            )
        out.append(learner.predict(data["poses"][data["offsets"][b] : data["offsets"][b + 1]]))
    return out, learner


def assert_same(new, old, tol=TOL):
    for b, (a, r) in enumerate(zip(new, old, strict=True)):
        for name in ("need_fe", "nearest", "k"):
            np.testing.assert_array_equal(getattr(a, name), getattr(r, name), f"batch {b}, {name}")
        valid = np.isfinite(r.loo_mse)
        np.testing.assert_array_equal(np.isfinite(a.loo_mse), valid, err_msg=f"batch {b}")
        np.testing.assert_array_equal(np.isnan(a.values), np.isnan(r.values), f"batch {b}")
        scale = np.abs(r.values).max(axis=0, initial=0.0, where=valid)
        scale = np.where(scale > 0, scale, 1.0)
        for what, x, y in (
            ("values", a.values, r.values),
            ("rms loo", np.sqrt(a.loo_mse), np.sqrt(r.loo_mse)),
        ):
            err = np.abs(x[valid] - y[valid]) / np.broadcast_to(scale, x.shape)[valid]
            assert (err <= tol).all(), f"batch {b}: {what} off by {err.max():.2e} of the scale"
        above = valid & (r.loo_mse > (1e-6 * scale) ** 2)
        rtol = max(1e-6, 1e3 * tol)
        np.testing.assert_allclose(a.loo_mse[above], r.loo_mse[above], rtol=rtol, atol=0)


SETTINGS = {
    "guarded": LazySettings.guarded(),
    "paper": LazySettings.paper(),
    "rmse": LazySettings(statistic="rmse", tolerances=(14.0, 0.45), guard_leverage=2.0),
}


@pytest.mark.parametrize("name", list(SETTINGS))
def test_compiled_predict_equals_the_numpy_reference_on_recorded_batches(name):
    data = recorded()
    s = SETTINGS[name]
    new, learner = replay(lambda b: LazyLearner(s, b), data)
    old, _ = replay(lambda b: reference.LazyLearner(s, b), data)
    assert_same(new, old)
    assert learner.stats.reused > learner.stats.computed  # the cache was exercised


def test_refitting_every_query_gives_the_cached_answers_bit_for_bit():
    data = recorded()
    s = LazySettings.guarded()
    cached, _ = replay(lambda b: LazyLearner(s, b), data)
    refit, learner = replay(lambda b: LazyLearner(s, b, reuse_fits=False), data)
    assert learner.stats.reused == 0
    for a, b in zip(cached, refit, strict=True):
        for name in ("values", "loo_mse", "k", "need_fe", "nearest"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


# settings and tolerance: the 6x6 normal matrices of quadratic fits (s^4 terms over
# neighbourhoods ~1e-2 wide) are conditioned ~1e8 worse than the plane's
MODELS = {
    "quadratic": (LazySettings(model="quadratic", k_min=8, k_max=20, guard_leverage=2.0), 1e-6),
    "ridge": (LazySettings(ridge=1e-6, guard_distance=0.05), TOL),
    "quadratic ridge": (LazySettings(model="quadratic", k_min=8, ridge=1e-6), 1e-6),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_other_models_equal_the_numpy_reference(name):
    """Quadratic and ridge fits (no recorded job uses them) on a database of interior points
    and a clamp line, queried on the line, beside it and inside, as a growing database."""
    rng = np.random.default_rng(12)
    line = np.column_stack([rng.uniform(0, 0.1, 300), np.full(300, -0.4)])
    inside = np.column_stack([rng.uniform(0, 0.1, 300), rng.uniform(-0.4, 0.5, 300)])
    db = rng.permutation(np.vstack([line, inside]))
    y, t = db[:, 0], db[:, 1]
    # no output a polynomial of the models' degree, on the line either: else MSE_LOO is
    # round-off for every k and the chosen k is decided by the last bits of the arithmetic
    values = np.column_stack(
        [
            1e3 * np.sin(30 * y) + 50 * t,
            3 * np.sin(3 * t) + np.sin(20 * y),
            1e4 * np.exp(9 * y),
            np.cos(t) + np.cos(15 * y),
        ]
    )
    data = {"bounds": np.array([[0.0, 0.1], [-0.5, 0.5]]), "db_poses": db, "db_values": values}
    batches = []
    for n_db in range(20, 601, 20):
        on = np.column_stack([rng.uniform(0, 0.1, 6), np.full(6, -0.4)])
        batches.append((n_db, np.vstack([on, on + [0.0, 1e-4], inside[rng.integers(0, 300, 6)]])))
    data["n_db"] = np.array([n for n, _ in batches])
    data["poses"] = np.vstack([q for _, q in batches])
    data["offsets"] = np.concatenate([[0], np.cumsum([len(q) for _, q in batches])])
    s, tol = MODELS[name]
    new, _ = replay(lambda b: LazyLearner(s, b), data)
    old, _ = replay(lambda b: reference.LazyLearner(s, b), data)
    assert_same(new, old, tol)
    assert any((~p.need_fe).any() for p in new) and any(p.need_fe.any() for p in new)
