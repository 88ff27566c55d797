"""Job files: defaults are the paper's problem; every wrong field is named in the error."""

from pathlib import Path

import pytest

from coordinator.jobfile import JobFileError, job_from_dict, load_job, parse_job

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_empty_file_is_the_papers_problem():
    job = parse_job("")
    assert job.excitation.nodes == (0.09, 0.18, 0.225, 0.27)
    assert job.excitation.n_parameters == 32
    assert job.excitation.initial == (0.5,) * 32
    assert (job.excitation.lower, job.excitation.upper) == (0.01, 1.0)
    assert job.sqp.ftol == 1e-4  # 0.1 mm
    assert (job.surrogate.tol_force, job.surrogate.tol_moment) == (200.0, 0.2)
    assert (job.surrogate.k_min, job.surrogate.k_max) == (7, 20)
    assert job.surrogate.seed_database == ""
    assert str(job.output_dir) == "runs/jump"


@pytest.mark.parametrize("name", ["jump.toml", "jump-quick.toml"])
def test_examples_are_valid(name):
    job = load_job(EXAMPLES / name)
    assert job.excitation.n_parameters == 32
    assert job.to_dict()["excitation"]["initial"] == [0.5] * 32


def test_quick_example_is_coarse_and_short():
    quick, full = load_job(EXAMPLES / "jump-quick.toml"), load_job(EXAMPLES / "jump.toml")
    assert quick.model.fe_mesh == "coarse" and full.model.fe_mesh == "default"
    assert quick.sqp.max_iterations < full.sqp.max_iterations


def test_initial_as_a_list_of_32():
    values = [0.01 + 0.03 * i for i in range(32)]
    job = job_from_dict({"excitation": {"initial": values}})
    assert job.excitation.initial == tuple(values)


# each case: the field that is wrong, and a job that is right except for it
WRONG = [
    ("file", "name = ["),
    ("name", "name = 3"),
    ("name", 'name = "../x"'),
    ("output", "output = 1"),
    ("colour", 'colour = "red"'),
    ("model", "model = 1"),
    ("model.preset", "[model]\npreset = 2"),
    ("model.preset", '[model]\npreset = ""'),
    ("model.preset", '[model]\npreset = "nope"'),
    ("model.fe_mesh", '[model]\nfe_mesh = "medium"'),
    ("model.mesh", '[model]\nmesh = "coarse"'),
    ("excitation.nodes", "[excitation]\nnodes = [0.2, 0.1]"),
    ("excitation.nodes", "[excitation]\nnodes = []"),
    ("excitation.nodes", "[excitation]\nnodes = [-0.1, 0.1]"),
    ("excitation.nodes[1]", '[excitation]\nnodes = [0.1, "x"]'),
    ("excitation.nodes", "[excitation]\nnodes = 0.1"),
    ("excitation.lower", "[excitation]\nlower = 0.0"),
    ("excitation.lower", "[excitation]\nlower = true"),
    ("excitation.upper", "[excitation]\nupper = 1.5"),
    ("excitation.upper", "[excitation]\nlower = 0.5\nupper = 0.4\ninitial = 0.45"),
    ("excitation.upper", "[excitation]\nupper = nan"),
    ("excitation.initial", "[excitation]\ninitial = 1.2"),
    ("excitation.initial", "[excitation]\ninitial = [0.5, 0.5]"),
    ("excitation.initial", '[excitation]\ninitial = "half"'),
    ("excitation.initial[0]", "[excitation]\ninitial = [inf, 0.5]"),
    ("simulation.dt", "[simulation]\ndt = 5e-4"),
    ("simulation.dt", "[simulation]\ndt = 0"),
    ("simulation.dt", '[simulation]\ndt = "0.2 ms"'),
    ("simulation.t_end", "[simulation]\nt_end = 1.0"),
    ("surrogate.preset", '[surrogate]\npreset = "fast"'),
    ("surrogate.tol_force", "[surrogate]\ntol_force = -1"),
    ("surrogate.tol_moment", "[surrogate]\ntol_moment = 0"),
    ("surrogate.k_min", "[surrogate]\nk_min = 2"),
    ("surrogate.k_min", "[surrogate]\nk_min = 7.5"),
    ("surrogate.k_max", "[surrogate]\nk_max = 5"),
    ("surrogate.statistic", '[surrogate]\nstatistic = "mae"'),
    ("surrogate.seed_database", "[surrogate]\nseed_database = false"),
    ("surrogate.lookahead", "[surrogate]\nlookahead = -1"),
    ("surrogate.lookahead", "[surrogate]\nlookahead = 65"),
    ("surrogate.lookahead", "[surrogate]\nlookahead = 1.5"),
    ("surrogate.lookahead_spacing", "[surrogate]\nlookahead_spacing = 0"),
    ("surrogate.lookahead_spacing", "[surrogate]\nlookahead_spacing = nan"),
    ("sqp.ftol", "[sqp]\nftol = 0"),
    ("sqp.max_iterations", "[sqp]\nmax_iterations = 0"),
    ("sqp.max_iterations", "[sqp]\nmax_iterations = 10.0"),
    ("sqp.fd_step", "[sqp]\nfd_step = 0.5"),
    ("sqp.fd_step", "[sqp]\nfd_step = -0.01"),
    ("sqp.margin_slack", "[sqp]\nmargin_slack = -1e-4"),
    ("sqp.margin_slack", "[sqp]\nmargin_slack = 0.01"),
    ("sqp.method", '[sqp]\nmethod = "bfgs"'),
]


@pytest.mark.parametrize(("field", "text"), WRONG)
def test_each_wrong_field_is_named(field, text):
    with pytest.raises(JobFileError) as info:
        parse_job(text)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: ")


def test_missing_file_is_a_job_file_error(tmp_path):
    with pytest.raises(JobFileError, match="cannot read"):
        load_job(tmp_path / "nope.toml")
