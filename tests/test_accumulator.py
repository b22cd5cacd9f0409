"""The assembled vector field (`jaxacc.physics.accumulator`): thermodynamic limits and energy
balance.

A slow constant flow (2e-4 m^3/s for 5 s, the gas volume 1.81 -> 0.81 L) into the 100 mm config:
- tau = 1e-3 s: the gas follows the BWR isotherm at T_amb (lag ~ tau dT/dt ~ 0.03 K).
- tau = 1e9 s: with cv_model = "real" the gas is isentropic for the BWR EOS; its temperature rise
  is compared with CoolProp's isentrope (Span et al. 2000) from the same start state. Seal
  friction is left as shipped: its work is dissipated outside the gas in this model (eq. 1 of
  docs/model.md
  has no friction heat), so it cannot move the gas off its isentrope.
"""

import CoolProp.CoolProp as CP
import numpy as np
import pytest
from helpers import CONFIGS, config_with

import jaxacc
from jaxacc.physics.gas import bwr_pressure

BASE = CONFIGS / "piston_100mm.toml"
SLOW_FLOW = dict(kind="flow_sine", amplitude=0.0, frequency=1.0, offset=2.0e-4)  # constant q
SHORT = dict(duration=5.0, sample_rate=10.0)


@pytest.fixture(scope="module")
def compress(simulate_jit):
    def run(tau, cv_model):
        cfg = config_with(
            BASE,
            gas=dict(thermal_time_constant=tau, cv_model=cv_model),
            input=SLOW_FLOW,
            simulation=SHORT,
        )
        sol = simulate_jit(cfg.model, cfg.params, cfg.settings)
        assert int(sol.status) == 0
        return cfg, sol

    return run


def _gas(cfg, sol):
    m = float(cfg.model.derived(cfg.params).gas_mass)
    V = np.asarray(sol.outputs["V_gas"])
    return m, V, np.asarray(sol.outputs["p_gas"]), np.asarray(sol.states["T_gas"])


def test_fast_heat_exchange_follows_isotherm(compress):
    cfg, sol = compress(1e-3, "real")
    m, V, p, T = _gas(cfg, sol)
    T_amb = float(cfg.params.ambient.temperature)
    assert V[-1] < 0.5 * V[0]
    rel = np.abs(p / np.asarray(bwr_pressure(T_amb, V / m)) - 1.0)
    print(f"\nisotherm: max rel {rel.max():.2e}, max |T - T_amb| {np.abs(T - T_amb).max():.3f} K")
    assert rel.max() < 3e-4
    assert np.abs(T - T_amb).max() < 0.05


def _coolprop_rise(m, V, T):
    """Temperature rise along CoolProp's isentrope from (T[0], m/V[0]) to the density m/V[-1]."""
    s = CP.PropsSI("S", "T", T[0], "D", m / V[0], "Nitrogen")
    return CP.PropsSI("T", "S", s, "D", m / V[-1], "Nitrogen") - T[0]


def test_no_heat_exchange_follows_isentrope(compress):
    cfg, sol = compress(1e9, "real")
    m, V, p, T = _gas(cfg, sol)
    rise, ref = T[-1] - T[0], _coolprop_rise(m, V, T)
    print(
        f"\nisentrope, real c_v: rise {rise:.3f} K vs CoolProp {ref:.3f} K "
        f"({rise / ref - 1:+.2%}), p_end {p[-1] / 1e6:.2f} MPa"
    )
    assert ref > 100.0
    assert abs(rise / ref - 1.0) < 1e-2
    eb = jaxacc.energy_balance(cfg.model, cfg.params, sol)
    assert abs(eb["heat_out"]) < 1e-6 * eb["energy_in"]  # adiabatic
    # reversible for the gas: its internal energy rises by the p dV work done on it
    work = -np.trapezoid(p, V)
    assert abs(eb["gas_internal_energy_change"] / work - 1.0) < 1e-3


def test_paper_cv_against_isentrope(compress):
    """The paper's c_v0 alone (cv_model = "ideal") overshoots the isentrope's temperature rise
    (measured +2.4 % here, against +0.5 % with the real-gas c_v)."""
    cfg, sol = compress(1e9, "ideal")
    m, V, _, T = _gas(cfg, sol)
    rise, ref = T[-1] - T[0], _coolprop_rise(m, V, T)
    print(
        f"\nisentrope, paper c_v0: rise {rise:.3f} K vs CoolProp {ref:.3f} K "
        f"({rise / ref - 1:+.2%})"
    )
    assert 0.0 < rise / ref - 1.0 < 5e-2


def _closes(eb, tol=1e-4):
    print(f"\nresidual {eb['energy_balance_residual']:.3e} J of {eb['energy_moved']:.1f} J moved")
    assert abs(eb["energy_balance_residual"]) < tol * eb["energy_moved"]


def test_energy_balance_over_a_cycle(cycle_100mm):
    cfg, _, sol = cycle_100mm
    assert int(sol.status) == 0
    eb = jaxacc.energy_balance(cfg.model, cfg.params, sol)
    _closes(eb)
    assert eb["friction_work"] > 0.0 and eb["heat_out"] > 0.0  # a full cycle dissipates


def test_energy_balance_with_orifice_losses(reference_case):
    """The pressure-step reference case: filled through the orifice, which dissipates."""
    cfg, sol, _ = reference_case("pressure_step_80mm")
    eb = jaxacc.energy_balance(cfg.model, cfg.params, sol)
    _closes(eb)
    assert eb["orifice_work"] > 0.05 * eb["energy_in"]


def test_a_padded_input_table_is_the_same_signal():
    """`AbstractInput.padded` (how `fitting.loss` stacks runs of different lengths): a table
    padded to more samples gives the same value, ambient temperature and, for a position
    input, velocity at every time, inside the table and after it (to round-off: the two are
    compiled apart); a formula is unchanged."""
    import jax
    import jax.numpy as jnp

    from jaxacc.physics import inputs

    t = jnp.linspace(0.0, 2.0, 9)
    v = jnp.sin(3.0 * t)
    amb = 290.0 + t
    probe = jnp.concatenate([jnp.linspace(-0.5, 2.5, 301), t])
    ambient = inputs.Ambient(jnp.asarray(293.0))
    for signal in (inputs.Table(t, v, amb, "flow"), inputs.Position(t, 0.01 * v, None)):
        longer = signal.padded(14)
        assert longer.length == 14 and signal.length == 9
        for f in ("__call__", "ambient_temperature", "velocity"):
            if hasattr(signal, f):
                args = (ambient,) if f == "ambient_temperature" else ()
                a = jax.vmap(lambda s, sig=signal, f=f, args=args: getattr(sig, f)(s, *args))
                b = jax.vmap(lambda s, sig=longer, f=f, args=args: getattr(sig, f)(s, *args))
                a, b = np.asarray(a(probe)), np.asarray(b(probe))  # to round-off (1 ulp)
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-14 * np.max(np.abs(a)), err_msg=f)
        assert signal.padded(9) is signal
        with pytest.raises(ValueError, match="cannot pad"):
            signal.padded(8)
    sine = inputs.Sine(jnp.asarray(1.0), jnp.asarray(0.5), jnp.asarray(0.0), "flow")
    assert sine.length is None and sine.padded(100) is sine
