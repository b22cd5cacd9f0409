"""experiments/hydraulic_system.py: the accumulator in a pump / relief / check valve / load
circuit, one diffrax ODE. Checks the circuit's bookkeeping against independent integrals of its
saved trajectory (volume balance of the fluid, pump energy) and the design trade-off the example
relies on (a higher precharge keeps the line pressure higher)."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CONFIGS, load_experiment

import jaxacc


@pytest.fixture(scope="module")
def hs():
    return load_experiment("hydraulic_system")


@pytest.fixture(scope="module")
def runs(hs):
    """The 100 mm accumulator in the circuit over the first 2.5 s (the low draw, then the
    peak above the pump flow) for two precharges, by one compiled solve."""
    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    circuit = hs.Circuit()
    ts = jnp.linspace(0.0, 2.5, 501)
    solve = eqx.filter_jit(hs.solve)
    out = {}
    for pre in (4e6, 7e6):
        acc = hs.accumulator_component(cfg.model, cfg.params, pre)
        states, result = solve(acc, circuit, ts)
        ok = bool(result == diffrax.RESULTS.successful)
        out[pre] = (acc, {k: np.asarray(v) for k, v in states.items()}, ok)
    return circuit, np.asarray(ts), out


def _trapezoid(y, t):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def test_fluid_volume_balance(runs):
    """What the pump delivered minus what the load drew equals the change of the fluid stored in
    the line node and in the accumulator (its fluid volume and the compression of both)."""
    circuit, ts, out = runs
    acc, s, ok = out[7e6]
    assert ok
    _, _, q_in, q_load = jax.vmap(circuit.flows)(ts, s["p_line"])
    net = _trapezoid(np.asarray(q_in - q_load), ts)
    g, fluid = acc.params.geometry, acc.params.fluid
    v_hyd = np.asarray(g.fluid_volume_at(s["x"]))
    # line node: V_L dp_L / B; accumulator, eq. (11): q = dV_hyd/dt + V_hyd dp_hyd/dt / B
    line = float(circuit.line_volume) * (s["p_line"][-1] - s["p_line"][0])
    line /= float(circuit.bulk_modulus)
    compression = np.sum(0.5 * (v_hyd[1:] + v_hyd[:-1]) * np.diff(s["p_hyd"]))
    stored = line + (v_hyd[-1] - v_hyd[0]) + compression / float(fluid.bulk_modulus)
    drawn = _trapezoid(np.asarray(q_load), ts)
    assert abs(net - stored) < 1e-3 * drawn, (net, stored, drawn)
    # The accumulator did the work it is there for: it discharged during the peak.
    assert s["x"].min() < s["x"][0] - 0.02


def test_pump_energy_integral(runs):
    """The pump-energy state equals the integral of p_pump Q_p over the saved trajectory."""
    circuit, ts, out = runs
    _, s, _ = out[7e6]
    p_pump, *_ = jax.vmap(circuit.flows)(ts, s["p_line"])
    expected = _trapezoid(np.asarray(p_pump) * float(circuit.pump_flow), ts)
    np.testing.assert_allclose(s["E_pump"][-1], expected, rtol=1e-4)


def test_higher_precharge_holds_the_line_pressure(runs):
    """With the same gas volume, the higher precharge stores more gas: the line pressure falls
    less during the peak draw, and the pump (pushing at that pressure) spends more energy."""
    _, _, out = runs
    low, high = out[4e6][1], out[7e6][1]
    assert high["p_line"].min() > low["p_line"].min() + 0.2e6
    assert high["E_pump"][-1] > low["E_pump"][-1]
