"""One schema for the surrogate's settings: presets, the job file's changes, the farm check."""

import dataclasses

import pytest

from coordinator.jobfile import SurrogateSpec, parse_job
from services.contract import DEFAULT, DEFAULT_PRESET, PRESETS, LazySettings, mismatch


def test_presets_and_changes():
    assert LazySettings.from_preset("paper") == LazySettings.paper()
    assert LazySettings.from_preset("guarded") == LazySettings.guarded() == DEFAULT
    assert DEFAULT_PRESET in PRESETS
    s = LazySettings.from_preset("paper", tol_force=150.0, k_max=30, statistic="rmse")
    assert (s.tolerances, s.k_min, s.k_max, s.statistic) == ((150.0, 0.2), 7, 30, "rmse")
    assert s.guard_leverage is None
    with pytest.raises(ValueError, match="preset must be one of"):
        LazySettings.from_preset("fast")
    with pytest.raises(ValueError, match="k_min <= k_max"):
        LazySettings.from_preset("guarded", k_min=25)


def test_the_job_files_defaults_are_the_learners():
    """Defaults are stated once (services.contract): an empty [surrogate] section asks for
    exactly the default learner, and every field the job file lets one change maps onto it."""
    assert SurrogateSpec().lazy_settings() == DEFAULT
    assert parse_job("").surrogate.lazy_settings() == DEFAULT
    job = parse_job('[surrogate]\npreset = "paper"\ntol_moment = 0.5\nk_min = 8')
    assert job.surrogate.lazy_settings() == LazySettings.from_preset(
        "paper", tol_moment=0.5, k_min=8
    )


def test_mismatch_names_the_job_field():
    base = DEFAULT
    assert mismatch(base, base) is None
    assert mismatch(base, dataclasses.replace(base, k_max=21)) == ("surrogate.k_max", 20, 21)
    assert mismatch(base, dataclasses.replace(base, tolerances=(200.0, 0.3)))[0] == (
        "surrogate.tol_moment"
    )
    name, job, farm = mismatch(base, LazySettings.paper())
    assert name == "surrogate.preset" and "guard_leverage=2.0" in job and "None" in farm
