"""A prescribed piston position (`[input] kind = "position"`, docs/model.md): the gas spring,
its physics against closed forms, its config checks, and the model against real measurements
(the MBARI gas-spring logs, decimated to 10 Hz in tests/data/mbari/, Apache 2.0).

The measurement tests run on the first SHORT seconds of each log: identified on the 2021 log
(it starts during a stroke: its first second is dropped and its initial gas temperature is
free; its pressure lags the position and is shifted back, `mbari_import.pressure_lag`),
predicted on the 2022 log from its first pressure sample (gas at rest: T_gas(0) = ambient),
against the source's polytropic model fitted the same way. The full logs:
experiments/mbari_study.py (docs/validation.md, "Against measurements").
"""

import importlib.util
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


def test_adiabatic_and_isothermal_limits(tmp_path):
    """Ideal gas compressed 20 L -> 10 L in 1 s: with tau = 1e7 s the end temperature is the
    isentrope's, int c_v0(T)/T dT = R ln(V0/V1) (eq. 3 by quadrature, an independent
    reference); with tau = 1e-4 s the pressure is m R T_amb / V at every sample."""
    from scipy.integrate import quad
    from scipy.optimize import brentq

    t = np.linspace(0.0, 1.0, 11)
    x = np.linspace(0.0, 1.0, 11)  # A x: 0 .. 10 L
    sim = eqx.filter_jit(jaxacc.simulate)
    cfg = _spring(tmp_path, x, t, 1e7)
    sol = sim(cfg.model, cfg.params, cfg.settings)
    assert int(sol.status) == 0
    assert sorted(sol.outputs) == sorted(["x", "v", "p_gas", "V_gas", "T_amb"])
    np.testing.assert_allclose(sol.series("V_gas"), 0.02 - 0.01 * x, rtol=1e-12)
    np.testing.assert_allclose(sol.series("v")[:-1], 1.0, rtol=1e-12)

    def entropy(T1):
        return quad(lambda T: float(gas.cv_ideal(T)) / T, 293.15, T1)[0] - gas.R * math.log(2.0)

    T1 = brentq(entropy, 293.15, 600.0, xtol=1e-10)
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


def _short(log, every=2):
    """The lower chamber over the first SHORT seconds, every `every`-th sample (5 Hz)."""
    d = log["lower"]
    keep = d["t"] <= SHORT
    return {k: v[keep][::every] for k, v in d.items()}


@pytest.fixture(scope="module")
def identified(tmp_path_factory, study):
    """The lower chamber: BWR + tau (+ the initial temperature) identified on the short fit
    log, its prediction of the short other log, and the polytropic model's of the same.

    The upper chamber is left out: it misses the targets (fit 1.3 % RMS with BWR + tau on the
    full 2021 log, prediction 4.8 %; experiments/results/mbari_gas_spring.json), see
    docs/validation.md for why."""
    work = tmp_path_factory.mktemp("mbari")
    fit_log = _short(study.load_log(FIT_LOG, 1, skip=1.0, align=True)[0])
    pred_log = _short(study.load_log(PREDICT_LOG, 1)[0])
    values, problem, result, diag = study.fit_jaxacc(
        work / "fit", "lower", fit_log, "bwr_tau", 1e-6, 8, fit_t0=True
    )
    p_fit = np.asarray(problem.simulated(result["u"])[0]["p_gas"])
    values = {k: float(v) for k, v in values.items()}
    p_pred = study.simulate_jaxacc(work / "pred", "lower", pred_log, "bwr_tau", values, 1e-6)[0]
    q, poly = study.fit_polytropic("lower", fit_log, fit_t0=True)
    return dict(
        values=values,
        diag=diag,
        fit=study.errors(p_fit, fit_log["p_gas"]),
        predict=study.errors(p_pred, pred_log["p_gas"]),
        poly_predict=study.errors(poly(q, pred_log), pred_log["p_gas"]),
    )


def test_fit_on_measured_log(identified):
    """The fitted pressure within 0.75 % (RMS) of the log's pressure range; a dead volume
    within the source's quoted range widened by 1.5; honest diagnostics: the residuals of a
    real log are not white and the fit says so."""
    r = identified
    assert r["fit"]["rms"] <= 0.75, r["fit"]
    dead = r["values"]["geometry.gas_volume"] - 0.0115 * 2.03
    assert 0.0363 / 1.5 <= dead <= 0.0546 * 1.5, dead
    assert any("not white" in w for w in r["diag"]["warnings"])


def test_prediction_beats_the_polytropic_model(identified):
    """The other log, from its first pressure sample: RMS within 1.5 % of its range and at
    least 3x below the source's polytropic two-exponent model identified the same way."""
    r = identified
    assert r["predict"]["rms"] <= 1.5, r["predict"]
    assert r["predict"]["rms"] * 3.0 <= r["poly_predict"]["rms"], (r["predict"], r["poly_predict"])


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


@pytest.mark.parametrize("command", ["montecarlo", "monitor"])
def test_unsupported_commands_refuse_a_position_input(tmp_path, capsys, command):
    """`montecarlo` and `monitor` (and `sweep`) do not take a gas spring yet: one line, exit 2."""
    t = np.array([0.0, 1.0, 2.0])
    cfg = _spring(tmp_path, np.array([0.0, 1.0, 0.0]), t, 1.0)
    extra = ["--samples", "2"] if command == "montecarlo" else ["--data", str(tmp_path / "x.csv")]
    assert cli.main([command, str(cfg.path), *extra, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"jaxacc {command} does not support a gas spring" in err[0], err
