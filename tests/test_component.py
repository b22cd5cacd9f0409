"""`jaxacc.Component`: the accumulator's port function inside a user-written diffrax ODE.

The user's ODE has its own state vector (no energy integrals), its own p_line(t) written as a
Python function and its own diffrax call, so it takes different steps than `simulate`; both
solved tightly must agree to solver precision. Gradients through the user's solve are checked
against central finite differences of the same solve.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CONFIGS, config_with, short

import jaxacc
from jaxacc.physics import parameters as P
from jaxacc.solve import implicit_solver

T_AMB = 293.15
OFFSET, AMPLITUDE, FREQUENCY = 6.0e6, 1.0e6, 0.5
RTOL, ATOL = 1e-8, 1e-11


def p_line(t):
    """The prescribed line pressure, as the user writes it [Pa]."""
    return OFFSET + AMPLITUDE * jnp.sin(2.0 * jnp.pi * FREQUENCY * t)


@pytest.fixture(scope="module")
def sine_config():
    """piston_100mm with the same p_line(t) as a `pressure_sine` input; the initial position
    follows from p_line(0) (force balance), for simulate and the component alike."""
    return config_with(
        CONFIGS / "piston_100mm.toml",
        input={
            "kind": "pressure_sine",
            "amplitude": AMPLITUDE,
            "frequency": FREQUENCY,
            "offset": OFFSET,
        },
        initial={"position": None},
    )


def _rhs(t, y, acc):
    return acc(y * acc.scales, p_line(t), T_AMB).rates / acc.scales


@eqx.filter_jit
def user_solve(model, params, ts):
    """The user's ODE: the component of (model, params) driven by `p_line(t)`; physical states
    at `ts`."""
    acc = jaxacc.Component(model, params)
    y0 = acc.initial_state(p_line(0.0), T_AMB) / acc.scales
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_rhs),
        implicit_solver("Kvaerno5", RTOL),
        0.0,
        ts[-1],
        None,
        y0,
        args=acc,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=RTOL, atol=ATOL),
        max_steps=100_000,
    )
    return sol.ys * acc.scales


def _no_energy(model):
    from dataclasses import replace

    return replace(model, energy=False)


@pytest.fixture(scope="module")
def solved(sine_config, simulate_jit):
    """`(config, settings, simulate's solution)` over 1 s at a tight tolerance."""
    cfg = sine_config
    settings = short(cfg, 1.0, 50.0, rtol=RTOL, atol=ATOL)
    return cfg, settings, simulate_jit(cfg.model, cfg.params, settings)


def test_component_in_user_ode_reproduces_simulate(solved):
    cfg, settings, sol = solved
    assert int(sol.status) == 0
    acc = jaxacc.Component.from_config(cfg, energy=False)
    assert acc.state_names == jaxacc.physics.accumulator.BASE_STATES
    ys = user_solve(acc.model, cfg.params, settings.ts)
    # relative to the max |value|; v carries the friction switching at each reversal
    tol = dict(x=1e-6, v=2e-5, z=1e-5, T_gas=1e-6, p_hyd=1e-6)
    for i, name in enumerate(acc.state_names):
        ref = np.asarray(sol.states[name])
        err = np.max(np.abs(np.asarray(ys[:, i]) - ref)) / np.max(np.abs(ref))
        assert err < tol[name], (name, err)
    # The piston moves (over 1 cm) and the orifice carries flow both ways, so the agreement is
    # not that of two resting states.
    assert np.ptp(np.asarray(ys[:, 0])) > 0.01
    q = np.asarray(sol.outputs["q"])
    assert q.max() > 0 > q.min()


def test_component_outputs_match_simulate_outputs(solved):
    """The component's port flow and outputs at the saved states of simulate equal simulate's
    outputs (the same function: `Accumulator.evaluate` calls `evaluate_port`)."""
    cfg, settings, sol = solved
    acc = jaxacc.Component.from_config(cfg)  # with the energy integrals, as simulate
    ys = jnp.stack([sol.states[n] for n in acc.state_names], axis=-1)
    res = jax.vmap(lambda t, y: acc(y, p_line(t), T_AMB))(sol.ts, ys)
    np.testing.assert_allclose(res.q, sol.outputs["q"], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.outputs["p_gas"], sol.outputs["p_gas"], rtol=1e-12)
    np.testing.assert_allclose(res.outputs["F_friction"], sol.outputs["F_friction"], atol=1e-9)


def test_component_needs_an_orifice_for_a_pressure_port():
    cfg = config_with(CONFIGS / "piston_100mm.toml")
    raw = {k: v for k, v in cfg.raw.items() if k != "orifice"}
    from jaxacc.io.config import from_dict

    no_orifice = from_dict(raw, CONFIGS)
    with pytest.raises(jaxacc.ConfigError, match=r"\[orifice\]"):
        jaxacc.Component.from_config(no_orifice)
    flow = jaxacc.Component.from_config(no_orifice, quantity="flow")
    res = flow(flow.initial_state(1e-4, T_AMB), 1e-4, T_AMB)
    assert float(res.q) == 1e-4
    # dp_hyd/dt = B q / V_hyd at rest (eq. 11)
    g = no_orifice.params.geometry
    x0 = float(no_orifice.params.initial.position)
    expected = float(no_orifice.params.fluid.bulk_modulus) * 1e-4 / float(g.fluid_volume_at(x0))
    np.testing.assert_allclose(res.rates[4], expected, rtol=1e-12)


# compiles the reverse pass through diffrax: over a minute on a busy 2-core machine
@pytest.mark.slow
def test_grad_through_component_matches_finite_differences(solved):
    """d/dθ of the state at the end of the 1 s user solve, θ = precharge pressure and orifice
    area, by jax.grad (through diffrax and the precharge root solve) against central
    differences of the same solve (same compiled function as above)."""
    cfg, settings, _ = solved
    model = _no_energy(cfg.model)
    ts = settings.ts
    keys = ("gas.precharge_pressure", "orifice.area")
    theta0 = jnp.array([float(P.get(cfg.params, k)) for k in keys])

    def loss(theta):
        params = P.set_many(cfg.params, dict(zip(keys, theta, strict=True)))
        ys = user_solve(model, params, ts)
        return ys[-1, 4] / 1e6 + 10.0 * ys[-1, 0]  # p_hyd [MPa] + 10 x [m] at t = 1 s

    g = jax.grad(loss)(theta0)
    for i in range(len(keys)):
        h = 1e-4 * theta0[i]
        e = jnp.zeros_like(theta0).at[i].set(h)
        fd = (loss(theta0 + e) - loss(theta0 - e)) / (2 * h)
        assert abs(float(g[i]) - float(fd)) < 2e-3 * abs(float(fd)), (keys[i], g[i], fd)
        assert abs(float(fd)) * float(theta0[i]) > 1e-3  # the loss does depend on θ_i
