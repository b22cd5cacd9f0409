"""A virtual test rig: measurement CSVs of the paper's three calibration runs (section 5.2), made
by simulating a config (the "truth") and passing the result through a sensor model.

Runs (each starts at rest; the input is tabulated at the rig's sample rate, exactly as the fit
will read it back, so the truth is reproducible to solver precision):

1. `sine`: sinusoidal servo flow q = a sin(2 pi f t) (the paper uses 0.032 Hz; faster runs
   reach higher piston velocities and so inform the viscous term). The amplitude moves the
   piston between 10 % and 60 % of the stroke, which keeps the gas pressure of the shipped
   configs (5 MPa precharge) below the 25 MPa full scale of the pressure sensors. Stribeck
   parameters F_C, F_S, F_v (v_S, v_d).
2. `rise`: a slow linear rise of the line pressure through the orifice, starting in
   equilibrium: the seal first deflects elastically (pre-sliding, sigma0, sigma1), then breaks
   away. The paper did this on a separate diaphragm-accumulator set-up; here it is the same rig.
3. `step`: a line-pressure step through the orifice: fast compression, then the gas pressure
   relaxes as the gas temperature returns to ambient with the thermal time constant tau.
   In the tabulated input the step is a ramp over one sample interval (4 ms at 250 Hz).

Sensor model (`Sensors`), as judged from the paper's sensors:
- pressures p_gas, p_hyd: IFM PT9541 (0...250 bar, i.e. 25 MPa full scale). Its data sheet
  accuracy (< 0.5 % FS) is mostly offset and linearity, a bias that a fit cannot tell apart from
  a precharge error; the random part sampled at 250 Hz is taken as 0.05 % FS = 12.5 kPa (1 sigma,
  white, Gaussian), quantised by the 16-bit NI 9215 over the full scale: 25 MPa / 2^16 = 381 Pa.
- position x: Temposonics MH (magnetostrictive): 10 um noise (1 sigma), 10 um resolution.
- the input (servo flow or line pressure) is the commanded signal, written noise-free.
Noise is drawn from `numpy.random.default_rng([seed, run number])`: the same seed gives the same
files.
"""

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import numpy as np

from fitting.data import with_input
from jaxacc.accumulator import balanced_start
from jaxacc.solve import Status, simulate

RUNS = ("sine", "rise", "step")
_simulate = eqx.filter_jit(simulate)


@dataclass(frozen=True)
class Sensors:
    """Noise (1 sigma) and resolution of the rig's sensors, SI units; sample rate [Hz]."""

    rate: float = 250.0
    pressure_noise: float = 12.5e3  # [Pa], 0.05 % of 25 MPa
    pressure_resolution: float = 25e6 / 2**16  # [Pa]
    position_noise: float = 10e-6  # [m]
    position_resolution: float = 10e-6  # [m]
    channels: tuple = ("p_gas", "p_hyd", "x")

    def noise(self, channel):
        return self.position_noise if channel == "x" else self.pressure_noise

    def resolution(self, channel):
        return self.position_resolution if channel == "x" else self.pressure_resolution

    def measure(self, channel, y, rng):
        """Sensor reading of the true signal y: add white noise, then quantise."""
        y = np.asarray(y) + self.noise(channel) * rng.standard_normal(np.shape(y))
        q = self.resolution(channel)
        return np.round(y / q) * q if q > 0 else y


def _settings(cfg, duration, rate):
    return dataclasses.replace(cfg.settings, duration=duration, sample_rate=rate)


def _rest_pressure(model, params):
    """p_hyd of the initial state (at rest at initial.position) [Pa]."""
    y0 = model.initial_state(params, model.derived(params))
    return float(y0[model.index("p_hyd")])


def run_inputs(cfg, run, duration, rate=250.0, frequency=0.5, rise=1.0e6, step=1.0e6, t_step=0.2):
    """(model, params, t) of a calibration run: the config with the run's tabulated input.

    `frequency` [Hz] of the sine run; `rise` [Pa] of the pressure ramp over `duration`; `step`
    [Pa] of the pressure step at `t_step` [s].
    """
    t = np.arange(int(round(duration * rate)) + 1) / rate
    g = cfg.params.geometry
    stroke, area = float(g.stroke), float(g.area)
    if run == "sine":
        omega = 2 * np.pi * frequency
        a = 0.5 * 0.5 * stroke * area * omega
        return (*with_input(cfg, t, a * np.sin(omega * t), "flow", position=0.1 * stroke), t)
    if run not in ("rise", "step"):
        raise ValueError(f"run must be one of {RUNS}")
    x0 = 0.3 * stroke
    model, params = with_input(cfg, t, np.zeros_like(t), "pressure", position=x0)
    p0 = _rest_pressure(model, params)
    if run == "rise":
        value = p0 + rise * t / duration
    else:
        value = np.where(t >= t_step, p0 + step, p0)
    return (*with_input(cfg, t, value, "pressure", position=x0), t)


def truth(cfg, run, duration, rate=250.0, channels=Sensors.channels, **kw):
    """`{column: array}` of one run without sensor noise: t, the input, the true channels."""
    model, params, t = run_inputs(cfg, run, duration, rate, **kw)
    sol = _simulate(model, params, _settings(cfg, duration, rate))
    if int(sol.status) != Status.OK:
        raise RuntimeError(
            f"rig run {run!r}: simulation failed ({Status(int(sol.status)).message})"
        )
    inp = "q" if params.input.quantity == "flow" else "p_line"
    return {
        "t": t,
        inp: np.asarray(params.input.value),
        **{c: np.asarray(sol.series(c)) for c in channels},
    }


def add_noise(cols, run, seed=0, sensors=Sensors()):
    """The sensor readings of a noise-free run (`truth`), drawn with `seed`."""
    rng = np.random.default_rng([seed, RUNS.index(run)])
    return {k: sensors.measure(k, v, rng) if k in sensors.channels else v for k, v in cols.items()}


def measure(cfg, run, duration, seed=0, sensors=Sensors(), **kw):
    """`{column: array}` of one run: t, the input, and the noisy channels."""
    cols = truth(cfg, run, duration, sensors.rate, sensors.channels, **kw)
    return add_noise(cols, run, seed, sensors)


def write_csv(path, cols):
    """Write `{column: array}` as a measurement CSV (header row, SI units)."""
    names = list(cols)
    np.savetxt(
        path,
        np.column_stack([cols[n] for n in names]),
        delimiter=",",
        header=",".join(names),
        comments="",
        fmt="%.12g",
    )
    return Path(path)


def write_runs(cfg, out_dir, seed=0, durations=None, sensors=Sensors(), runs=RUNS, **kw):
    """Write `<run>.csv` for each run into `out_dir`; returns the paths."""
    durations = {"sine": 2.0, "rise": 4.0, "step": 20.0, **(durations or {})}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        write_csv(out_dir / f"{r}.csv", measure(cfg, r, durations[r], seed, sensors, **kw))
        for r in runs
    ]


def main(argv=None):
    from jaxacc.config import load
    from jaxacc.setup import configure_process

    configure_process()  # float64 and the compilation cache, as the jaxacc command does

    ap = argparse.ArgumentParser(description="virtual test rig: write calibration-run CSVs")
    ap.add_argument("config")
    ap.add_argument("--out", default="runs/rig")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frequency", type=float, default=0.5, help="sine run [Hz]")
    args = ap.parse_args(argv)
    for p in write_runs(load(args.config), args.out, args.seed, frequency=args.frequency):
        print(f"wrote {p}")


if __name__ == "__main__":
    main()


# --- Condition-monitoring scenarios (issue 13, `jaxacc monitor`) ------------------------------
# A machine cycles the accumulator with a 0.05 Hz flow duty cycle (charge, hold, discharge,
# hold) while the rig records p_hyd and x at 50 Hz. The truth may lose gas (the [leakage]
# extension of SPEC section 5) or have its seal friction drift; the monitor's config is the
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

    from jaxacc.monitor import precharge_equivalent as peq

    m = np.asarray(mass, float).ravel()
    return np.asarray(jax.vmap(lambda x: peq(cfg.model.eos, cfg.params, x))(m))


def leak_coefficient(cfg, fraction, duration, mean_pressure=None):
    """[leakage] coefficient k [kg/(s Pa)] that loses about `fraction` of the gas in `duration`
    [s] at the mean gas pressure `mean_pressure` (default 1.75 x precharge: with it the duty
    cycle of `monitor_scenario` loses 7.9 % in 10 min, measured)."""
    from jaxacc.gas import gas_mass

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

    from jaxacc import parameters as P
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
    from jaxacc.config import from_dict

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


# --- identification cases (issue 9): realistic sensors, valve openings, starts off by 2x -------
RIG_100HZ = Sensors(rate=100.0, pressure_noise=10e3, position_noise=20e-6, position_resolution=1e-6)
"""The rig of issue 9: 10 kPa on both pressures, 20 um on x, sampled at 100 Hz."""


def valve_columns(cfg, duration, p_from, p_to, rate=100.0, t_open=0.5, opening=0.04):
    """`{column: array}` (noise-free) of a line-pressure valve opening: the accumulator rests
    in equilibrium with the line at `p_from` [Pa] (initial position from the force balance,
    SPEC section 1), then the line pressure ramps to `p_to` over `opening` [s] from `t_open`."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    value = p_from + (p_to - p_from) * np.clip((t - t_open) / opening, 0.0, 1.0)
    model, params = balanced_start(*with_input(cfg, t, value, "pressure"))
    sol = _simulate(model, params, _settings(cfg, duration, rate))
    if int(sol.status) != 0:
        raise RuntimeError(f"rig valve run: simulation failed (status {int(sol.status)})")
    series = {**sol.states, **sol.outputs}
    return {"t": t, "p_line": value, **{c: np.asarray(series[c]) for c in Sensors.channels}}


@dataclass(frozen=True)
class Case:
    """A virtual-rig identification case: the config file (under `configs/`), the true and the
    starting values of the free keys, and the runs: `("sine", duration, frequency)` or
    `("valve", duration, p_from, p_to)`."""

    config: str
    truth: dict
    start: dict
    runs: tuple
    sensors: Sensors = RIG_100HZ

    @property
    def free(self):
        return list(self.truth)


def case_columns(cfg, case, seed=0):
    """`[(name, {column: array})]`: the noisy rig runs of `case` under the truth (`cfg` is the
    case's config; the truth is put in here)."""
    from jaxacc import parameters as P

    truth_cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, case.truth))
    out = []
    for i, (kind, duration, *args) in enumerate(case.runs):
        if kind == "sine":
            cols = truth(truth_cfg, "sine", duration, case.sensors.rate, frequency=args[0])
        else:
            cols = valve_columns(truth_cfg, duration, *args, rate=case.sensors.rate)
        rng = np.random.default_rng([seed, 100 + i])
        noisy = {
            k: case.sensors.measure(k, v, rng) if k in case.sensors.channels else v
            for k, v in cols.items()
        }
        out.append((f"{kind}{i}", noisy))
    return out


def experiments(cfg, columns):
    """`fitting.data.Experiment`s of rig columns `[(name, {column: array})]` under `cfg` (the
    same as writing them as CSVs and loading them back)."""
    from fitting.data import CHANNELS, Measurement, experiment

    exps = []
    for name, c in columns:
        inp = "q" if "q" in c else "p_line"
        quantity = "flow" if inp == "q" else "pressure"
        m = Measurement(name, c["t"], quantity, c[inp], None, {k: c[k] for k in CHANNELS if k in c})
        exps.append(experiment(cfg, m))
    return exps


def start_config(cfg, case):
    """`cfg` with the case's starting values in place (what the user would fit from)."""
    from jaxacc import parameters as P

    return dataclasses.replace(cfg, params=P.set_many(cfg.params, case.start))


_F4 = ("friction.coulomb", "friction.static", "friction.viscous", "gas.thermal_time_constant")
CASES = {
    # issue 9, first case: 80 mm, a slow flow sine and a 6 -> 13 MPa valve opening; 4 free keys
    # started at -50 %, +60 %, -50 %, +100 %.
    "80mm_4": Case(
        "piston_080mm.toml",
        dict(zip(_F4, (162.0, 215.0, 410.0, 3.0), strict=True)),
        dict(zip(_F4, (81.0, 344.0, 205.0, 6.0), strict=True)),
        (("sine", 50.0, 0.032), ("valve", 40.0, 6e6, 13e6)),
    ),
    # issue 9, second case: 125 mm, a slow and a 0.25 Hz sine and a 5 -> 16 MPa valve opening;
    # six free keys (also v_S and the precharge), started off by up to a factor 2.
    "125mm_6": Case(
        "piston_125mm.toml",
        dict(
            zip(
                (*_F4, "friction.stribeck_velocity", "gas.precharge_pressure"),
                (240.0, 320.0, 700.0, 4.0, 3e-3, 4.5e6),
                strict=True,
            )
        ),
        dict(
            zip(
                (*_F4, "friction.stribeck_velocity", "gas.precharge_pressure"),
                (480.0, 200.0, 350.0, 8.0, 6e-3, 6.75e6),
                strict=True,
            )
        ),
        (("sine", 50.0, 0.032), ("sine", 12.0, 0.25), ("valve", 40.0, 5e6, 16e6)),
    ),
}
