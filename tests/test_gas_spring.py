"""A prescribed piston position (`[input] kind = "position"`, docs/model.md): the gas spring,
its physics against closed forms, its config checks, and the model against real measurements
(the MBARI gas-spring logs, decimated to 10 Hz in tests/data/mbari/, Apache 2.0).

The measurement tests run on the first SHORT seconds of each log: identified on the 2021 log
(it starts during a stroke: its first second is dropped and its initial gas temperature is
free; its pressure channels lag the position and are shifted back, experiments/mbari_delay.py),
predicted on the 2022 log from its first pressure sample (gas at rest: T_gas(0) = ambient; the
thermal time constant scaled with the charge), against the source's polytropic model fitted
the same way. The full logs:
experiments/mbari_study.py (docs/validation.md, "Against measurements").
"""

import csv
import importlib.util
import json
import math

import equinox as eqx
import numpy as np
import pytest
from helpers import DATA, ROOT

import jaxacc
from jaxacc.apps import cli
from jaxacc.errors import ConfigError, DataError
from jaxacc.io.config import from_dict, load
from jaxacc.physics import gas

MBARI = DATA / "mbari"
FIT_LOG = MBARI / "2021.07.26T10.51.44_10Hz.exp"
PREDICT_LOG = MBARI / "2022.01.28T16.46.31_10Hz.exp"
SHORT = 100.0  # [s] of each log: the first three strokes


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    import sys

    sys.path.insert(0, str(ROOT / "experiments"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "experiments"))
    return module


@pytest.fixture(scope="module")
def mi():
    return _script("mbari_import")


@pytest.fixture(scope="module")
def study():
    return _script("mbari_study")


def _spring(tmp_path, x, t, tau, model="ideal", extra="", charge="gas_pressure = 5.0e5"):
    """A gas spring of 0.01 m^2 and V_g0 = 20 L driven by x(t); returns its Config."""
    np.savetxt(tmp_path / "x.csv", np.column_stack([t, x]), delimiter=",", header="t,x",
               comments="")  # fmt: skip
    text = f"""
[input]
kind = "position"
file = "x.csv"
[geometry]
piston_diameter = {math.sqrt(0.04 / math.pi)!r}
gas_volume = 0.02
[gas]
model = "{model}"
thermal_time_constant = {tau!r}
[ambient]
temperature = 293.15
[initial]
{charge}
[simulation]
duration = {float(t[-1])!r}
sample_rate = 10.0
rtol = 1e-9
atol = 1e-9
{extra}"""
    (tmp_path / "spring.toml").write_text(text)
    return load(tmp_path / "spring.toml")


def _isentrope_end():
    """T1 [K] of ideal gas compressed 20 L -> 10 L from 293.15 K without heat exchange:
    int c_v0(T)/T dT = R ln(V0/V1) (eq. 3 by quadrature, an independent reference)."""
    from scipy.integrate import quad
    from scipy.optimize import brentq

    def entropy(T1):
        return quad(lambda T: float(gas.cv_ideal(T)) / T, 293.15, T1)[0] - gas.R * math.log(2.0)

    return brentq(entropy, 293.15, 600.0, xtol=1e-10)


def test_adiabatic_and_isothermal_limits(tmp_path):
    """Ideal gas compressed 20 L -> 10 L in 1 s: with tau = 1e7 s the end temperature is the
    isentrope's (`_isentrope_end`); with tau = 1e-4 s the pressure is m R T_amb / V at every
    sample."""
    t = np.linspace(0.0, 1.0, 11)
    x = np.linspace(0.0, 1.0, 11)  # A x: 0 .. 10 L
    sim = eqx.filter_jit(jaxacc.simulate)
    cfg = _spring(tmp_path, x, t, 1e7)
    sol = sim(cfg.model, cfg.params, cfg.settings)
    assert int(sol.status) == 0
    assert sorted(sol.outputs) == sorted(["x", "v", "p_gas", "V_gas", "T_amb"])
    np.testing.assert_allclose(sol.series("V_gas"), 0.02 - 0.01 * x, rtol=1e-12)
    np.testing.assert_allclose(sol.series("v")[:-1], 1.0, rtol=1e-12)

    T1 = _isentrope_end()
    assert float(sol.series("T_gas")[-1]) == pytest.approx(T1, rel=1e-6)
    assert float(sol.series("p_gas")[0]) == pytest.approx(5.0e5, rel=1e-12)  # the charge

    cfg = _spring(tmp_path, x, t, 1e-4)
    sol = sim(cfg.model, cfg.params, cfg.settings)
    mRT = 5.0e5 * 0.02
    np.testing.assert_allclose(sol.series("p_gas"), mRT / (0.02 - 0.01 * x), rtol=2e-4)


def test_config_checks(tmp_path, capsys):
    t, x = np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 2.5])  # 2.5 m: V = -5 L
    with pytest.raises(ConfigError, match="x reaches 2.5 m"):
        _spring(tmp_path, x, t, 1.0)
    x = np.array([0.0, 1.0, 0.0])
    cfg = _spring(tmp_path, x, t, 1.0, extra="[friction]\ncoulomb = 1.0\n")  # noted, ignored
    assert cfg.params.friction is None
    assert "ignored: [friction]" in capsys.readouterr().err
    raw = {k: v for k, v in cfg.raw.items() if k != "friction"}
    with pytest.raises(ConfigError, match="initial.gas_pressure: give either"):
        from_dict({**raw, "gas": {**raw["gas"], "mass": 0.1}}, tmp_path)
    raw = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml").raw
    raw = {**raw, "initial": {"gas_pressure": 5e5}}
    with pytest.raises(ConfigError, match='only for \\[input\\] kind = "position"'):
        from_dict(raw, tmp_path)


def test_importer_reproduces_the_source_volumes(tmp_path, mi, capsys):
    """The importer's chambers give the source's volumes, upper Vd_u + 0.0127 x_m and lower
    Vd_l + 0.0115 (2.03 - x_m), x_m the logged position in inches times 0.0254: through a
    config and `jaxacc simulate`'s trajectory.csv (upper) and the loaded config's position
    input (lower)."""
    raw = np.loadtxt(FIT_LOG, comments="#")
    x_m = raw[:, 1] * 0.0254
    paths = mi.write_chambers(FIT_LOG, tmp_path / "log", every=1)
    assert len(paths) == 6
    for name, area, vd in (("upper", 0.0127, 0.0172), ("lower", 0.0115, 0.0546)):
        toml = tmp_path / "log" / f"{name}.toml"
        text = toml.read_text().replace("duration = 440.0", "duration = 20.0")
        text = text.replace("gas_volume = ", f"gas_volume = {mi.gas_volume(name, vd)!r}\n# ")
        toml.write_text(text)
        source = vd + area * (x_m if name == "upper" else 2.03 - x_m)
        p0 = raw[0, 3 if name == "upper" else 2] * 6894.757
        if name == "lower":
            cfg = load(toml)
            V = cfg.params.geometry.gas_volume_at(cfg.params.input(raw[:, 0]))
            np.testing.assert_allclose(V, source, rtol=1e-12)
            assert float(cfg.params.initial.gas_pressure) == pytest.approx(p0)
            continue
        assert cli.main(["simulate", str(toml), "--out", str(tmp_path / name)]) == 0
        traj = np.genfromtxt(tmp_path / name / "trajectory.csv", delimiter=",", names=True)
        assert traj.dtype.names == ("t", "x", "v", "T_gas", "p_gas", "V_gas")
        np.testing.assert_allclose(traj["V_gas"], source[: len(traj)], rtol=1e-12)
        assert traj["p_gas"][0] == pytest.approx(p0)
    assert "Traceback" not in capsys.readouterr().err


def _short(log, chamber, every=2):
    """One chamber over the first SHORT seconds, every `every`-th sample (5 Hz)."""
    d = log[chamber]
    keep = d["t"] <= SHORT
    return {k: v[keep][::every] for k, v in d.items()}


@pytest.fixture(scope="module")
def identified(tmp_path_factory, study):
    """Both chambers: BWR + tau (+ the initial temperature) identified on the short fit log,
    its prediction of the short other log (tau scaled with the charge: the conductance
    m c_v / tau carries over), and the polytropic model's of the same, as
    experiments/mbari_study.py runs them (`--align-fit fit --tau-scaling mass`). The fit log's
    pressure is shifted back by the delay that closed-form fits of both chambers find."""
    work = tmp_path_factory.mktemp("mbari")
    fit_log, delays = study.load_log(FIT_LOG, 1, skip=1.0, align="fit", fit_t0=True)
    pred_log, none = study.load_log(PREDICT_LOG, 1, align="fit")
    out = dict(delays=delays, predict_log_delays=none)
    for chamber in ("upper", "lower"):
        fit_d, pred_d = _short(fit_log, chamber), _short(pred_log, chamber)
        runs = {
            model: study.run_model(
                work / chamber / model,
                chamber,
                fit_d,
                pred_d,
                model,
                rtol=1e-6,
                iterations=8,
                fit_t0=True,
                tau_scaling="mass",
            )
            for model in ("bwr_tau", "polytropic")
        }
        row, _, diag = runs["bwr_tau"]
        out[chamber] = dict(row, diag=diag, poly=runs["polytropic"][0])
    return out


def test_pressure_delay_of_the_logs(identified, mi):
    """The 2021 log's pressure lags its position, the 2022 log's does not: the fits' delay
    (one for both channels) agrees within a sample (0.1 s) with the increment correlation of
    the lower chamber, whose pressure follows the piston at once (0.3 s, `pressure_lag`)."""
    assert identified["delays"]["lower"] == pytest.approx(0.3, abs=0.1 + 1e-9)
    assert identified["predict_log_delays"] == dict(upper=0.0, lower=0.0)
    lower = mi.chamber(mi.read_exp(FIT_LOG), "lower")
    assert mi.pressure_lag(lower) * 0.1 == pytest.approx(0.3, abs=0.1 + 1e-9)


def test_log_delay_recovers_a_known_delay(mi):
    """`mbari_delay.log_delay` on a synthetic two-chamber log: pressures of the closed-form
    ideal gas + tau spring (tau 6 s, dead volumes 24 L and 52 L, 200 Pa noise) driven by
    20 s strokes at 10 Hz, delayed by 3 samples behind the position: the delay found is 3;
    undelayed, 0."""
    delay = _script("mbari_delay")
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 120.0, 0.1)
    x_m = 0.1 + 1.8 * np.abs(((t / 20.0) % 2.0) - 1.0)  # triangle, 0.1-1.9 m
    for k in (3, 0):
        log = {}
        for name, dead, p0 in (("upper", 0.024, 5.0e5), ("lower", 0.052, 12.0e5)):
            x = mi.STROKE - x_m if name == "upper" else x_m
            v_g0 = mi.gas_volume(name, dead)
            p = delay.ideal_tau(t, v_g0 - mi.CHAMBERS[name][1] * x, p0, 6.0, mi.AMBIENT)
            p = np.concatenate([np.full(k, p[0]), p[: len(p) - k]]) + rng.normal(0, 200.0, len(t))
            log[name] = dict(t=t, x=x, p_gas=p)
        assert delay.log_delay(log)[0] == k


@pytest.mark.parametrize("chamber", ["upper", "lower"])
def test_fit_on_measured_log(identified, chamber):
    """The fitted pressure within 0.75 % (RMS) of the log's pressure range; a dead volume
    within the source's quoted range widened by 1.5; honest diagnostics: the residuals of a
    real log are not white, the fit says so and inflates its stds."""
    r = identified[chamber]
    assert r["fit"]["rms"] <= 0.75, r["fit"]
    lo, hi = dict(upper=(0.0172, 0.0266), lower=(0.0363, 0.0546))[chamber]
    assert lo / 1.5 <= r["dead_volume"] <= hi * 1.5, r["dead_volume"]
    assert any("not white" in w for w in r["diag"]["warnings"])
    # correlated residuals: the stds are inflated (fitting.diagnostics.correlation_inflation)
    assert r["diag"]["std_inflation"] > 3.0
    assert any("inflated" in w for w in r["diag"]["warnings"])


@pytest.mark.parametrize("chamber", ["upper", "lower"])
def test_prediction_beats_the_polytropic_model(identified, chamber):
    """The other log, from its first pressure sample: RMS within 1.5 % of its range and at
    least 3x below the source's polytropic two-exponent model identified the same way."""
    r = identified[chamber]
    assert r["predict"]["rms"] <= 1.5, r["predict"]
    assert r["predict"]["rms"] * 3.0 <= r["poly"]["predict"]["rms"], (r["predict"], r["poly"])


def test_position_measurement_checks(tmp_path, mi):
    """A gas spring's measurement (t, x, p_gas) needs a position config, and vice versa."""
    from jaxacc.io.measurements import experiment, read_measurement

    t = np.arange(30) * 0.1
    x = 0.5 * np.sin(t)
    np.savetxt(tmp_path / "m.csv", np.column_stack([t, x, 5e5 + 0 * t]), delimiter=",",
               header="t,x,p_gas", comments="")  # fmt: skip
    m = read_measurement(tmp_path / "m.csv")
    assert m.quantity == "position" and list(m.channels) == ["p_gas"]
    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    with pytest.raises(DataError, match="gas spring's log"):
        experiment(cfg, m)


def test_sweep_and_montecarlo_of_a_gas_spring(tmp_path):
    """`sweep` and `montecarlo` take a gas spring, with the gas side's metrics only. The same
    compression 20 L -> 10 L in 1 s: at tau = 1e-4 s the piston work and the heat to the wall
    are both the isotherm's p0 V0 ln 2; at tau = 1e7 s no heat leaves and the work is the
    isentrope's internal-energy rise m int c_v0 dT (`_isentrope_end`). A member whose volume the
    table drives to zero is not simulated (invalid, the rule named). Every Monte Carlo sample
    (tau drawn lognormal about 0.3 s) does a work between the isotherm's and the isentrope's and
    loses heat; its bands follow p_gas, x, T_gas (no p_hyd)."""
    from scipy.integrate import quad

    from jaxacc.solve import metrics as M
    from jaxacc.studies import montecarlo, sweep

    t = np.linspace(0.0, 1.0, 11)
    cfg = _spring(
        tmp_path,
        t,
        t,
        0.3,
        extra='[uncertainty]\n"gas.thermal_time_constant" = { dist = "lognormal", sigma = 0.5 }',
    )
    values = {"gas.thermal_time_constant": [1e-4, 1e7], "geometry.gas_volume": [0.02, 0.009]}
    res = sweep.run(cfg, values, tmp_path / "sweep", progress=False, plots=False)
    assert (res["n_ok"], res["n_failed"]) == (2, 2)
    rows = list(csv.DictReader((tmp_path / "sweep" / "sweep.csv").open()))
    assert list(rows[0])[2:-3] == list(M.GAS_SPRING_NAMES)  # no p_hyd, stroke, friction
    bad = [r for r in rows if r["geometry.gas_volume"] == "0.009"]
    assert all(r["status"] == "6" and "is not positive" in r["cause"] for r in bad), bad
    iso, adia = (r for r in rows if r["geometry.gas_volume"] == "0.02")
    pv = 5.0e5 * 0.02
    assert float(iso["work_in"]) == pytest.approx(pv * math.log(2.0), rel=1e-3)
    assert float(iso["heat_out"]) == pytest.approx(pv * math.log(2.0), rel=1e-3)
    T1 = _isentrope_end()
    u_rise = pv / (gas.R * 293.15) * quad(lambda T: float(gas.cv_ideal(T)), 293.15, T1)[0]
    assert float(adia["work_in"]) == pytest.approx(u_rise, rel=1e-5)
    assert abs(float(adia["heat_out"])) < 1e-5 * u_rise
    assert float(adia["T_gas_max"]) == pytest.approx(T1, rel=1e-6)

    # the block of the sweep's (4 cases): one compiled program for both studies
    res = montecarlo.run(
        cfg, 4, out=tmp_path / "mc", block=4, progress=False, sensitivity=False, plots=False
    )
    assert res["n_ok"] == 4
    samples = list(csv.DictReader((tmp_path / "mc" / "samples.csv").open()))
    for r in samples:
        assert pv * math.log(2.0) < float(r["work_in"]) < u_rise, r
        assert float(r["heat_out"]) > 0.0, r
    header = (tmp_path / "mc" / "bands.csv").read_text().splitlines()[0].split(",")
    assert {h.rsplit("_q", 1)[0] for h in header[1:-1]} == {"p_gas", "x", "T_gas"}


def _leaking_spring(t, k, tau, t_amb=293.15, p0=5.0e5, v0=0.02, area=0.01):
    """An independent reference: an ideal gas spring (eqs. 1-3 with c_v0(T)) driven by x(t) =
    0.5 (1 - cos(2 pi t / 10 s)) m, leaking dm/dt = -k (p - 101325 Pa), solved by scipy's
    LSODA at rtol 1e-10. Returns x, p_gas, gas mass and the mass rate at the times t."""
    from scipy.integrate import solve_ivp

    w = 2 * math.pi / 10.0

    def rhs(s, y):
        T, m = y
        V, dV = v0 - area * 0.5 * (1 - math.cos(w * s)), -area * 0.5 * w * math.sin(w * s)
        dm = -k * (m * gas.R * T / V - 101325.0)
        dnu = dV / m - V * dm / m**2
        return [(t_amb - T) / tau - gas.R * T / float(gas.cv_ideal(T)) * m / V * dnu, dm]

    m0 = p0 * v0 / (gas.R * t_amb)
    T, m = solve_ivp(
        rhs, (0, t[-1]), [t_amb, m0], t_eval=t, rtol=1e-10, atol=[1e-9, 1e-14], method="LSODA"
    ).y
    x = 0.5 * (1 - np.cos(w * t))
    p = m * gas.R * T / (v0 - area * x)
    return x, p, m, -k * (p - 101325.0)


def test_monitor_recovers_a_gas_spring_leak(tmp_path, capsys):
    """`jaxacc monitor` on a gas spring's stream t, x, p_gas (5 Hz, 20 s, 200 Pa noise) from a
    spring that loses 8 % of its gas (`_leaking_spring`), with a config that knows of no leak
    and a time constant 5 s for the true 3 s: the gas-only filter recovers the mass rate and the
    mass within 3 std and 2 %, the time constant within 5 %, raises the low-charge alarm, and
    writes no friction columns."""
    t = np.arange(0.0, 20.0 + 1e-9, 0.2)
    x, p, m, rate = _leaking_spring(t, 8e-10, 3.0)
    noisy = p + np.random.default_rng(1).normal(0.0, 200.0, p.shape)
    np.savetxt(tmp_path / "stream.csv", np.column_stack([t, x, noisy]), delimiter=",",
               header="t,x,p_gas", comments="")  # fmt: skip
    cfg = _spring(tmp_path, x, t, 5.0)
    out = tmp_path / "out"
    args = ["monitor", str(cfg.path), "--data", str(tmp_path / "stream.csv"), "--out", str(out)]
    assert cli.main(args) == 0
    assert "1 alarms" in capsys.readouterr().out
    summary = json.loads((out / "monitor.json").read_text())
    f = summary["final"]
    assert summary["not_estimable"] == {} and summary["warnings"] == []
    for name, truth in (("gas_mass_rate", rate[-1]), ("gas_mass", m[-1])):
        assert abs(f[name] - truth) <= 3 * f[name + "_std"], (name, f[name], truth)
        assert f[name] == pytest.approx(truth, rel=0.02), name
    assert f["thermal_time_constant"] == pytest.approx(3.0, rel=0.05)
    header = (out / "estimates.csv").read_text().splitlines()[0]
    assert "friction" not in header and "gas_mass_rate_std" in header
