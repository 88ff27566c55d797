"""Optimisation job files (TOML): parse and validate, with errors that name the field.

A job file describes one jump optimisation (the paper's Movement Prediction): the model presets,
the excitation parameterisation and its bounds, the surrogate settings, the integrator step, the
SQP settings and where the results go. Every field has the paper's value as its default, so an
empty file is the paper's problem. Unknown keys are errors (a typo must not silently fall back to
a default). Units are SI; the surrogate tolerances are compared with the leave-one-out mean
squared error, so they are in N^2 and (N m)^2 (docs/surrogate.md, tolerance units).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from coordinator.model import preset_names
from services.contract import (
    DEFAULT,
    DEFAULT_PRESET,
    MESH_LEVELS,
    PRESETS,
    STATISTICS,
    LazySettings,
)
from surrogate.core import MAX_LOOKAHEAD

N_MUSCLES = 8  # muscle groups, left = right
PAPER_NODES = (0.09, 0.18, 0.225, 0.27)  # s, excitation nodes of the paper


class JobFileError(ValueError):
    """A job file that cannot be used; `field` is the dotted name of the offending entry."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


@dataclass(frozen=True)
class ModelSpec:
    preset: str = "gerritsen"  # musculoskeletal parameter set (coordinator.model presets)
    fe_mesh: str = "default"  # FE foot mesh level


@dataclass(frozen=True)
class ExcitationSpec:
    nodes: tuple[float, ...] = PAPER_NODES  # s
    lower: float = 0.01
    upper: float = 1.0
    initial: tuple[float, ...] = (0.5,) * (N_MUSCLES * len(PAPER_NODES))

    @property
    def n_parameters(self) -> int:
        return N_MUSCLES * len(self.nodes)


@dataclass(frozen=True)
class SimulationSpec:
    dt: float = 2e-4  # s, fixed-step RK4 (docs/dynamics.md)


@dataclass(frozen=True)
class SurrogateSpec:
    # "guarded" = the paper's settings + leverage and distance guards: measured, the paper
    # preset took the 7 clustered points of the initial-state Newton as a database for the
    # whole jump (LOO error cannot see extrapolation, docs/decisions/guarded-surrogate.md), giving
    # negative stresses
    preset: str = DEFAULT_PRESET
    tol_force: float = DEFAULT.tolerances[0]  # N^2 on MSE_LOO of the force
    tol_moment: float = DEFAULT.tolerances[1]  # (N m)^2 on MSE_LOO of the moment
    k_min: int = DEFAULT.k_min
    k_max: int = DEFAULT.k_max
    statistic: str = DEFAULT.statistic  # what is compared with the tolerances: "mse" or "rmse"
    seed_database: str = ""  # surrogate SQLite file to start from; "" = empty (the paper)
    # candidate poses ahead of each miss on its path, solved in the same FE round when they
    # would miss too (surrogate.client): the width of a round, whatever the number of workers
    lookahead: int = 1
    lookahead_spacing: float = 0.006  # L1, normalised inputs; above the round separation

    def lazy_settings(self) -> LazySettings:
        """The learner's settings this job asks for (the preset with the job's changes)."""
        return LazySettings.from_preset(
            self.preset, tol_force=self.tol_force, tol_moment=self.tol_moment,
            k_min=self.k_min, k_max=self.k_max, statistic=self.statistic,
        )  # fmt: skip


@dataclass(frozen=True)
class SQPSpec:
    ftol: float = 1e-4  # m: convergence on the objective (the paper: 0.1 mm)
    max_iterations: int = 100
    fd_step: float = 0.01  # one-sided finite-difference step on each excitation
    # m: SQP asks for this much envelope margin; SLSQP settles up to its tolerance on the
    # infeasible side of a constraint, and iterates asked for a margin >= 0 lay 1-48 um beyond
    # the envelope's edge (docs/optimisation.md), so only the feasible ones could be reported
    margin_slack: float = 1e-4


@dataclass(frozen=True)
class JobSpec:
    name: str = "jump"
    output: str = ""  # results folder; "" = runs/<name>
    model: ModelSpec = field(default_factory=ModelSpec)
    excitation: ExcitationSpec = field(default_factory=ExcitationSpec)
    simulation: SimulationSpec = field(default_factory=SimulationSpec)
    surrogate: SurrogateSpec = field(default_factory=SurrogateSpec)
    sqp: SQPSpec = field(default_factory=SQPSpec)

    @property
    def output_dir(self) -> Path:
        return Path(self.output or f"runs/{self.name}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["excitation"]["nodes"] = list(self.excitation.nodes)
        d["excitation"]["initial"] = list(self.excitation.initial)
        return d


def load_job(path: str | Path) -> JobSpec:
    """Read and validate a job file; a relative `output` stays relative to the working directory."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise JobFileError("file", f"cannot read {p}: {exc.strerror}") from None
    return parse_job(text, source=str(p))


def parse_job(text: str, source: str = "<job>") -> JobSpec:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise JobFileError("file", f"{source} is not valid TOML: {exc}") from None
    return job_from_dict(data)


def job_from_dict(data: dict[str, Any]) -> JobSpec:
    sections = {"model", "excitation", "simulation", "surrogate", "sqp"}
    _no_unknown(data, {"name", "output"} | sections, "")
    for s in sections:
        if s in data and not isinstance(data[s], dict):
            raise JobFileError(s, f"must be a table [{s}], got {_kind(data[s])}")
    name = _string(data, "name", "jump", "")
    if not name or any(c in name for c in "/\\") or name.startswith("."):
        raise JobFileError("name", f"must be a plain non-empty name (no '/'), got {name!r}")
    output = _string(data, "output", "", "")
    return JobSpec(
        name=name,
        output=output,
        model=_model(data.get("model", {})),
        excitation=_excitation(data.get("excitation", {})),
        simulation=_simulation(data.get("simulation", {})),
        surrogate=_surrogate(data.get("surrogate", {})),
        sqp=_sqp(data.get("sqp", {})),
    )


def _model(d: dict[str, Any]) -> ModelSpec:
    _no_unknown(d, {"preset", "fe_mesh"}, "model")
    preset = _string(d, "preset", ModelSpec.preset, "model")
    if preset not in preset_names():
        raise JobFileError("model.preset", f"must be one of {preset_names()}, got {preset!r}")
    fe_mesh = _string(d, "fe_mesh", ModelSpec.fe_mesh, "model")
    if fe_mesh not in MESH_LEVELS:
        raise JobFileError("model.fe_mesh", f"must be one of {MESH_LEVELS}, got {fe_mesh!r}")
    return ModelSpec(preset=preset, fe_mesh=fe_mesh)


def _excitation(d: dict[str, Any]) -> ExcitationSpec:
    _no_unknown(d, {"nodes", "lower", "upper", "initial"}, "excitation")
    nodes = _numbers(d, "nodes", PAPER_NODES, "excitation")
    if len(nodes) == 0 or any(b <= a for a, b in zip(nodes, nodes[1:], strict=False)):
        raise JobFileError("excitation.nodes", f"must be increasing times, got {list(nodes)}")
    if nodes[0] <= 0:
        raise JobFileError("excitation.nodes", f"must be positive times [s], got {list(nodes)}")
    lower = _number(d, "lower", ExcitationSpec.lower, "excitation")
    upper = _number(d, "upper", ExcitationSpec.upper, "excitation")
    if not 0 < lower < upper <= 1:
        raise JobFileError(
            "excitation.lower" if not 0 < lower < 1 else "excitation.upper",
            f"need 0 < lower < upper <= 1, got lower={lower}, upper={upper}",
        )
    n = N_MUSCLES * len(nodes)
    raw = d.get("initial", 0.5)
    if isinstance(raw, list):
        initial = _numbers(d, "initial", (), "excitation")
        if len(initial) != n:
            raise JobFileError(
                "excitation.initial",
                f"needs one value or {n} (8 muscles x {len(nodes)} nodes), got {len(initial)}",
            )
    else:
        initial = (_number(d, "initial", 0.5, "excitation"),) * n
    bad = [x for x in initial if not lower <= x <= upper]
    if bad:
        raise JobFileError(
            "excitation.initial", f"must lie within [{lower}, {upper}], got {bad[0]}"
        )
    return ExcitationSpec(nodes=nodes, lower=lower, upper=upper, initial=initial)


def _simulation(d: dict[str, Any]) -> SimulationSpec:
    _no_unknown(d, {"dt"}, "simulation")
    dt = _number(d, "dt", SimulationSpec.dt, "simulation")
    # above 0.34 ms the stretched low-activation iliopsoas goes unstable (docs/dynamics.md)
    if not 1e-6 <= dt <= 3.4e-4:
        raise JobFileError("simulation.dt", f"must be in [1e-6, 3.4e-4] s, got {dt}")
    return SimulationSpec(dt=dt)


def _surrogate(d: dict[str, Any]) -> SurrogateSpec:
    keys = {"preset", "tol_force", "tol_moment", "k_min", "k_max", "statistic", "seed_database",
            "lookahead", "lookahead_spacing"}  # fmt: skip
    _no_unknown(d, keys, "surrogate")
    preset = _string(d, "preset", SurrogateSpec.preset, "surrogate")
    if preset not in PRESETS:
        raise JobFileError("surrogate.preset", f"must be one of {PRESETS}, got {preset!r}")
    tol_force = _positive(d, "tol_force", SurrogateSpec.tol_force, "surrogate")
    tol_moment = _positive(d, "tol_moment", SurrogateSpec.tol_moment, "surrogate")
    k_min = _integer(d, "k_min", SurrogateSpec.k_min, "surrogate")
    k_max = _integer(d, "k_max", SurrogateSpec.k_max, "surrogate")
    if k_min < 4:  # a plane in 2 inputs has 3 coefficients; LOO needs one more point
        raise JobFileError("surrogate.k_min", f"must be at least 4, got {k_min}")
    if k_max < k_min:
        raise JobFileError("surrogate.k_max", f"must be >= k_min ({k_min}), got {k_max}")
    statistic = _string(d, "statistic", SurrogateSpec.statistic, "surrogate")
    if statistic not in STATISTICS:
        raise JobFileError("surrogate.statistic", f"must be one of {STATISTICS}, got {statistic!r}")
    seed = _string(d, "seed_database", "", "surrogate")
    lookahead = _integer(d, "lookahead", SurrogateSpec.lookahead, "surrogate")
    if not 0 <= lookahead <= MAX_LOOKAHEAD:
        raise JobFileError(
            "surrogate.lookahead", f"must be in [0, {MAX_LOOKAHEAD}], got {lookahead}"
        )
    spacing = _positive(d, "lookahead_spacing", SurrogateSpec.lookahead_spacing, "surrogate")
    spec = SurrogateSpec(
        preset, tol_force, tol_moment, k_min, k_max, statistic, seed, lookahead, spacing
    )
    try:
        spec.lazy_settings()  # the learner's own rules, beyond the field checks above
    except ValueError as exc:
        raise JobFileError("surrogate", str(exc)) from None
    return spec


def _sqp(d: dict[str, Any]) -> SQPSpec:
    _no_unknown(d, {"ftol", "max_iterations", "fd_step", "margin_slack"}, "sqp")
    ftol = _positive(d, "ftol", SQPSpec.ftol, "sqp")
    max_iterations = _integer(d, "max_iterations", SQPSpec.max_iterations, "sqp")
    if max_iterations < 1:
        raise JobFileError("sqp.max_iterations", f"must be at least 1, got {max_iterations}")
    fd_step = _positive(d, "fd_step", SQPSpec.fd_step, "sqp")
    if fd_step > 0.1:
        raise JobFileError("sqp.fd_step", f"must be at most 0.1, got {fd_step}")
    slack = _number(d, "margin_slack", SQPSpec.margin_slack, "sqp")
    if not 0.0 <= slack <= 1e-3:
        raise JobFileError("sqp.margin_slack", f"must be in [0, 0.001] m, got {slack}")
    return SQPSpec(ftol=ftol, max_iterations=max_iterations, fd_step=fd_step, margin_slack=slack)


def _no_unknown(d: dict[str, Any], known: set[str], section: str) -> None:
    for key in d:
        if key not in known:
            name = f"{section}.{key}" if section else key
            raise JobFileError(name, f"unknown field (known: {', '.join(sorted(known))})")


def _kind(v: Any) -> str:
    return type(v).__name__


def _name(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def _string(d: dict[str, Any], key: str, default: str, section: str) -> str:
    v = d.get(key, default)
    if not isinstance(v, str):
        raise JobFileError(_name(section, key), f"must be a string, got {_kind(v)} {v!r}")
    return v


def _number(d: dict[str, Any], key: str, default: float, section: str) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise JobFileError(_name(section, key), f"must be a number, got {_kind(v)} {v!r}")
    if not math.isfinite(v):
        raise JobFileError(_name(section, key), f"must be finite, got {v}")
    return float(v)


def _positive(d: dict[str, Any], key: str, default: float, section: str) -> float:
    v = _number(d, key, default, section)
    if v <= 0:
        raise JobFileError(_name(section, key), f"must be positive, got {v}")
    return v


def _integer(d: dict[str, Any], key: str, default: int, section: str) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise JobFileError(_name(section, key), f"must be an integer, got {_kind(v)} {v!r}")
    return v


def _numbers(
    d: dict[str, Any], key: str, default: tuple[float, ...], section: str
) -> tuple[float, ...]:
    v = d.get(key, list(default))
    if not isinstance(v, list):
        raise JobFileError(_name(section, key), f"must be a list of numbers, got {_kind(v)}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise JobFileError(f"{_name(section, key)}[{i}]", f"must be a finite number, got {x!r}")
        out.append(float(x))
    return tuple(out)
