"""`fefarm db info|export|import` on real SQLite files."""

import json

from services.cli import main
from surrogate.store import PointRecord, Store


def test_db_export_import_info(tmp_path, capsys) -> None:
    src = tmp_path / "a.sqlite"
    Store(src).table("fp-x").insert(
        [PointRecord((0.06, 0.01 * i), (1.0 * i, 0.0, 0.0, 0.0), 0.1, 3, "w") for i in range(5)]
    )
    out = tmp_path / "x.npz"
    assert (
        main(["db", "export", "--db", str(src), "--fingerprint", "fp-x", "--file", str(out)]) == 0
    )
    dst = tmp_path / "b.sqlite"
    assert (
        main(["db", "import", "--db", str(dst), "--fingerprint", "fp-x", "--file", str(out)]) == 0
    )
    capsys.readouterr()
    assert main(["db", "info", "--db", str(dst)]) == 0
    assert json.loads(capsys.readouterr().out)["points"] == {"fp-x": 5}
    assert (
        main(["db", "import", "--db", str(dst), "--fingerprint", "fp-y", "--file", str(out)]) == 1
    )
    assert "fingerprints never mix" in capsys.readouterr().err
    assert main(["db", "export", "--db", str(dst), "--fingerprint", "fp-x"]) == 2


def test_db_info_and_export_refuse_a_missing_file_and_create_none(tmp_path, capsys) -> None:
    missing = tmp_path / "typo.sqlite"
    assert main(["db", "info", "--db", str(missing)]) == 1
    assert f"fefarm db info: no database file {missing}" in capsys.readouterr().err
    out = tmp_path / "x.npz"
    assert main(["db", "export", "--db", str(missing), "--file", str(out)]) == 1
    assert not missing.exists() and not out.exists()


def test_a_jobs_surrogate_settings_reach_the_service(tmp_path) -> None:
    """`fefarm run` starts the surrogate with the job's settings: k range, tolerances,
    statistic and preset survive the command line exactly."""
    from coordinator.embedded import surrogate_args
    from coordinator.jobfile import parse_job
    from services.cli import build_parser
    from surrogate.service import settings_from_args

    spec = parse_job(
        '[surrogate]\npreset = "paper"\nk_min = 5\nk_max = 13\ntol_force = 50.0\n'
        'tol_moment = 0.05\nstatistic = "rmse"\n'
    )
    args = build_parser().parse_args(["surrogate", *surrogate_args(spec, tmp_path)])
    s = settings_from_args(args)
    assert (s.k_min, s.k_max, s.tolerances, s.statistic) == (5, 13, (50.0, 0.05), "rmse")
    assert s.guard_leverage is None and s.guard_distance is None
    guarded = settings_from_args(build_parser().parse_args(["surrogate"]))
    assert (guarded.k_min, guarded.k_max) == (7, 20) and guarded.guard_distance == 0.004


def test_invalid_k_range_is_refused_by_name(tmp_path, capsys) -> None:
    db = tmp_path / "s.sqlite"
    assert main(["surrogate", "--db", str(db), "--k-min", "3", "--k-max", "20"]) == 2
    assert "k_min" in capsys.readouterr().err
    assert not db.exists()


def test_surrogate_refuses_a_database_it_cannot_open(tmp_path, capsys) -> None:
    db = tmp_path / "no" / "such" / "dir" / "s.sqlite"
    assert main(["surrogate", "--mesh", "coarse", "--db", str(db)]) == 2
    assert f"fefarm surrogate: --db: {db} is not a usable SQLite store" in capsys.readouterr().err
