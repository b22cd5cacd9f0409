"""Condition monitoring (`jaxacc.monitor`, `jaxacc monitor`) on virtual-rig streams.

The rig (`jaxacc.monitor.scenarios.monitor_scenario`) simulates the true accumulator (which may
leak gas or have its friction drift) and adds sensor noise; the monitor gets the nominal config
only. The
targets of docs/monitor.md are checked on short runs here (the full 10-minute and 1-hour runs are in
experiments/monitor_study.py): precharge-equivalent RMSE within 1 % of nominal, the truth inside
+-3 reported std at least 90 % of the time, a low precharge alarmed within 60 s of the true
crossing, no alarm on a healthy run, a p_hyd-only stream, and bad input.
"""

import json

import numpy as np
import pytest
from helpers import CONFIGS

import jaxacc
from jaxacc.apps import cli
from jaxacc.monitor import scenarios
from jaxacc.monitor.filter import Monitor
from jaxacc.studies import rig

NOISE = {
    "p_hyd": scenarios.MONITOR_SENSORS.pressure_noise,
    "x": scenarios.MONITOR_SENSORS.position_noise,
}
# the rig's truth and the filter each compile for about a minute on 2 cores
slow = pytest.mark.slow


@pytest.fixture(scope="module")
def cfg():
    return jaxacc.load_config(CONFIGS / "piston_100mm.toml")


def _run(cfg, cols, channels=("p_hyd", "x")):
    mon = Monitor(cfg, channels, {c: NOISE[c] for c in channels})
    rows = [
        mon.update(cols["t"][k], cols["q"][k], {c: cols[c][k] for c in channels})[0]
        for k in range(len(cols["t"]))
    ]
    return mon, {k: np.array([r[k] for r in rows]) for k in rows[0] if k != "unidentified"}


@pytest.fixture(scope="module")
def leak(cfg):
    """A fast leak (8 % of the gas in 50 s), monitored for 50 s: the precharge crosses 95 %
    after about 30 s."""
    cols, truth = scenarios.monitor_scenario(cfg, "leak", 50.0, seed=1, leak_time=50.0)
    mon, est = _run(cfg, cols)
    return mon, est, truth


@pytest.fixture(scope="module")
def healthy(cfg):
    cols, truth = scenarios.monitor_scenario(cfg, "healthy", 50.0, seed=2)
    mon, est = _run(cfg, cols)
    return mon, est, truth


def _rmse_cover(est, truth, key="precharge_equivalent", after=10.0):
    sel = est["t"] >= after
    err = est[key][sel] - truth[key][sel]
    return np.sqrt(np.mean(err**2)), np.mean(np.abs(err) <= 3 * est[key + "_std"][sel])


@slow
@pytest.mark.parametrize("case", ["leak", "healthy"])
def test_precharge_equivalent_accurate_and_covered(case, request, cfg):
    mon, est, truth = request.getfixturevalue(case)
    rmse, cover = _rmse_cover(est, truth)
    nominal = float(cfg.params.gas.precharge_pressure)
    assert rmse < 0.01 * nominal  # the target: 1 % of nominal (here 50 kPa)
    assert cover >= 0.9
    assert rmse < 0.002 * nominal  # what the filter does on this rig (10 kPa sensor noise)


@slow
def test_leak_alarmed_within_60s_of_true_crossing(leak):
    mon, est, truth = leak
    t_cross = truth["t"][np.argmax(truth["precharge_equivalent"] < mon.alarm_threshold)]
    kinds = [a["kind"] for a in mon.alarms]
    assert kinds == ["precharge_low"]
    a = mon.alarms[0]
    assert t_cross <= a["t"] <= t_cross + 60.0
    assert a["value"] < a["threshold"] == pytest.approx(0.95 * 5.0e6)


@slow
def test_friction_and_time_constant_estimated(leak):
    mon, est, truth = leak
    for key in ("coulomb", "static", "thermal_time_constant"):
        err = est[key][-1] - truth[key][-1]
        assert abs(err) <= 3 * est[key + "_std"][-1], key
        assert est[key + "_std"][-1] < 0.1 * truth[key][-1], key
    assert mon.not_estimable() == {}


@slow
def test_no_alarm_when_healthy(healthy):
    mon, est, truth = healthy
    assert mon.alarms == []
    assert np.all(est["precharge_equivalent"] + 3 * est["precharge_equivalent_std"] > 4.75e6)


@slow
def test_cli_pressure_only_names_what_it_cannot_estimate(cfg, tmp_path, capsys):
    cols, truth = scenarios.monitor_scenario(cfg, "healthy", 5.0, seed=3)
    data = rig.write_csv(tmp_path / "stream.csv", {k: cols[k] for k in ("t", "q", "p_hyd")})
    out = tmp_path / "out"
    rc = cli.main(
        ["monitor", str(CONFIGS / "piston_100mm.toml"), "--data", str(data), "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert rc == 0
    summary = json.loads((out / "monitor.json").read_text())
    assert "x" in summary["not_estimable"]
    assert "cannot estimate x" in err
    assert json.loads((out / "alarms.json").read_text()) == []
    header = (out / "estimates.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == [
        "t",
        "gas_mass",
        "gas_mass_std",
        "precharge_equivalent",
        "precharge_equivalent_std",
    ]
    assert (out / "monitor.png").stat().st_size > 0


@pytest.mark.parametrize(
    "text, message",
    [
        ("t,q\n0,0\n0.02,0\n0.04,0\n", "no measured output"),
        ("t,q,p_hyd,pgas\n0,0,5e6,1\n0.02,0,5e6,1\n0.04,0,5e6,1\n", "unknown column 'pgas'"),
        ("t,q,p_hyd\n0,0,5e6\n0.04,0,5e6\n0.02,0,5e6\n", "row 4, column 't'"),
        ("t,p_hyd\n0,5e6\n0.02,5e6\n0.04,5e6\n", "needs one of the columns q, p_line"),
    ],
)
def test_cli_bad_stream_is_one_line_exit_2(tmp_path, capsys, text, message):
    data = tmp_path / "bad.csv"
    data.write_text(text)
    config = str(CONFIGS / "piston_100mm.toml")
    rc = cli.main(["monitor", config, "--data", str(data), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and message in err and str(data) in err
    assert not (tmp_path / "o").exists()


@slow
def test_one_step_transition_matches_a_tight_solve(cfg):
    """The filter's transition (one L-stable Kvaerno3 step per 20 ms sample interval) against
    `simulate` at rtol 1e-9 over the first 2 s of the duty cycle (from rest through the 1 s
    ramp to full flow: breakaway, sliding, gas compression), the filter's states chained from
    step to step. The discretisation error must be far below the sensor noise (measured:
    2.6 Pa, 5e-11 m, 4e-7 K over 5 s)."""

    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from jaxacc.io.measurements import with_input
    from jaxacc.monitor.filter import AUGMENTED
    from jaxacc.physics.parameters import Leakage

    t = np.arange(101) / 50.0
    q = scenarios.duty_cycle_flow(t, cfg)
    x0 = 0.1 * float(cfg.params.geometry.stroke)
    model, params = with_input(cfg, t, q, "flow", position=x0)
    leak = Leakage(coefficient=jnp.asarray(0.0), outside_pressure=jnp.asarray(101325.0))
    params = eqx.tree_at(lambda p: p.leakage, params, leak, is_leaf=lambda x: x is None)
    model = jaxacc.Accumulator.for_parameters(model.eos, params, energy=False)  # filter's states
    settings = jaxacc.Settings(duration=2.0, sample_rate=50.0, rtol=1e-9, atol=1e-11)
    sol = jaxacc.simulate(model, params, settings)
    assert int(sol.status) == 0
    mon = Monitor(cfg, ("p_hyd", "x"), NOISE)
    assert mon.names[: mon.n_base] == model.state_names
    f = cfg.params.friction
    aug = dict(
        leak=0.0,
        log_coulomb=np.log(float(f.coulomb)),
        log_static=np.log(float(f.static)),
        log_tau=np.log(float(cfg.params.gas.thermal_time_constant)),
    )
    y = np.stack([np.asarray(sol.states[n]) for n in model.state_names], axis=1) / mon.scales
    s = np.concatenate([y[0], [aug[n] for n in AUGMENTED]])
    step = jax.jit(mon._transition)
    err = {n: 0.0 for n in ("x", "T_gas", "p_hyd")}
    for k in range(len(t) - 1):
        s = step(s, t[k], t[k + 1], q[k : k + 2], None)
        for n in err:
            i = mon.i(n)
            err[n] = max(err[n], abs(float(s[i] - y[k + 1, i]) * mon.scales[i]))
    assert err["p_hyd"] < 0.01 * NOISE["p_hyd"]
    assert err["x"] < 0.01 * NOISE["x"]
    assert err["T_gas"] < 1e-3  # [K]
