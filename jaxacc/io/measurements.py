"""Measurement data (docs/measurement-csv.md) and experiments: one measurement CSV plus its config.

A measurement CSV has a time column `t` [s] (strictly increasing), one input column (`q`
[m^3/s] or `p_line` [Pa]), optionally `T_amb` [K], and one or more measured outputs among `p_gas`,
`p_hyd` [Pa] and `x` [m]. Reading goes through `jaxacc.io.tables.read_table`, so every error names
the file, the row and the column.

An `Experiment` is such a measurement turned into a simulation that can be compared with it:

- the input column becomes a tabulated input (`jaxacc.physics.inputs.Table`), linear
  between samples;
  a step in the data is therefore a ramp over one sample interval;
- time is shifted so that the experiment starts at its first sample (t = 0 there);
- the accumulator starts at rest at the first measured state: the piston position is the first
  measured `x` when `x` is measured (`initial.position`, with the model's `position_given` flag
  set), otherwise whatever the config says;
- the horizon is the last sample. With uniformly spaced samples the solver saves exactly at
  them (`Settings(duration, sample_rate)`); with non-uniform spacing it saves on a uniform grid
  twice as dense as the mean spacing and the outputs are interpolated linearly onto the measured
  times (an interpolation error of order (dt^2/8) |y''|, far below sensor noise at rig rates).

`check_fittable` refuses well-formed data that cannot be fitted (too few rows, a constant
channel, implausible magnitudes such as 1e300), before anything is compiled.
"""

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, DataError
from ..physics import parameters as P
from ..physics.accumulator import Accumulator
from ..physics.gas_spring import is_gas_spring
from ..physics.inputs import Position, Table
from ..solve import Settings
from .tables import INPUT_COLUMNS as INPUTS
from .tables import read_input_table, read_table

CHANNELS = ("p_gas", "p_hyd", "x", "T_gas")
COLUMNS = ("t", *INPUTS, "T_amb", *CHANNELS)
UNIFORM_RTOL = 1e-6  # relative spread of the sample spacing below which it counts as uniform
MIN_ROWS = 20  # a fit estimates each channel's noise from the data: it needs some samples
MAX_DURATION = 1e6  # [s] (11.6 days): a longer record is a unit error, not a rig run
# Plausible ranges (SI) of the columns: far outside any hydraulic accumulator (ratings up to
# ~70 MPa), so that only unit errors and garbage (1e300) are refused.
PLAUSIBLE = {
    "q": (-10.0, 10.0, "m^3/s"),
    "p_line": (0.0, 1e9, "Pa"),
    "p_gas": (0.0, 1e9, "Pa"),
    "p_hyd": (0.0, 1e9, "Pa"),
    "T_amb": (1.0, 2000.0, "K"),
    "T_gas": (1.0, 2000.0, "K"),
}
X_MARGIN = 0.05  # measured x may lie this fraction of the stroke outside [0, stroke] (noise)


@dataclass
class Measurement:
    """One measurement CSV: times [s], the input, optional ambient temperature, the channels."""

    path: Path
    t: np.ndarray
    quantity: str  # "flow" (column q), "pressure" (column p_line) or "position" (column x)
    input: np.ndarray
    ambient: np.ndarray | None
    channels: dict  # {name: values} for the measured outputs, in CHANNELS order


def _is_position_log(path):
    """Whether the CSV's header has `x` and neither `q` nor `p_line`: the measurement of a gas
    spring (docs/model.md), whose input is the position."""
    try:
        with Path(path).open(encoding="utf-8-sig") as f:
            header = {h.strip() for h in f.readline().split(",")}
    except (OSError, UnicodeDecodeError):
        return False  # read_input_table names the problem
    return "x" in header and not header & set(INPUTS)


def read_position_measurement(path) -> Measurement:
    """A gas spring's measurement (docs/model.md): `t`, the input `x` [m], optionally `T_amb`
    [K], and the measured `p_gas` [Pa] and/or `T_gas` [K] (positive, absolute)."""
    path = Path(path)
    outputs = ("p_gas", "T_gas")
    table = read_table(path, ("t", "x", "T_amb", *outputs), ("t", "x"), need_one_of=outputs)
    for name in ("p_gas", "T_gas", "T_amb"):
        if name in table:
            bad = np.nonzero(table[name] <= 0)[0]
            if bad.size:
                raise DataError(
                    f"{path}: row {int(bad[0]) + 2}, column {name!r}: {table[name][bad[0]]:g} is "
                    "not a positive absolute value (SI units expected)"
                )
    return Measurement(
        path=path,
        t=table["t"],
        quantity="position",
        input=table["x"],
        ambient=table.get("T_amb"),
        channels={n: table[n] for n in outputs if n in table},
    )


def read_measurement(path) -> Measurement:
    """Read and validate a measurement CSV (docs/measurement-csv.md)."""
    path = Path(path)
    if _is_position_log(path):
        return read_position_measurement(path)
    table, quantity = read_input_table(path, outputs=CHANNELS[:3])
    channels = {n: table[n] for n in CHANNELS if n in table}
    if not channels:
        raise DataError(f"{path}: row 1: no measured output (needs one of {', '.join(CHANNELS)})")
    return Measurement(
        path=path,
        t=table["t"],
        quantity=quantity,
        input=table["q"] if quantity == "flow" else table["p_line"],
        ambient=table.get("T_amb"),
        channels=channels,
    )


@dataclass
class Experiment:
    """A measurement and the simulation that reproduces it (see the module docstring).

    `sigma` holds the noise standard deviation of each channel (same units as the channel);
    `jaxacc.io.measurements.estimate_noise` fills it in from the data unless given.
    """

    name: str
    model: object  # jaxacc.Accumulator (static)
    params: P.Parameters
    settings: Settings
    t: np.ndarray  # measured times, shifted to start at 0 [s]
    data: dict  # {channel: measured values}
    uniform: bool
    sigma: dict = field(default_factory=dict)
    config: object = None  # the jaxacc.Config it belongs to

    @property
    def channels(self):
        return tuple(self.data)

    @property
    def n_residuals(self):
        return len(self.t) * len(self.data)


def with_input(cfg, t, value, quantity, ambient=None, position=None):
    """`(model, params)` of `cfg` driven by the tabulated input `value` at times `t` (and the
    ambient temperature `ambient`, if given), starting at rest at `position` when given."""
    amb = None if ambient is None else jnp.asarray(ambient)
    if quantity == "position":
        inp = Position(jnp.asarray(t), jnp.asarray(value), amb)
    else:
        inp = Table(jnp.asarray(t), jnp.asarray(value), amb, quantity=quantity)
    params = eqx.tree_at(lambda p: p.input, cfg.params, inp)
    model = cfg.model
    if position is not None:
        at = lambda p: p.initial.position  # noqa: E731 - may be None (not given in the config)
        value = jnp.asarray(position, float)
        params = eqx.tree_at(at, params, value, is_leaf=lambda x: x is None)
        model = Accumulator.for_parameters(model.eos, params, energy=model.energy)
    return model, params


def experiment(cfg, measurement: Measurement, sigma=None) -> Experiment:
    """The `Experiment` of `measurement` under the config `cfg` (a `jaxacc.Config`)."""
    m = measurement
    t = m.t - m.t[0]
    spring = is_gas_spring(cfg.model)
    if spring != (m.quantity == "position"):
        raise DataError(
            f"{m.path}: row 1: "
            + (
                'a position input (input.kind = "position") is measured as '
                "t, x, p_gas (no q or p_line column)"
                if spring
                else "a column 'x' without 'q' or "
                "'p_line' is a gas spring's log: it needs a config with input.kind = \"position\""
            )
        )
    if spring:
        _check_volume(cfg, m)
    if m.quantity == "pressure" and cfg.params.orifice is None:
        raise ConfigError(
            f"{m.path}: a line-pressure input ('p_line') needs an [orifice] table in the config"
        )
    x0 = None
    if "x" in m.channels:  # a measured output (not the input of a gas spring)
        x0 = float(m.channels["x"][0])
        stroke = float(cfg.params.geometry.stroke)
        if not 0.0 <= x0 <= stroke:
            raise DataError(
                f"{m.path}: row 2, column 'x': {x0:g} m is outside the stroke [0, {stroke:g}] m "
                "of the config"
            )
    model, params = with_input(cfg, t, m.input, m.quantity, m.ambient, x0)
    dt = np.diff(t)
    uniform = bool(np.ptp(dt) <= UNIFORM_RTOL * np.mean(dt))
    duration = float(t[-1])
    rate = 1.0 / float(np.mean(dt)) if uniform else 2.0 / float(np.mean(dt))
    settings = dataclasses.replace(cfg.settings, duration=duration, sample_rate=rate)
    if uniform and settings.n_samples != len(t):
        uniform = False
        settings = dataclasses.replace(settings, sample_rate=2 * rate)
    return Experiment(
        name=str(m.path),
        model=model,
        params=params,
        settings=settings,
        t=t,
        data=dict(m.channels),
        uniform=uniform,
        sigma=dict(sigma or {}),
        config=cfg,
    )


def _check_volume(cfg, m: Measurement):
    """Refuse positions where the gas spring's volume V_g0 - A x is not positive."""
    V = np.asarray(cfg.params.geometry.gas_volume_at(jnp.asarray(m.input)))
    bad = np.nonzero(~(V > 0.0))[0]
    if bad.size:
        raise DataError(
            f"{m.path}: row {int(bad[0]) + 2}, column 'x': {m.input[bad[0]]:g} m leaves a gas "
            f"volume of {V[bad[0]]:g} m^3 (geometry.gas_volume - A x must be positive)"
        )


def check_fittable(m: Measurement, cfg=None, what="a fit"):
    """Refuse (`DataError`, naming the file, row and column) a measurement that cannot be fitted
    although it is well-formed: fewer than `MIN_ROWS` rows, a constant measured channel (no
    information, no noise estimate), values outside `PLAUSIBLE` (or, with the config `cfg`, an
    x outside the stroke by more than `X_MARGIN`), a record longer than `MAX_DURATION`."""
    n = len(m.t)
    if n < MIN_ROWS:
        raise DataError(
            f"{m.path}: {n} data rows; {what} needs at least {MIN_ROWS} (the noise level of each "
            "channel is estimated from the data)"
        )
    span = float(m.t[-1] - m.t[0])
    if not span <= MAX_DURATION:
        raise DataError(
            f"{m.path}: row {n + 1}, column 't': the record spans {span:g} s (more than "
            f"{MAX_DURATION:g} s): is t in seconds?"
        )
    name = {"pressure": "p_line", "flow": "q", "position": "x"}[m.quantity]
    cols = {name: m.input, **m.channels}
    if m.ambient is not None:
        cols["T_amb"] = m.ambient
    if cfg is not None and m.quantity == "position":
        _check_volume(cfg, m)
    spring = m.quantity == "position" or (cfg is not None and is_gas_spring(cfg.model))
    stroke = None if cfg is None or spring else float(cfg.params.geometry.stroke)
    for c, v in cols.items():
        v = np.asarray(v, float)
        if c == "x":
            if stroke is None:
                continue
            lo, hi, unit = -X_MARGIN * stroke, (1 + X_MARGIN) * stroke, "m (the config's stroke)"
        else:
            lo, hi, unit = PLAUSIBLE[c]
        bad = np.nonzero((v < lo) | (v > hi))[0]
        if bad.size:
            raise DataError(
                f"{m.path}: row {int(bad[0]) + 2}, column {c!r}: {v[bad[0]]:g} is outside the "
                f"plausible range [{lo:g}, {hi:g}] {unit} (SI units expected)"
            )
    check_not_constant(m)


def check_not_constant(m: Measurement):
    """Refuse a measured channel that is constant in every row (a stuck or unplugged sensor): it
    carries no information, and its noise estimate would be the floor (~1e-6 Pa), so it would
    outweigh every other channel."""
    for c, v in m.channels.items():
        if np.ptp(v) == 0.0:
            raise DataError(
                f"{m.path}: column {c!r} is constant ({v[0]:g}) in all {len(m.t)} rows: it "
                "carries no information and no noise estimate (a stuck sensor?); drop the column"
            )


PRESSURE_SCALE = 100.0  # a stream's median pressure this far from the config's precharge: units


def check_stream(m: Measurement, cfg):
    """Refuse a monitoring stream the config cannot describe: what `check_fittable` refuses (too
    few rows for a noise estimate, implausible magnitudes, x outside the stroke, a constant
    channel), and pressures whose median lies more than a factor `PRESSURE_SCALE` from the
    config's precharge pressure (a stream in MPa or bar, not Pa)."""
    check_fittable(m, cfg, what="the monitor")
    p0 = _precharge(cfg)
    cols = {"p_line": m.input} if m.quantity == "pressure" else {}
    cols |= {c: m.channels[c] for c in ("p_gas", "p_hyd") if c in m.channels}
    for c, v in cols.items():
        med = float(np.median(np.abs(np.asarray(v, float))))
        if not p0 / PRESSURE_SCALE <= med <= p0 * PRESSURE_SCALE:
            hint = "is it in MPa?" if med < p0 else "is it in Pa (SI)?"
            raise DataError(
                f"{m.path}: column {c!r}: its median {med:g} Pa is {med / p0:.3g} times the "
                f"config's precharge pressure {p0:g} Pa: {hint}"
            )


def _precharge(cfg):
    """The precharge pressure [Pa] of `cfg` (from the gas mass at ambient temperature when the
    config gives the mass; a gas spring charged by `initial.gas_pressure`: that pressure)."""
    g = cfg.params.gas
    if g.precharge_pressure is not None:
        return float(g.precharge_pressure)
    if is_gas_spring(cfg.model) and cfg.params.initial.gas_pressure is not None:
        return float(cfg.params.initial.gas_pressure)  # the charge at the table's first row
    nu = cfg.params.geometry.gas_volume / g.mass
    return float(cfg.model.eos.pressure(cfg.params.ambient.temperature, nu))


def load_experiment(cfg, path, sigma=None) -> Experiment:
    """`experiment(cfg, read_measurement(path))`."""
    return experiment(cfg, read_measurement(path), sigma)


SIGMA_FLOOR = 1e-12  # relative to the channel's magnitude: keeps noise-free data finite


def estimate_noise(y):
    """Standard deviation of white noise on the sampled signal `y` [its units].

    Uses second differences d_i = y_{i+1} - 2 y_i + y_{i-1}: for white noise Var d = 6 sigma^2,
    while a smooth signal sampled at a rig's rate contributes only dt^2 y'' (tiny). The median
    absolute deviation (scaled by 1.4826) makes it robust against the few large differences at
    steps and friction breakaway. Quantisation with a step q adds its q/sqrt(12) as noise.
    """
    y = np.asarray(y, float)
    d = y[2:] - 2.0 * y[1:-1] + y[:-2]
    mad = 1.4826 * np.median(np.abs(d - np.median(d)))
    sigma = mad / np.sqrt(6.0)
    return float(max(sigma, SIGMA_FLOOR * max(np.max(np.abs(y)), 1e-300)))
