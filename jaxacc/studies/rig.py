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

from ..io.measurements import with_input
from ..solve import PRIMAL, Status, simulate

RUNS = ("sine", "rise", "step")


@eqx.filter_jit
def _simulate(model, params, settings):
    """`simulate`, compiled, not differentiated (`jaxacc.solve.PRIMAL`)."""
    return simulate(model, params, settings, PRIMAL)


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
    from jaxacc.io.config import load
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
