"""Identification cases on the virtual rig (`jaxacc.studies.rig`): realistic sensors, valve
openings, starts off by 2x. Used by the fit-recovery tests and `experiments/bench_fit.py`."""

import dataclasses
from dataclasses import dataclass

import numpy as np

from jaxacc.io.measurements import with_input
from jaxacc.physics.accumulator import balanced_start
from jaxacc.studies.rig import Sensors, _settings, _simulate, truth

# --- identification cases: realistic sensors, valve openings, starts off by 2x -------
RIG_100HZ = Sensors(rate=100.0, pressure_noise=10e3, position_noise=20e-6, position_resolution=1e-6)
"""The identification rig: 10 kPa on both pressures, 20 um on x, sampled at 100 Hz."""


def valve_columns(cfg, duration, p_from, p_to, rate=100.0, t_open=0.5, opening=0.04):
    """`{column: array}` (noise-free) of a line-pressure valve opening: the accumulator rests
    in equilibrium with the line at `p_from` [Pa] (initial position from the force balance,
    docs/model.md), then the line pressure ramps to `p_to` over `opening` [s] from `t_open`."""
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
    from jaxacc.physics import parameters as P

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
    """`jaxacc.io.measurements.Experiment`s of rig columns `[(name, {column: array})]` under `cfg`
    (the same as writing them as CSVs and loading them back)."""
    from jaxacc.io.measurements import CHANNELS, Measurement, experiment

    exps = []
    for name, c in columns:
        inp = "q" if "q" in c else "p_line"
        quantity = "flow" if inp == "q" else "pressure"
        m = Measurement(name, c["t"], quantity, c[inp], None, {k: c[k] for k in CHANNELS if k in c})
        exps.append(experiment(cfg, m))
    return exps


def start_config(cfg, case):
    """`cfg` with the case's starting values in place (what the user would fit from)."""
    from jaxacc.physics import parameters as P

    return dataclasses.replace(cfg, params=P.set_many(cfg.params, case.start))


_F4 = ("friction.coulomb", "friction.static", "friction.viscous", "gas.thermal_time_constant")
CASES = {
    # first case: 80 mm, a slow flow sine and a 6 -> 13 MPa valve opening; 4 free keys
    # started at -50 %, +60 %, -50 %, +100 %.
    "80mm_4": Case(
        "piston_080mm.toml",
        dict(zip(_F4, (162.0, 215.0, 410.0, 3.0), strict=True)),
        dict(zip(_F4, (81.0, 344.0, 205.0, 6.0), strict=True)),
        (("sine", 50.0, 0.032), ("valve", 40.0, 6e6, 13e6)),
    ),
    # second case: 125 mm, a slow and a 0.25 Hz sine and a 5 -> 16 MPa valve opening;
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
