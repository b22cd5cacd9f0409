"""`--units` (`jaxacc.io.units`): bar, L, L/min and °C on the printed figures and in the CSV
headers where a user asks; SI, and the files as they always were, by default."""

import numpy as np
import pytest
from helpers import CONFIGS

from jaxacc.apps import cli
from jaxacc.errors import ConfigError
from jaxacc.io import report
from jaxacc.io.units import SI, Units, si_unit
from jaxacc.solve import metrics as M

BASE = CONFIGS / "piston_100mm.toml"


def test_round_trip_and_known_values():
    eng = Units.parse("eng")
    assert eng.unit("Pa") == "bar" and eng.unit("m^3") == "L"
    assert eng.unit("m^3/s") == "L/min" and eng.unit("K") == "°C"
    assert eng.to(5e6, "Pa")[0] == pytest.approx(50.0)
    assert eng.to(1e-4, "m^3/s")[0] == pytest.approx(6.0)  # 0.1 L/s
    assert eng.to(2e-3, "m^3")[0] == pytest.approx(2.0)
    assert eng.to(293.15, "K")[0] == pytest.approx(20.0)
    assert eng.to_difference(2.0, "K") == pytest.approx(2.0)  # a std has no offset
    values = np.array([1.0, 293.15, 5e6, 1e-4])
    for si in ("Pa", "m^3", "m^3/s", "K", "N"):
        np.testing.assert_allclose(
            eng.back(eng.to(values, si)[0], si), values, rtol=1e-12, atol=1e-12
        )
    assert Units.parse("bar,C").unit("m^3") == "m^3"  # only what was asked
    assert eng.header("p_gas", "Pa") == "p_gas[bar]" and SI.header("p_gas", "Pa") == "p_gas"


@pytest.mark.parametrize("bad", ["psi", "bar,gallons", "kelvin"])
def test_unknown_unit_is_one_line(bad):
    with pytest.raises(ConfigError, match="--units"):
        Units.parse(bad)


def test_si_is_unchanged_by_default(tmp_path):
    keys = ("gas.precharge_pressure", "ambient.temperature")
    rows = np.array([[5e6, 293.15], [6e6, 313.15]])
    mat = np.arange(2 * len(M.NAMES), dtype=float).reshape(2, -1) * 1.2345e3
    status, steps = np.zeros(2, int), np.array([10, 11])
    default = report.write_cases(tmp_path / "a.csv", keys, rows, mat, steps, status)
    lines = default.read_text().splitlines()
    assert lines[0] == ",".join([*keys, *M.NAMES, "steps", "status", "cause"])
    assert lines[1].split(",")[:3] == ["5000000", "293.15", "0"]
    eng = report.write_cases(
        tmp_path / "b.csv", keys, rows, mat, steps, status, units=Units.parse("eng")
    )
    head = eng.read_text().splitlines()[0].split(",")
    assert head[:2] == ["gas.precharge_pressure[bar]", "ambient.temperature[°C]"]
    assert "p_gas_max[bar]" in head and "T_gas_min[°C]" in head and "energy_in" in head
    row = dict(zip(head, eng.read_text().splitlines()[2].split(","), strict=True))
    assert float(row["ambient.temperature[°C]"]) == pytest.approx(40.0)
    assert float(row["p_gas_max[bar]"]) == pytest.approx(mat[1, 0] * 1e-5)
    assert si_unit("T_gas_std") == "K" and si_unit("steps") is None
    assert str(SI.to(-0.0, "Pa")[0]) == "-0.0"  # SI values pass through untouched


def test_simulate_with_units(tmp_path, capsys, solved):
    assert cli.main(["simulate", str(BASE), "--out", str(tmp_path / "si")]) == 0
    si_line = capsys.readouterr().out.splitlines()[-1]
    assert cli.main(["simulate", str(BASE), "--out", str(tmp_path / "eng"), "--units", "eng"]) == 0
    eng_line = capsys.readouterr().out.splitlines()[-1]
    si = np.genfromtxt(tmp_path / "si" / "trajectory.csv", delimiter=",", names=True)
    text = (tmp_path / "eng" / "trajectory.csv").read_text(encoding="utf-8")
    head = text.splitlines()[0].split(",")
    assert head[:2] == ["t", "x"] and "p_gas[bar]" in head and "q[L/min]" in head
    assert "V_gas[L]" in head and "T_gas[°C]" in head and "F_friction" in head
    eng = np.loadtxt(text.splitlines()[1:], delimiter=",")
    col = {h: eng[:, i] for i, h in enumerate(head)}
    np.testing.assert_allclose(col["p_gas[bar]"] * 1e5, si["p_gas"], rtol=1e-9)
    np.testing.assert_allclose(col["T_gas[°C]"] + 273.15, si["T_gas"], rtol=1e-9)
    np.testing.assert_allclose(col["q[L/min]"] / 6e4, si["q"], rtol=1e-9, atol=1e-15)
    # the printed range: MPa by default (as always), bar when asked, the same numbers
    lo, hi = (float(v) for v in si_line.split("p_gas ")[1].split(" MPa")[0].split(".."))
    lo_bar, hi_bar = (float(v) for v in eng_line.split("p_gas ")[1].split(" bar")[0].split(".."))
    assert (lo_bar, hi_bar) == pytest.approx((10 * lo, 10 * hi), abs=0.01)
    assert cli.main(["simulate", str(BASE), "--units", "psi"]) == 2


def test_monitor_estimates_with_units(tmp_path):
    from jaxacc.monitor.files import COLUMNS, _write_estimate_columns
    from jaxacc.monitor.filter import REPORTED

    cols = {"t": np.array([0.0, 1.0]), "nis": np.ones(2)}
    for k in REPORTED:
        cols[k], cols[k + "_std"] = np.array([2.0, 3.0]), np.array([0.5, 0.5])
    cols["T_gas"], cols["precharge_equivalent"] = np.array([293.15, 303.15]), np.array([5e6, 4e6])
    assert {k for _, k in COLUMNS} <= set(REPORTED)
    si = _write_estimate_columns(tmp_path / "si.csv", cols).read_text().splitlines()[0]
    assert "[" not in si and si.startswith("t,gas_mass,gas_mass_std,precharge_equivalent")
    path = _write_estimate_columns(tmp_path / "eng.csv", cols, Units.parse("eng"))
    lines = path.read_text(encoding="utf-8").splitlines()
    row = dict(zip(lines[0].split(","), map(float, lines[2].split(",")), strict=True))
    assert row["precharge_equivalent[bar]"] == pytest.approx(40.0)
    assert row["T_gas[°C]"] == pytest.approx(30.0)
    assert row["T_gas_std[°C]"] == pytest.approx(0.5)  # a std: no offset
