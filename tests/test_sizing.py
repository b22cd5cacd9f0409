"""`jaxacc size` and `jaxacc precharge` (jaxacc.studies.sizing): the sizing against closed-form
answers in the ideal-gas limits, against simulations of the neighbouring sizes with the real
model, and the precharge conversion against CoolProp's reference nitrogen."""

import contextlib
import io
import json
import math
import re

import numpy as np
import pytest
from helpers import CONFIGS, ROOT, config_with

import jaxacc
from jaxacc.apps import cli
from jaxacc.physics.gas import R, cv_ideal
from jaxacc.studies import sizing

# one duty for every test, so that each gas model compiles the duty's batched solve once
P_MIN, P_MAX, VOLUME, TIME, T0 = 8.0e6, 15.0e6, 0.5e-3, 10.0, 293.15
DUTY = sizing.Duty(P_MIN, P_MAX, VOLUME, TIME, (T0,), precharge=7.2e6)


def ideal_limit(tau):
    """The 100 mm accumulator as an ideal gas with heat exchange `tau` and little else in the
    way of the closed forms: seal friction 1 N (~200 Pa across the piston), a stiff fluid
    (1e10 Pa: its expansion adds ~1e-3 of the volume). The viscous friction and LuGre damping
    stay: they damp the piston-on-oil mode."""
    return config_with(
        CONFIGS / "piston_100mm.toml",
        gas={"model": "ideal", "thermal_time_constant": tau},
        friction={"coulomb": 1.0, "static": 1.5},
        fluid={"bulk_modulus": 1e10},
    )


def isentrope_temperature(t2, p2, p1):
    """T1 on the ideal-gas isentrope through (T2, p2) with c_p(T) = c_v0(T) + R of eq. (3):
    int_T2^T1 c_p/T dT = R ln(p1/p2), by quadrature and bisection (independent of the solver)."""
    from scipy.integrate import quad
    from scipy.optimize import brentq

    def f(t1):
        return quad(lambda t: (float(cv_ideal(t)) + R) / t, t2, t1)[0] - R * math.log(p1 / p2)

    return brentq(f, 0.3 * t2, t2)


def test_ideal_gas_limits_match_the_closed_forms():
    p0 = DUTY.precharge
    # tau -> 0: isothermal, dV = V0 p0 (1/p1 - 1/p2)
    iso = sizing.size(ideal_limit(1e-3), DUTY).result
    expect_iso = VOLUME / (p0 * (1 / P_MIN - 1 / P_MAX))
    assert iso["gas_volume"] == pytest.approx(expect_iso, rel=2.5e-3)
    assert iso["gas_volume"] >= expect_iso * (1 - 5e-4)  # the smallest that holds, not less
    # the isothermal textbook answer is then right: the model says it delivers the duty
    alt = iso["alternatives"]["isothermal"]
    assert alt["gas_volume"] == pytest.approx(expect_iso, rel=1e-12)
    assert alt["delivered_by_model"] == pytest.approx(VOLUME, rel=2e-3)
    # tau -> infinity: isothermal charge to p2, then the isentrope down to p1 (c_v(T) of eq. 3)
    adi = sizing.size(ideal_limit(1e6), DUTY).result
    t1 = isentrope_temperature(T0, P_MAX, P_MIN)
    expect_adi = VOLUME / (p0 * (t1 / (T0 * P_MIN) - 1 / P_MAX))
    assert adi["gas_volume"] == pytest.approx(expect_adi, rel=2.5e-3)
    # ... and far from the isothermal answer: the test can tell the two limits apart
    assert expect_adi / expect_iso - 1 > 0.3


@pytest.fixture(scope="module")
def sized_100mm(tmp_path_factory):
    out = tmp_path_factory.mktemp("size")
    argv = [
        "size",
        str(CONFIGS / "piston_100mm.toml"),
        *("--p-min", str(P_MIN), "--p-max", str(P_MAX), "--volume", str(VOLUME)),
        *("--time", str(TIME), "--t-min", "283.15", "--t-max", "313.15", "--out", str(out)),
        *("--samples", "32"),
    ]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        assert cli.main(argv) == 0
    (out / "stdout.txt").write_text(stdout.getvalue())
    return out


def test_size_command_writes_the_spec_files(sized_100mm, capsys):
    res = json.loads((sized_100mm / "sizing.json").read_text())
    for key in ("gas_volume", "precharge_pressure", "precharge_temperature", "delivered"):
        assert math.isfinite(res[key])
    assert set(res["alternatives"]) == {"isothermal", "adiabatic", "polytropic"}
    for alt in res["alternatives"].values():
        assert {"gas_volume", "delivered_by_model"} <= set(alt)
    assert res["alternatives"]["polytropic"]["n"] == pytest.approx(1.4)
    assert res["delivered"] >= VOLUME
    # the precharge rule: 0.9 p_min at the hottest temperature, converted to the fill's
    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    hot = sizing.convert_precharge(cfg.model.eos, res["precharge_pressure"], 293.15, 313.15)
    assert float(hot) == pytest.approx(0.9 * P_MIN, rel=1e-9)
    assert (sized_100mm / "sizing.png").stat().st_size > 10_000
    # the real gas, heat exchange and the cold end of the range: every textbook answer falls
    # short on this duty, and the cold end is where the chosen size is limited
    assert res["limiting_temperature"] == 283.15
    for alt in res["alternatives"].values():
        assert not alt["holds"] and alt["delivered_by_model"] < VOLUME
    # the Monte Carlo margin over the config's four uncertain keys: the chosen size holds at the
    # nominal values just, so draws fall short and exceed it, and the median is near the duty
    m = res["margin"]
    assert sorted(m["keys"]) == sorted(cfg.uncertainty) and m["left_out"] == []
    assert 0.0 < m["holds_fraction"] < 1.0
    assert m["delivered_p05"] < VOLUME and m["delivered_median"] == pytest.approx(VOLUME, rel=0.05)
    assert m["gas_volume_p95_estimate"] > res["gas_volume"]


def test_neighbouring_sizes_with_the_real_model(sized_100mm):
    """Brute force: sizes 0.5 % either side of the chosen one, each simulated over the range;
    the smaller fails the duty, the larger holds it (the bracket is 0.1 %)."""
    res = json.loads((sized_100mm / "sizing.json").read_text())
    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    duty = sizing.Duty(P_MIN, P_MAX, VOLUME, TIME, (283.15, 298.15, 313.15))
    sizer = sizing.Sizer(cfg, duty)
    v = res["gas_volume"]
    ev = sizer.evaluate([v * 0.995, v, v * 1.005], res["precharge_pressure"])
    assert ev.holds(VOLUME).tolist() == [False, True, True]
    # delivered volume grows with the size at every temperature, and the chosen size delivers
    # the duty to the bracket's width
    assert np.all(np.diff(ev.delivered, axis=0) > 0)
    assert ev.delivered[1].min() == pytest.approx(VOLUME, rel=2e-3)


@pytest.mark.slow  # a third compile (the plain solve of sized.toml's horizon), ~40 s
def test_sized_config_runs_the_duty(sized_100mm):
    """sized.toml, loaded and simulated the ordinary way, holds the duty just: p_hyd stays
    above p_min for the duty's time and ends within the bracket's width of it."""
    cfg = jaxacc.load_config(sized_100mm / "sized.toml")
    assert cfg.settings.duration == TIME
    sol = jaxacc.simulate(cfg.model, cfg.params, cfg.settings)
    p = np.asarray(sol.series("p_hyd"))
    assert p[0] == pytest.approx(P_MAX, rel=1e-9)
    assert p.min() >= P_MIN and p[-1] == pytest.approx(P_MIN, rel=2e-3)


def test_precharge_conversion():
    """Same mass, same volume: the ideal gas scales with T exactly; BWR follows CoolProp's
    reference nitrogen (Span et al. 2000) to its accuracy."""
    from CoolProp.CoolProp import PropsSI

    ideal = ideal_limit(10.0)
    got = sizing.convert_precharge(ideal.model.eos, 5e6, 293.15, np.array([253.15, 333.15]))
    np.testing.assert_allclose(got, 5e6 * np.array([253.15, 333.15]) / 293.15, rtol=1e-12)
    bwr = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    for p, t1, t2 in [(5e6, 293.15, 253.15), (15e6, 293.15, 333.15), (25e6, 313.15, 263.15)]:
        rho = PropsSI("D", "T", t1, "P", p, "Nitrogen")
        ref = PropsSI("P", "T", t2, "D", rho, "Nitrogen")
        got = float(sizing.convert_precharge(bwr.model.eos, p, t1, t2))
        # the change with temperature, not just the level, to 2 % of itself
        assert got - p == pytest.approx(ref - p, rel=0.02)
    table = sizing.precharge_table(bwr, [293.15, 313.15])
    assert table["rows"][0]["pressure"] == pytest.approx(5e6, rel=1e-12)


def test_precharge_command(capsys):
    argv = ["precharge", str(CONFIGS / "piston_100mm.toml"), "--to", "253.15", "313.15"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "42.368" in out and "53.801" in out  # bar, as the docs' table says


def test_textbook_formulas():
    assert sizing.rule_of_thumb_exponent(30) == 1.4
    assert sizing.rule_of_thumb_exponent(600) == 1.0
    assert sizing.rule_of_thumb_exponent(120) == pytest.approx(1.2)
    # with n = 1 the catalogue formula and the slow-charge one are the same
    a = sizing.polytropic_gas_volume(1e-3, 7e6, 8e6, 15e6, 1.0)
    b = sizing.slow_charge_gas_volume(1e-3, 7e6, 8e6, 15e6, 1.0)
    assert a == pytest.approx(b, rel=1e-12)


def test_first_passage_interpolates_and_flags():
    ts = np.linspace(0.0, 10.0, 11)
    assert sizing.first_passage(ts, 20.0 - ts, 12.5) == (pytest.approx(7.5), "")
    assert sizing.first_passage(ts, 20.0 + ts, 12.5) == (10.0, "horizon")
    p = 20.0 - ts
    p[5:] = np.nan
    assert sizing.first_passage(ts, p, 12.5) == (4.0, "failed")


DUTY_ARGS = ["--p-min", "8e6", "--p-max", "1.5e7", "--volume", "5e-4"]


@pytest.mark.parametrize(
    "args, words",
    [
        (["--p-min", "2e7", "--p-max", "1.5e7", "--volume", "5e-4"], ("--p-max", "--p-min")),
        (["--p-min", "8e6", "--p-max", "1.5e7", "--volume", "-1"], ("--volume", "> 0")),
        ([*DUTY_ARGS, "--t-min", "300"], ("--t-min", "--t-max")),
        ([*DUTY_ARGS, "--t-min", "300", "--t-max", "280"], ("--t-min", "<=")),
        ([*DUTY_ARGS, "--precharge", "2e7"], ("--precharge",)),
    ],
)
def test_bad_duty_is_one_line(capsys, args, words):
    assert cli.main(["size", str(CONFIGS / "piston_100mm.toml"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(w in err for w in words), err


def _numbers(text):
    return [float(x) for x in re.findall(r"[-+]?\d+\.?\d*(?:e[-+]?\d+)?", text)]


def _quoted_output(command_start):
    """The ```text block that follows the ```bash block starting with `command_start` on
    docs/sizing.md."""
    page = (ROOT / "docs" / "sizing.md").read_text()
    m = re.search(re.escape(command_start) + r"[^\n]*\n```\n\n```text\n(.*?)```", page, re.S)
    assert m, f"no quoted output after {command_start!r}"
    return m.group(1)


def test_precharge_output_is_quoted_on_the_page(capsys):
    for args in (
        ["--to", "253.15", "273.15", "293.15", "313.15", "333.15"],
        ["--pressure", "15e6", "--to", "253.15", "333.15"],
    ):
        assert cli.main(["precharge", "configs/piston_100mm.toml", *args]) == 0
        out = capsys.readouterr().out
        quoted = _quoted_output("jaxacc precharge configs/piston_100mm.toml " + " ".join(args))
        assert out.strip() == quoted.strip()


def test_size_numbers_on_the_page_are_the_commands(sized_100mm):
    """The page's table, number by number, against the test run of the same command (the
    duty of tests/test_sizing.py is the page's), to 1e-3 (the bracket)."""
    quoted = _quoted_output("jaxacc size configs/piston_100mm.toml")
    out = (sized_100mm / "stdout.txt").read_text()
    got = out[out.index("duty:") :]
    a, b = _numbers(quoted), _numbers(got)
    assert len(a) == len(b)
    np.testing.assert_allclose(b, a, rtol=1e-3)
