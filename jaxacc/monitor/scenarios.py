"""Condition-monitoring scenarios for `jaxacc monitor`, made on the virtual rig
(`jaxacc.studies.rig`):
a duty-cycled accumulator that may lose gas or whose seal friction drifts."""

import dataclasses
from pathlib import Path

import numpy as np

from ..io.measurements import with_input
from ..solve import Status
from ..studies.rig import Sensors, _settings, _simulate

# --- Condition-monitoring scenarios (`jaxacc monitor`) ---------------------------------------
# A machine cycles the accumulator with a 0.05 Hz flow duty cycle (charge, hold, discharge,
# hold) while the rig records p_hyd and x at 50 Hz. The truth may lose gas (the [leakage]
# extension of docs/model.md, extensions) or have its seal friction drift; the monitor's config is
# the
# nominal accumulator and is told neither.

MONITOR_SENSORS = Sensors(
    rate=50.0,
    pressure_noise=10e3,  # [Pa], 1 sigma
    position_noise=20e-6,  # [m], 1 sigma
    position_resolution=1e-6,
    channels=("p_hyd", "x"),
)
MONITOR_SCENARIOS = ("healthy", "leak", "friction")


def duty_cycle_flow(t, cfg, period=20.0, travel=0.5, ramp=1.0):
    """Servo flow of a 1/period duty cycle [m^3/s]: charge for 0.4 period, hold 0.1, discharge
    0.4, hold 0.1, each flow phase with raised-cosine ramps of `ramp` [s]. One charge moves the
    piston by `travel` x stroke (from 10 % to 60 % of it for the default start position)."""
    g = cfg.params.geometry
    t = np.asarray(t, float)
    flow_time = 0.4 * period
    q_max = travel * float(g.stroke) * float(g.area) / (flow_time - ramp)
    tau = np.mod(t, period)

    def pulse(s):  # 0..1 over [0, flow_time], cosine ramps at both ends
        up = 0.5 * (1 - np.cos(np.pi * np.clip(s / ramp, 0, 1)))
        down = 0.5 * (1 - np.cos(np.pi * np.clip((flow_time - s) / ramp, 0, 1)))
        return np.where((s >= 0) & (s <= flow_time), np.minimum(up, down), 0.0)

    return q_max * (pulse(tau) - pulse(tau - 0.5 * period))


def precharge_equivalent(cfg, mass):
    """`jaxacc.monitor.precharge_equivalent` of the config `cfg` over an array of gas masses."""
    import jax

    from .filter import precharge_equivalent as peq

    m = np.asarray(mass, float).ravel()
    return np.asarray(jax.vmap(lambda x: peq(cfg.model.eos, cfg.params, x))(m))


def leak_coefficient(cfg, fraction, duration, mean_pressure=None):
    """[leakage] coefficient k [kg/(s Pa)] that loses about `fraction` of the gas in `duration`
    [s] at the mean gas pressure `mean_pressure` (default 1.75 x precharge: with it the duty
    cycle of `monitor_scenario` loses 7.9 % in 10 min, measured)."""
    from jaxacc.physics.gas import gas_mass

    p = cfg.params
    m0 = float(gas_mass(cfg.model.eos, p.gas, p.geometry.gas_volume, cfg.model.mass_given))
    pm = 1.75 * float(p.gas.precharge_pressure) if mean_pressure is None else mean_pressure
    return -np.log1p(-fraction) * m0 / ((pm - 101325.0) * duration)


def _simulate_drift(model, params, settings, keys, times, factors):
    """`simulate`, with the leaves `keys` multiplied by factor(t) = interp(t, times, factors):
    a seal whose friction changes during the run. Returns `(states, outputs)` at the saved
    times (physical units)."""
    import diffrax
    import jax
    import jax.numpy as jnp

    from jaxacc.physics import parameters as P
    from jaxacc.solve import implicit_solver

    base = {k: P.get(params, k) for k in keys}

    def at(t, p):
        f = jnp.interp(t, jnp.asarray(times), jnp.asarray(factors))
        return P.set_many(p, {k: v * f for k, v in base.items()})

    d = model.derived(params)
    y0 = model.initial_state(params, d) / d.scales
    ts = settings.ts

    def field(t, y, args):
        return model(t, y, (at(t, args), d))

    @jax.jit
    def run(p):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field),
            implicit_solver(settings.solver, settings.rtol, model.n_quadratures),
            t0=0.0,
            t1=ts[-1],
            dt0=None,
            y0=y0,
            args=p,
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=diffrax.PIDController(rtol=settings.rtol, atol=settings.atol),
            max_steps=settings.max_steps,
        )
        ys = sol.ys * d.scales
        _, out = jax.vmap(lambda t, y: model.evaluate(t, y, at(t, p), d))(ts, ys)
        return ys, out

    ys, out = run(params)
    return {n: np.asarray(ys[:, i]) for i, n in enumerate(model.state_names)}, out


def monitor_scenario(
    cfg,
    kind,
    duration,
    seed=0,
    sensors=MONITOR_SENSORS,
    leak_fraction=0.08,
    leak_time=600.0,
    friction_factor=1.5,
    period=20.0,
):
    """`(columns, truth)` of a monitoring run of `duration` [s] under the nominal config `cfg`.

    kind "healthy": the nominal accumulator; "leak": gas leaks through the gas valve so that
    about `leak_fraction` of it is lost in `leak_time` [s]; "friction": Coulomb and static
    friction grow linearly to `friction_factor` x nominal over the run. `columns` is the
    measurement CSV (t, q, p_hyd, x with sensor noise); `truth` holds the true gas mass,
    precharge equivalent, friction and time constant over t (and `p_hyd`, `x` without noise).
    """
    from jaxacc.io.config import from_dict

    if kind not in MONITOR_SCENARIOS:
        raise ValueError(f"kind must be one of {MONITOR_SCENARIOS}")
    rate = sensors.rate
    t = np.arange(int(round(duration * rate)) + 1) / rate
    x0 = 0.1 * float(cfg.params.geometry.stroke)
    true_cfg = cfg
    if kind == "leak":
        raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in cfg.raw.items()}
        k = leak_coefficient(cfg, leak_fraction, leak_time)
        raw["leakage"] = {"coefficient": float(k), "outside_pressure": 101325.0}
        base = cfg.path.parent if cfg.path is not None else Path(".")
        true_cfg = from_dict(raw, base)
    model, params = with_input(true_cfg, t, duty_cycle_flow(t, cfg, period), "flow", position=x0)
    model = dataclasses.replace(model, energy=False)
    settings = dataclasses.replace(
        _settings(cfg, duration, rate),
        max_steps=max(cfg.settings.max_steps, int(1000 * duration)),  # an hour takes > 200 000
    )
    d = model.derived(params)
    fric = ("friction.coulomb", "friction.static")
    if kind == "friction":
        states, out = _simulate_drift(
            model, params, settings, fric, [0.0, duration], [1.0, friction_factor]
        )
        factor = 1.0 + (friction_factor - 1.0) * t / duration
    else:
        sol = _simulate(model, params, settings)
        if int(sol.status) != 0:
            raise RuntimeError(
                f"monitor scenario {kind!r}: simulation failed: {Status(int(sol.status)).message}"
            )
        states, out = sol.states, sol.outputs
        factor = np.ones_like(t)
    mass = np.asarray(states["gas_mass"]) if model.leakage else np.full_like(t, float(d.gas_mass))
    truth = {
        "t": t,
        "gas_mass": mass,
        "precharge_equivalent": precharge_equivalent(cfg, mass),
        "coulomb": float(params.friction.coulomb) * factor,
        "static": float(params.friction.static) * factor,
        "thermal_time_constant": np.full_like(t, float(params.gas.thermal_time_constant)),
        "p_hyd": np.asarray(states["p_hyd"]),
        "x": np.asarray(states["x"]),
        "T_gas": np.asarray(states["T_gas"]),
        "p_gas": np.asarray(out["p_gas"]),
    }
    rng = np.random.default_rng([seed, 10 + MONITOR_SCENARIOS.index(kind)])
    cols = {"t": t, "q": np.asarray(params.input.value)}
    for c in sensors.channels:
        cols[c] = sensors.measure(c, truth[c], rng)
    return cols, truth
