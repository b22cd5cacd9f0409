"""Display units: the one table of conversions from the SI units jaxacc computes in.

Everything inside is SI (Pa, m^3, m^3/s, K, m, kg, s). Only what a person reads is converted:
the axes of the plots (`PLOT`: MPa, mm, L), and, where a user asks with `--units`, the
figures a command prints and the columns of its CSV files (`Units.parse("bar,L,L/min,C")`).
A converted CSV column names its unit in the header (`p_gas[bar]`); an SI column keeps its
bare name, so the default output is what it always was.

    display = SI * factor + offset        SI = (display - offset) / factor

The offset is only for the temperature in °C (an absolute temperature, never a difference).
"""

import numpy as np

from ..errors import ConfigError

# SI unit -> {display unit: (factor, offset)}: the one conversion table
CONVERSIONS = {
    "Pa": {"Pa": (1.0, 0.0), "kPa": (1e-3, 0.0), "MPa": (1e-6, 0.0), "bar": (1e-5, 0.0)},
    "m^3": {"m^3": (1.0, 0.0), "L": (1e3, 0.0)},
    "m^3/s": {"m^3/s": (1.0, 0.0), "L/min": (6e4, 0.0), "L/s": (1e3, 0.0)},
    "K": {"K": (1.0, 0.0), "°C": (1.0, -273.15)},
    "m": {"m": (1.0, 0.0), "mm": (1e3, 0.0)},
    "m/s": {"m/s": (1.0, 0.0), "mm/s": (1e3, 0.0)},
    "kg": {"kg": (1.0, 0.0), "g": (1e3, 0.0)},
    "kg/s": {"kg/s": (1.0, 0.0), "g/min": (6e4, 0.0)},
}

# what `--units` takes: the spelling a user types -> (SI unit, display unit)
CHOICES = {
    "bar": ("Pa", "bar"),
    "mpa": ("Pa", "MPa"),
    "l": ("m^3", "L"),
    "l/min": ("m^3/s", "L/min"),
    "c": ("K", "°C"),
    "degc": ("K", "°C"),
    "°c": ("K", "°C"),
}
ENGINEERING = "bar,L,L/min,C"  # `--units eng`: all four

# series / column name -> (what it is, SI unit): the labels of the plots and of the CSV columns
QUANTITIES = dict(
    t=("time", "s"),
    x=("piston position", "m"),
    v=("piston velocity", "m/s"),
    z=("friction bristle deflection", "m"),
    T_gas=("gas temperature", "K"),
    T_wall=("wall temperature", "K"),
    p_gas=("gas pressure", "Pa"),
    p_hyd=("port pressure", "Pa"),
    p_line=("line pressure", "Pa"),
    q=("flow into the port", "m^3/s"),
    F_friction=("friction force", "N"),
    V_gas=("gas volume", "m^3"),
    gas_mass=("gas mass", "kg"),
    precharge_equivalent=("precharge equivalent", "Pa"),
    coulomb=("Coulomb friction F_C", "N"),
    static=("static friction F_S", "N"),
    thermal_time_constant=("thermal time constant", "s"),
    gas_mass_rate=("gas mass rate", "kg/s"),
    # the metrics of sweep.csv / samples.csv (`jaxacc.solve.metrics.NAMES`)
    p_gas_max=("highest gas pressure", "Pa"),
    p_gas_min=("lowest gas pressure", "Pa"),
    p_hyd_max=("highest oil pressure", "Pa"),
    p_hyd_min=("lowest oil pressure", "Pa"),
    T_gas_max=("highest gas temperature", "K"),
    T_gas_min=("lowest gas temperature", "K"),
    x_max=("largest piston position", "m"),
    x_min=("smallest piston position", "m"),
    stroke_used=("stroke used", "m"),
    stroke_fraction=("fraction of the stroke used", "-"),
    energy_stored=("energy stored", "J"),
    heat_loss_per_cycle=("heat loss per cycle (last full cycle)", "J"),
    friction_loss_per_cycle=("friction loss per cycle (last full cycle)", "J"),
    cycle_efficiency=("cycle efficiency", "-"),
    energy_in=("energy in", "J"),
    heat_out=("heat out", "J"),
    friction_work=("friction work", "J"),
    orifice_work=("orifice work", "J"),
    energy_balance_residual=("energy balance residual", "J"),
    # a gas spring's (`metrics.GAS_SPRING_NAMES`)
    work_in=("net piston work on the gas", "J"),
    leak_work=("flow work of leaked gas", "J"),
)
# config keys a plot may name (sweep axes): a physical name instead of the dotted key
KEY_NAMES = {
    "friction.coulomb": "Coulomb friction F_C",
    "friction.static": "static friction F_S",
    "friction.viscous": "viscous friction coefficient F_v",
    "gas.thermal_time_constant": "thermal time constant",
    "gas.precharge_pressure": "precharge pressure",
    "gas.precharge_temperature": "precharge temperature",
    "geometry.gas_volume": "nominal gas volume",
    "geometry.piston_diameter": "piston diameter",
    "geometry.inclination": "inclination",
    "ambient.temperature": "ambient temperature",
    "input.amplitude": "input amplitude",
    "input.frequency": "input frequency",
}


class Units:
    """A choice of display unit per SI unit (those not chosen stay SI)."""

    def __init__(self, chosen=None):
        self.chosen = dict(chosen or {})
        for si, unit in self.chosen.items():
            if unit not in CONVERSIONS.get(si, {}):
                raise ValueError(f"no conversion from {si} to {unit}")

    @classmethod
    def parse(cls, text):
        """`--units`: "si" (the default), "eng" (bar, L, L/min, °C) or a comma list of
        bar, MPa, L, L/min, C; a one-line `ConfigError` for anything else."""
        text = (text or "si").strip()
        if text.lower() == "si":
            return cls()
        if text.lower() in ("eng", "engineering"):
            text = ENGINEERING
        chosen = {}
        for token in (t.strip() for t in text.split(",") if t.strip()):
            if token.lower() not in CHOICES:
                raise ConfigError(
                    f"--units: {token!r} is not one of si, eng, bar, MPa, L, L/min, C"
                )
            si, unit = CHOICES[token.lower()]
            chosen[si] = unit
        return cls(chosen)

    def unit(self, si):
        """The display unit of the SI unit `si`."""
        return self.chosen.get(si, si)

    def to(self, values, si):
        """`(values in the display unit, display unit)` of `values` in `si` (SI values are
        returned as they are: not even a -0.0 changes)."""
        unit = self.unit(si)
        if unit == si:
            return np.asarray(values, float), unit
        factor, offset = CONVERSIONS.get(si, {si: (1.0, 0.0)})[unit]
        return np.asarray(values, float) * factor + offset, unit

    def to_difference(self, values, si):
        """A difference (a std, a range) of `si` in the display unit: the factor without the
        offset (a std of 2 K is a std of 2 °C)."""
        factor, _ = CONVERSIONS.get(si, {si: (1.0, 0.0)})[self.unit(si)]
        return np.asarray(values, float) * factor

    def merged(self, other):
        """These units with `other`'s choices on top (a command's defaults, then `--units`)."""
        return Units({**self.chosen, **other.chosen})

    def back(self, values, si):
        """SI values of `values` given in the display unit of `si` (the inverse of `to`)."""
        factor, offset = CONVERSIONS.get(si, {si: (1.0, 0.0)})[self.unit(si)]
        return (np.asarray(values, float) - offset) / factor

    def header(self, name, si):
        """A CSV column name: `name[unit]` when converted, the bare `name` in SI."""
        unit = self.unit(si)
        return name if unit == si else f"{name}[{unit}]"

    def columns(self, cols, si_of):
        """`{header: converted values}` of `{name: SI values}`; `si_of(name)` is a column's SI
        unit (None: left as it is). A column `<name>_std` is a difference (no offset)."""
        out = {}
        for name, values in cols.items():
            si = si_of(name)
            if si is None:
                out[name] = values
            elif name.endswith("_std"):
                out[self.header(name, si)] = self.to_difference(values, si)
            else:
                out[self.header(name, si)] = self.to(values, si)[0]
        return out

    def text(self, value, si, digits=4):
        """`"50.00 bar"`: a value in the display unit with `digits` significant-ish decimals."""
        v, unit = self.to(value, si)
        return f"{float(v):.{digits}g} {unit}"


SI = Units()
PRINTED = Units({"Pa": "MPa"})  # the figures a command prints (pressures in MPa, as always)
# the axes of the plots (not affected by --units)
PLOT = Units({"Pa": "MPa", "m": "mm", "m/s": "mm/s", "m^3": "L", "kg/s": "g/min", "K": "°C"})


def si_unit(name):
    """The SI unit of a series, column or metric `name` (`QUANTITIES`; `<name>_std` as
    `<name>`; a config key by the config reference's `GUIDE`), or None (left as it is)."""
    base = name[: -len("_std")] if name.endswith("_std") else name
    if base in QUANTITIES:
        return QUANTITIES[base][1]
    from .reference import GUIDE

    unit = GUIDE.get(base, (None,))[0]
    return unit if unit in CONVERSIONS else None


def label(name, units=PLOT):
    """`"gas pressure [MPa]"`: the axis label of a series or metric, its physical name and unit
    (none for a dimensionless one)."""
    what, si = QUANTITIES[name]
    return what if si == "-" else f"{what} [{units.unit(si)}]"


def key_name(key):
    """A config key in words: `KEY_NAMES`, else the dotted key's parts (`"orifice area"`)."""
    return KEY_NAMES.get(key, key.replace(".", " ").replace("_", " "))
