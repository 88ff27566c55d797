"""`fefarm fe ...` sub-commands on the coarse mesh."""

import base64
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from services.cli import main
from services.contract import OUTPUTS
from workers.foot import CHOKHANDRE_2012, FootModel


def test_fe_solve_json_matches_the_model(capsys):
    assert (
        main(["fe", "solve", "--y", "0.0659", "--theta", "0.0", "--mesh", "coarse", "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    model = FootModel.from_level("coarse")
    sol = model.solve(0.0659, 0.0)
    assert out["fingerprint"] == model.fingerprint and out["converged"] is True
    assert np.allclose([out[k] for k in OUTPUTS], sol.values)


def test_fe_solve_takes_the_tissue_coefficients(capsys):
    pose = ["--y", "0.0659", "--theta", "0.0", "--mesh", "coarse", "--json"]
    mat = CHOKHANDRE_2012
    assert main(["fe", "solve", *pose, "--mu", str(mat.mu), "--alpha", str(mat.alpha)]) == 0
    out = json.loads(capsys.readouterr().out)
    model = FootModel.from_level("coarse", tissue=mat)
    assert out["fingerprint"] == model.fingerprint
    assert out["fingerprint"] != FootModel.from_level("coarse").fingerprint
    assert out["force"] == pytest.approx(model.solve(0.0659, 0.0).force, rel=1e-9)


@pytest.mark.parametrize("option, value", [("--mu", "-5"), ("--mu", "nan"), ("--alpha", "0")])
def test_fe_solve_refuses_bad_tissue_coefficients(option, value, capsys):
    pose = ["--y", "0.0659", "--theta", "0.0", "--mesh", "coarse"]
    with pytest.raises(SystemExit) as exc:
        main(["fe", "solve", *pose, option, value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err and f"{value!r} is not a finite number" in err


def test_fe_solve_reports_typed_error_and_exit_code(capsys):
    assert main(["fe", "solve", "--y", "0.03", "--theta", "0.0", "--mesh", "coarse", "--json"]) == 2
    out = json.loads(capsys.readouterr().out)
    assert out["error"] == "PoseOutsideEnvelope" and "talus_height=0.03" in out["message"]


def test_fe_standing_json_matches_the_model_and_writes_the_foot(tmp_path, capsys):
    png = tmp_path / "standing.png"
    assert main(["fe", "standing", "--mesh", "coarse", "--json", "-o", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    st = FootModel.from_level("coarse").standing()
    assert out["force"] == pytest.approx(75.0 * 9.81 / 2, abs=0.1)
    assert out["talus_height"] == pytest.approx(st.talus_height, abs=1e-9)
    assert out["heel_pad_ratio"] == pytest.approx(st.heel_pad_ratio, rel=1e-9)
    assert out["centre_of_pressure"] == pytest.approx(out["moment"] / out["force"])
    assert 0.0 < out["rearfoot_share"] < 1.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fe_standing_beyond_the_envelope_names_the_edge_force(capsys):
    assert main(["fe", "standing", "--mesh", "coarse", "--force", "1e6"]) == 2
    out = capsys.readouterr().out
    assert out.startswith("PoseOutsideEnvelope:") and "less than 1000000.0 N" in out


def test_fe_standing_refuses_a_force_that_is_not_positive(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["fe", "standing", "--mesh", "coarse", "--force", "-368"])
    assert exc.value.code == 2
    assert "argument --force: '-368' is not a finite number > 0" in capsys.readouterr().err


def test_fe_show_writes_png_and_vtu(tmp_path):
    png, vtu = tmp_path / "foot.png", tmp_path / "foot.vtu"
    args = ["fe", "show", "--y", "0.07", "--theta", "0.1", "--mesh", "coarse", "-o", str(png)]
    assert main([*args, "--vtk", str(vtu)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    model = FootModel.from_level("coarse")
    nn, ne = model.assembler.nn, model.assembler.enodes.shape[0]
    arrays = {}
    for da in ET.parse(vtu).getroot().iter("DataArray"):  # binary: UInt32 byte count + data
        raw = base64.b64decode(da.text)
        assert np.frombuffer(raw[:4], np.uint32)[0] == len(raw) - 4
        dtype = {"Float64": np.float64, "Int32": np.int32, "UInt8": np.uint8}[da.get("type")]
        arrays[da.get("Name")] = np.frombuffer(raw[4:], dtype)
    assert arrays["Points"].size == 3 * nn and arrays["displacement"].size == 3 * nn
    assert arrays["connectivity"].size == 6 * ne and np.all(arrays["types"] == 22)
    assert arrays["von_mises"].size == ne and arrays["von_mises"].min() >= 0.0
    assert arrays["contact_pressure"].max() > 0.0


def test_fe_sweep_writes_csv_and_png(tmp_path, capsys):
    csv = tmp_path / "sweep.csv"
    args = ["fe", "sweep", "--mesh", "coarse", "--theta", "0.1", "0.3", "2", "--depth", "2"]
    assert main([*args, "-o", str(csv)]) == 0
    rows = csv.read_text().strip().splitlines()
    assert rows[0].startswith("talus_height,foot_angle,force,moment")
    data = np.array([[float(x) for x in r.split(",")] for r in rows[1:]])
    assert data.shape == (4, 8)
    assert np.all(data[:, 2] > 0) and np.all(data[:, 3] < 0)  # heel loading: force up, moment < 0
    assert csv.with_suffix(".png").exists()


@pytest.mark.parametrize(
    "theta, message",
    [
        (["0.3", "0.6", "2"], "--theta 0.3 0.6: outside the envelope's foot_angle [-0.9, 0.4] rad"),
        (["nan", "0.1", "2"], "--theta nan 0.1: outside the envelope's foot_angle"),
        (["0.0", "0.1", "2.5"], "--theta: N must be a whole number >= 1, got 2.5"),
        (["0.0", "0.1", "0"], "--theta: N must be a whole number >= 1, got 0.0"),
    ],
)
def test_fe_sweep_refuses_a_grid_outside_the_envelope(theta, message, tmp_path, capsys):
    csv = tmp_path / "sweep.csv"
    assert main(["fe", "sweep", "--mesh", "coarse", "--theta", *theta, "-o", str(csv)]) == 2
    assert message in capsys.readouterr().err
    assert not csv.exists()


def test_fe_sweep_refuses_a_depth_that_is_not_a_whole_number(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["fe", "sweep", "--mesh", "coarse", "--depth", "0"])
    assert exc.value.code == 2
    assert "argument --depth: '0' is not a whole number >= 1" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["fe", "solve", "--y", "0.066", "--theta", "0"],
        ["worker"],
        ["surrogate"],
        ["db", "info"],
        ["up"],
    ],
)
def test_every_mesh_option_offers_the_meshers_levels(argv, capsys):
    from services.contract import MESH_LEVELS
    from workers.foot.mesh import LEVELS

    assert tuple(LEVELS) == MESH_LEVELS  # the names the command lines offer are the mesher's
    with pytest.raises(SystemExit) as e:
        main([*argv, "--mesh", "extra-fine"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'extra-fine'" in err and "'coarse', 'default', 'fine'" in err
