"""`jaxacc sweep`: cartesian product, sweep.csv, geometry sweeps, failures, --set errors."""

import csv
import math

import pytest
from helpers import CONFIGS

from jaxacc.apps import cli
from jaxacc.solve import metrics as M


@pytest.fixture(scope="module")
def short_config(tmp_path_factory):
    """configs/piston_100mm.toml over 3 s at 20 Hz, with a step limit low enough that a failing
    case fails fast (the good cases need ~130 steps)."""
    text = (CONFIGS / "piston_100mm.toml").read_text()
    text = text.replace("duration = 62.5", "duration = 3.0")
    text = text.replace("sample_rate = 100.0", "sample_rate = 20.0")
    text = text.replace("atol = 1.0e-9", "atol = 1.0e-9\nmax_steps = 2000")
    path = tmp_path_factory.mktemp("sweep_cfg") / "short_100mm.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def swept(short_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_out")
    rc = cli.main(
        [
            "sweep",
            str(short_config),
            "--set",
            "geometry.piston_diameter=0.09,0.1",
            "--set",
            "input.offset=0,-2e-3",
            "--out",
            str(out),
        ]
    )
    with (out / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    return rc, out, rows


def test_sweep_csv_layout(swept):
    rc, out, rows = swept
    assert rc == 0
    assert list(rows[0])[:2] == ["geometry.piston_diameter", "input.offset"]
    assert list(rows[0])[2:] == [*M.NAMES, "steps", "status", "cause"]
    assert [(float(r["geometry.piston_diameter"]), float(r["input.offset"])) for r in rows] == [
        (0.09, 0.0),
        (0.09, -2e-3),
        (0.1, 0.0),
        (0.1, -2e-3),
    ]
    assert "nan" not in (out / "sweep.csv").read_text().lower()
    for name in M.DESIGN:
        assert (out / f"sweep_{name}.png").is_file()


def test_diameter_sweep_changes_area_and_stroke(swept):
    """Flow input q = Q sin(2 pi f t): the piston moves by the displaced volume over the area,
    Q (1 - cos(2 pi f t)) / (2 pi f) / A at t = 3 s (the oil's compression, V_hyd dp / B, is
    ~0.1 % of it); stroke_fraction is that over L = (V_g0 - V_dead) / A."""
    _, _, rows = swept
    Q, f, t = 1.0e-4, 0.032, 3.0
    volume = Q * (1 - math.cos(2 * math.pi * f * t)) / (2 * math.pi * f)
    for r in rows:
        if r["cause"] != "ok":
            continue
        area = math.pi * float(r["geometry.piston_diameter"]) ** 2 / 4
        assert float(r["stroke_used"]) == pytest.approx(volume / area, rel=5e-3)
        stroke = (2.0e-3 - 1.0e-4) / area
        assert float(r["stroke_fraction"]) == pytest.approx(float(r["stroke_used"]) / stroke)


def test_failed_cases_are_reported(swept):
    """Draining 2 L/s from a 0.2 L oil volume drives the piston into its stop: the solver hits
    the step limit; the case is marked with its cause, its metric cells are empty."""
    _, _, rows = swept
    bad = [r for r in rows if float(r["input.offset"]) < 0]
    assert bad and all(r["cause"] != "ok" and int(r["status"]) != 0 for r in bad)
    assert all(r["p_gas_max"] == "" for r in bad)
    assert all(r["cause"] == "ok" for r in rows if float(r["input.offset"]) == 0)


@pytest.mark.parametrize(
    "setting, needle",
    [
        ("friction.colomb=1,2", "friction.colomb"),
        ("friction.coulomb=1,abc", "friction.coulomb"),
        ("geometry.piston_diameter=0.1,-0.1", "geometry.piston_diameter"),
        ("friction.coulomb", "friction.coulomb"),
    ],
)
def test_bad_set_is_one_line_error(short_config, tmp_path, capsys, setting, needle):
    rc = cli.main(["sweep", str(short_config), "--set", setting, "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and needle in err


def test_members_breaking_a_config_rule_are_invalid(short_config, tmp_path):
    """A bad-input case: a dead volume above the gas volume gave status 0 and p_hyd_max 1.7e10 Pa;
    a 0.5 m piston (initial.position beyond its 9.7 mm stroke) gave "cavitation". Now both are
    status invalid with the config's own message, not simulated, and left out of the plots."""
    from jaxacc.solve import Status

    out = tmp_path / "out"
    sets = ["geometry.gas_dead_volume=1e-4,3e-3", "geometry.piston_diameter=0.1,0.5"]
    rc = cli.main(
        ["sweep", str(short_config), *(a for s in sets for a in ("--set", s)), "--out", str(out)]
    )
    with (out / "sweep.csv").open() as f:
        rows = {
            (float(r["geometry.gas_dead_volume"]), float(r["geometry.piston_diameter"])): r
            for r in csv.DictReader(f)
        }
    assert rc == 0
    ok = rows[(1e-4, 0.1)]
    assert ok["cause"] == "ok" and float(ok["p_hyd_max"]) < 1e8
    for key, words in [
        ((1e-4, 0.5), "initial.position: 0.0242 m is beyond the stroke"),
        ((3e-3, 0.1), "geometry.gas_dead_volume (0.003) must be smaller than"),
        ((3e-3, 0.5), "geometry.gas_dead_volume (0.003) must be smaller than"),
    ]:
        r = rows[key]
        assert int(r["status"]) == Status.INVALID and r["cause"].startswith("invalid: " + words)
        assert r["p_hyd_max"] == "" and r["x_min"] == ""


def test_sweep_where_every_member_is_invalid_is_one_line(short_config, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main(
        [
            "sweep",
            str(short_config),
            "--set",
            "geometry.gas_dead_volume=3e-3,4e-3",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert "every case breaks a config rule" in err and "geometry.gas_dead_volume" in err
    assert not out.exists()
