"""Honest fit diagnostics (`fitting.diagnostics`, docs/fit-diagnostics.md): reduced chi-square,
chi-square
per channel, whiteness, bounds, profile likelihood; `jaxacc fit` refusing bad input and resumes.

Data: the virtual rig of `fitting/cases.py` on the 100 mm config with the truth of
`tests/test_fitting.py` (the same runs, sine 2 s and step 4 s at 250 Hz, the same start, so the
compiled problem is shared with that file within a session), noise seed 0.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import FREE, RUNS, START, TRUTH
from scipy import stats

from fitting import diagnostics, loss, optimize
from fitting.report import dumps_toml, fitted_config
from jaxacc.apps.cli import main
from jaxacc.io import measurements as data
from jaxacc.physics import parameters as P
from jaxacc.studies import rig

SEED = 0


def _with(cfg, values, **model):
    cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, values))
    if model:
        raw = {k: dict(v) if isinstance(v, dict) else v for k, v in cfg.raw.items()}
        raw["gas"].update(model)
        from jaxacc.io.config import from_dict

        cfg = from_dict(raw, Path(cfg.path).parent, cfg.path)
        cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, values))
    return cfg


def _measurements(cols):
    out = []
    for run, c in cols.items():
        inp = "q" if "q" in c else "p_line"
        kind = "flow" if inp == "q" else "pressure"
        channels = {k: c[k] for k in data.CHANNELS if k in c}
        out.append(data.Measurement(Path(f"{run}.csv"), c["t"], kind, c[inp], None, channels))
    return out


@pytest.fixture(scope="module")
def rig_data(config_100mm):
    """Noisy rig runs of the truth (BWR gas, as the config): `{run: columns}`."""
    truth = _with(config_100mm, TRUTH)
    return {
        r: rig.add_noise(rig.truth(truth, r, d, frequency=0.5), r, SEED) for r, d in RUNS.items()
    }


@pytest.fixture(scope="module")
def fitted(config_100mm, rig_data):
    """The truth's data fitted from START (4 free parameters): (problem, result, assessment)."""
    cfg = _with(config_100mm, START)
    pr = loss.Problem([data.experiment(cfg, m) for m in _measurements(rig_data)], FREE)
    res = optimize.fit(pr, iterations=12, progress=False)
    return pr, res, diagnostics.assess(pr, res)


def _true_u(pr):
    """u of every unknown at the truth: the parameters, and the nuisance offsets that move each
    experiment's first measured x to the true initial position of its rig run."""
    u = pr.u0(TRUTH)
    stroke = float(pr.experiments[0].params.geometry.stroke)
    x0 = {"sine": 0.1 * stroke, "step": 0.3 * stroke}
    for j, i in enumerate(pr.nuisance):
        e = pr.experiments[i]
        first = float(e.params.initial.position)
        u[len(pr.free) + j] = (x0[Path(e.name).stem] - first) / loss.POSITION_SCALE
    return u


def test_reduced_chi_square_one_at_truth(config_100mm, rig_data, fitted):
    """At the true parameters, with the rig's true noise level (white noise plus quantisation,
    q / sqrt(12)), the loss is chi-square with N degrees of freedom: the reduced chi-square lies
    within 4 sqrt(2 / N) of 1 (a false failure has probability 6e-5), every channel's chi2 / n
    within 4 sqrt(2 / n), and no residual channel is flagged as non-white."""
    s = rig.Sensors()
    sigma = {
        c: math.hypot(s.noise(c), s.resolution(c) / math.sqrt(12)) for c in rig.Sensors.channels
    }
    cfg = _with(config_100mm, START)
    pr = loss.Problem([data.experiment(cfg, m) for m in _measurements(rig_data)], FREE, sigma)
    (r, status), _ = pr.jacobian(_true_u(pr))
    assert int(status) == 0
    g = diagnostics.goodness(pr, np.asarray(r))
    n_res = pr.n_residuals
    assert abs(g["reduced_chi_square"] - 1.0) < 4 * math.sqrt(2 / n_res), g["reduced_chi_square"]
    for name, chans in g["chi_square"].items():
        n = len(pr.experiments[[e.name for e in pr.experiments].index(name)].t)
        for c, v in chans.items():
            assert abs(v - 1.0) < 4 * math.sqrt(2 / n), (name, c, v)
    assert g["warnings"] == []
    assert all(w["white"] for ch in g["whiteness"].values() for w in ch.values())


def test_fit_at_noise_level_is_not_flagged(fitted):
    """The fit from START: reduced chi-square (with the noise estimated from the data) below the
    limit, white residuals, no goodness-of-fit or bound warning."""
    pr, res, diag = fitted
    assert diag["reduced_chi_square"] < diagnostics.CHI2_LIMIT
    assert not any("does not explain" in w or "not white" in w for w in diag["warnings"])
    assert not any("bound" in w for w in diag["warnings"])
    assert np.all(np.isfinite(diag["std"]))


@pytest.mark.slow
def test_profile_intervals_cover_truth(fitted):
    """Profile-likelihood 95 % intervals (the other parameters re-optimised) contain both the
    estimate and the truth, and are of the width the Gauss-Newton std implies (1.96 std each
    side for a quadratic loss) within a factor 3."""
    pr, res, diag = fitted
    keys = ["friction.static", "gas.thermal_time_constant"]
    diag = diagnostics.assess(pr, res, profile_keys=keys)
    assert diag["profile"].keys() == set(keys)
    for k, p in diag["profile"].items():
        i = FREE.index(k)
        assert p["low"] is not None and p["high"] is not None, (k, p)
        assert p["low"] < res["values"][k] < p["high"], (k, p)
        assert p["low"] < TRUTH[k] < p["high"], (k, p, res["values"][k])
        half = 0.5 * (p["high"] - p["low"])
        gn = 1.96 * diag["std"][i]  # the std is scaled by the reduced chi-square already
        assert gn / 3 < half < 3 * gn, (k, half, gn)


@pytest.mark.slow
def test_wrong_gas_model_is_flagged(config_100mm, rig_data):
    """BWR data fitted with the ideal-gas model: the pressure level cannot be matched by the
    friction and heat-transfer parameters, so the reduced chi-square is far above 1.5, the
    warning says the model does not explain the data, and the residuals are not white."""
    cfg = _with(config_100mm, START, model="ideal")
    pr = loss.Problem([data.experiment(cfg, m) for m in _measurements(rig_data)], FREE)
    res = optimize.fit(pr, iterations=6, progress=False)
    g = diagnostics.goodness(pr, res["r"])
    assert g["reduced_chi_square"] > diagnostics.CHI2_LIMIT
    assert any(diagnostics.MSG_CHI2 in w for w in g["warnings"])
    assert any(not w["white"] for w in g["whiteness"]["sine.csv"].values())
    assert g["chi_square"]["sine.csv"]["p_gas"] > diagnostics.CHI2_LIMIT


def test_bounds_of_transforms(config_100mm):
    """A log-transformed parameter more than BOUND_DECADES from its start, or a logit one within
    LOGIT_EDGE of an end, is at a bound: std NaN (null in report.json) and a warning naming it;
    inside, nothing changes."""
    from fitting.transforms import FreeParameters

    free = FreeParameters(config_100mm.params, ["friction.viscous", "geometry.inclination"])
    std, msgs = diagnostics.bounds_check(free, np.array([math.log(1e-4), 20.0]), [1.0, 2.0])
    assert np.all(np.isnan(std)) and len(msgs) == 2
    assert "friction.viscous" in msgs[0] and "lower bound (0)" in msgs[0]
    assert "geometry.inclination" in msgs[1] and "upper bound (1.5708)" in msgs[1]
    std, msgs = diagnostics.bounds_check(free, np.array([math.log(1e-2), 5.0]), [1.0, 2.0])
    assert list(std) == [1.0, 2.0] and msgs == []


def test_whiteness_statistics():
    """The lag-1 and runs z-scores: N(0, 1) on white noise (|z| < 4), far out on a random walk."""
    rng = np.random.default_rng(3)
    e = rng.standard_normal(2000)
    assert abs(diagnostics.lag1(e)[1]) < 4 and abs(diagnostics.runs_z(e)[1]) < 4
    walk = np.cumsum(e) / 10
    assert diagnostics.lag1(walk)[1] > 10 and diagnostics.runs_z(walk)[1] < -10
    # the runs test's mean and variance against its exact permutation distribution (scipy-free
    # formula vs a Monte Carlo of shuffled signs)
    s = np.array([1.0] * 30 + [-1.0] * 20)
    runs = [diagnostics.runs_z(rng.permutation(s))[0] for _ in range(4000)]
    mu = 2 * 30 * 20 / 50 + 1
    assert np.mean(runs) == pytest.approx(mu, abs=0.15)
    assert np.var(runs) == pytest.approx((mu - 1) * (mu - 2) / 49, rel=0.1)


def test_chi2_threshold_small_samples():
    """For few residuals the limit is the chi-square 0.999 quantile per dof, not 1.5."""
    for dof in (5, 20, 10_000):
        expect = max(diagnostics.CHI2_LIMIT, stats.chi2.ppf(0.999, dof) / dof)
        assert diagnostics.chi2_threshold(dof) == pytest.approx(expect, rel=0.02)


# --- through the command line ---------------------------------------------------------------


@pytest.fixture(scope="module")
def files(tmp_path_factory, config_100mm, rig_data):
    """Measurement CSVs: the rig runs of the truth, and as `low_precharge` the pressures of the
    sine run of an accumulator with a 3.5 MPa precharge (the config says 5 MPa); configs: `start`
    (START values) and `start2` (F_C 146 N)."""
    d = tmp_path_factory.mktemp("fitcli")
    csv = {r: rig.write_csv(d / f"{r}.csv", c) for r, c in rig_data.items()}
    low = _with(config_100mm, {**TRUTH, "gas.precharge_pressure": 3.5e6})
    cols = rig.truth(low, "sine", RUNS["sine"], frequency=0.5, channels=("p_gas", "p_hyd"))
    csv["low_precharge"] = rig.write_csv(d / "low_precharge.csv", rig.add_noise(cols, "sine"))
    cfgs = {}
    for name, values in {"start": START, "start2": {**START, "friction.coulomb": 146.0}}.items():
        cfgs[name] = d / f"{name}.toml"
        cfgs[name].write_text(dumps_toml(fitted_config(config_100mm, values)))
    return d, csv, cfgs


@pytest.fixture(scope="module")
def bound_fit(files):
    """`jaxacc fit` of initial.position alone (logit transform on [0, stroke], from 10 % of the
    stroke) to the `low_precharge` pressures: with the config's 5 MPa precharge every simulated
    pressure is above the data for any x0 > 0 and falls with x0, so the estimate runs to the
    lower end x0 = 0. Returns (exit code, stderr, out dir, data args)."""
    d, csv, cfgs = files
    out = d / "bound"
    data_args = ["--data", str(csv["low_precharge"])]
    args = ["fit", str(cfgs["start"]), *data_args, "--free", "initial.position"]
    args += ["--out", str(out), "--iterations", "12"]
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(args)
    return code, err.getvalue(), out, data_args


def test_parameter_at_bound_std_null(bound_fit):
    code, err, out, _ = bound_fit
    assert code == 0
    rep = json.loads((out / "report.json").read_text())
    p = rep["parameters"]["initial.position"]
    assert p["value"] < diagnostics.LOGIT_EDGE * 0.242
    assert p["std"] is None
    assert any("initial.position" in w and "lower bound (0)" in w for w in rep["warnings"])
    assert "ran to the lower bound" in err
    # the misfit that drives it there is flagged too
    assert rep["reduced_chi_square"] > diagnostics.CHI2_LIMIT
    assert rep["chi_square"].keys() == {str(Path(out).parent / "low_precharge.csv")}
    assert (out / "fit.png").stat().st_size > 10_000


def _one_line_error(capsys, argv, *words):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("jaxacc: error:"), err
    for w in words:
        assert w in err, (w, err)


def test_resume_with_other_data_or_keys_refused(files, bound_fit, capsys):
    d, csv, cfgs = files
    out, same = str(bound_fit[2]), bound_fit[3]
    base = ["fit", str(cfgs["start"]), "--out", out, "--resume"]
    other_data = ["--data", str(csv["sine"])]
    free = ["--free", "initial.position"]
    _one_line_error(capsys, base + other_data + free, "other data")
    _one_line_error(
        capsys, base + same + ["--free", "friction.coulomb"], "free keys", "initial.position"
    )
    argv = ["fit", str(cfgs["start2"]), "--out", out, "--resume", *same, *free]
    _one_line_error(capsys, argv, "another config")


def _table(n, const=False, big=False):
    t = np.arange(n) * 0.01
    p = 5e6 + 1e4 * np.sin(t) if not const else np.full(n, 5e6)
    if big:
        p[7] = 1e300
    rows = [f"{a:.6g},0,{b:.17g}" for a, b in zip(t, p, strict=True)]
    return "t,q,p_gas\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize(
    "text, words",
    [
        (_table(3), ("3 data rows", "at least")),
        (_table(50, const=True), ("column 'p_gas'", "constant")),
        (_table(50, big=True), ("row 9", "column 'p_gas'", "1e+300")),
    ],
)
def test_degenerate_data_refused(files, capsys, tmp_path, text, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    argv = ["fit", str(files[2]["start"]), "--data", str(path), "--free", "friction.coulomb"]
    _one_line_error(capsys, argv + ["--out", str(tmp_path / "o")], "bad.csv", *words)


@pytest.mark.parametrize("option, value", [("--iterations", "-1"), ("--adam", "-5")])
def test_negative_counts_refused(files, capsys, tmp_path, option, value):
    d, csv, cfgs = files
    argv = ["fit", str(cfgs["start"]), "--data", str(csv["sine"]), "--free", "friction.coulomb"]
    _one_line_error(capsys, argv + [option, value, "--out", str(tmp_path)], option, value)


def test_correlated_residuals_inflate_the_stds():
    """`correlation_inflation` against the spread it predicts: the least-squares estimate of a
    constant under AR(1) noise (rho = 0.98, the lag-1 autocorrelation of a real log's
    residuals) over 300 realisations. The Gauss-Newton std, which treats the residuals as
    independent, is several times too small; inflated by the factor from each realisation's
    own residuals it matches the empirical spread within 25 %. White residuals: factor 1."""
    from scipy.signal import lfilter

    from fitting.diagnostics import correlation_inflation, lag1

    rng = np.random.default_rng(0)
    n, rho = 2000, 0.98
    estimates, gauss_newton, inflated = [], [], []
    for _ in range(300):
        e = lfilter([1.0], [1.0, -rho], rng.normal(size=n))
        a = e.mean()  # the least-squares constant
        r = e - a
        std = math.sqrt(float(r @ r) / (n - 1) / n)
        white = {"log": {"p": {"white": False, "lag1": lag1(r)[0]}}}
        factor, msgs = correlation_inflation(white)
        assert len(msgs) == 1 and "inflated" in msgs[0]
        estimates.append(a)
        gauss_newton.append(std)
        inflated.append(std * math.sqrt(factor))
    spread = float(np.std(estimates))
    assert spread > 4.0 * float(np.mean(gauss_newton))
    assert float(np.mean(inflated)) == pytest.approx(spread, rel=0.25)
    assert correlation_inflation({"log": {"p": {"white": True, "lag1": 0.5}}}) == (1.0, [])
