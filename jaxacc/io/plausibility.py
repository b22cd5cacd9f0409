"""Where the physics was checked, and the values of a run that lie outside it (docs/model.md,
"Validated range").

Each equation of state was compared with CoolProp over a pressure and temperature range
(docs/validation.md): the BWR equation, eq. (2), over 250-400 K and 1-40 MPa, the Span et al.
(2000) equation over 200-500 K and 1-60 MPa; the ideal gas is the BWR's range (it is only an
approximation of it there). A config value or a simulated extreme outside that range runs, but
the result is not vouched for: `range_warnings` names each such value, the `jaxacc` command prints
them on stderr and writes them into summary.json (`warnings`). Values where no equation of state
of nitrogen here means anything (below the triple point, 63.15 K, or above 2000 K; above
2200 MPa, the limit of the reference equation) are refused by the schema bounds instead.
"""

import numpy as np

from ..physics.gas import BWR, IdealGas
from ..physics.inputs import Table

MPA = 1e6
# (p_min, p_max) [Pa], (T_min, T_max) [K] of the comparisons with CoolProp (docs/validation.md)
VALIDATED = {
    "bwr": ((1.0 * MPA, 40.0 * MPA), (250.0, 400.0)),
    "ideal": ((1.0 * MPA, 40.0 * MPA), (250.0, 400.0)),
    "span2000": ((1.0 * MPA, 60.0 * MPA), (200.0, 500.0)),
}
ATMOSPHERE = 101325.0  # [Pa]: pressures down to it are not warned about below the range

PRESSURE_KEYS = ("gas.precharge_pressure",)
TEMPERATURE_KEYS = ("gas.precharge_temperature", "ambient.temperature", "initial.gas_temperature")


def eos_name(model):
    """ "bwr", "ideal" or "span2000": the config's `gas.model` of `model.eos`."""
    if isinstance(model.eos, BWR):
        return "bwr"
    if isinstance(model.eos, IdealGas):
        return "ideal"
    return "span2000"


def _outside(name, value, bounds, unit, scale, eos, accept_low=None):
    lo, hi = bounds
    if (lo if accept_low is None else accept_low) <= value <= hi:
        return None
    return (
        f"{name} = {value / scale:.4g} {unit} is outside the range in which the {eos} "
        f"equation of state was checked ({lo / scale:g}-{hi / scale:g} {unit}): not vouched for"
    )


def range_warnings(model, params, extremes=None):
    """Messages, one per value outside `VALIDATED[eos]`: the pressure and temperature keys of
    the config (`params`), and `extremes` (`{"p_gas_max": Pa, "T_gas_min": K, ...}`, e.g. a
    summary.json) of a solved run. Pressures below the range down to one atmosphere are not
    warned about: there every equation here tends to the ideal gas, which is exact in that limit."""
    from ..physics import parameters as P

    eos = eos_name(model)
    (p_lo, p_hi), t_range = VALIDATED[eos]
    given = set(P.keys(params))
    out = []
    values = [(k, float(P.get(params, k)), "p") for k in PRESSURE_KEYS if k in given]
    values += [(k, float(P.get(params, k)), "T") for k in TEMPERATURE_KEYS if k in given]
    for name in ("p_gas_min", "p_gas_max", "T_gas_min", "T_gas_max"):
        v = (extremes or {}).get(name)
        if v is not None and np.isfinite(v):
            values.append((name.replace("_max", " max").replace("_min", " min"), v, name[0]))
    for name, v, kind in values:
        if kind == "p":
            why = _outside(name, v, (p_lo, p_hi), "MPa", MPA, eos, accept_low=ATMOSPHERE)
        else:
            why = _outside(name, v, t_range, "K", 1.0, eos)
        if why:
            out.append(why)
    return out


def input_warnings(params, settings):
    """A tabulated input (`kind = "csv"`) that does not cover the simulated span
    [0, duration]: outside its rows it is held at its first or last value, which the user may
    not have meant (a table that starts at t = 5 s drives a 2 s run with its first value only)."""
    inp = params.input
    if not isinstance(inp, Table):
        return []
    t0, t1 = float(inp.t[0]), float(inp.t[-1])
    gaps = []
    if t0 > 0.0:
        gaps.append(f"starts at t = {t0:g} s")
    if t1 < settings.duration:
        gaps.append(f"ends at t = {t1:g} s")
    if not gaps:
        return []
    return [
        f"input table {' and '.join(gaps)}, the simulation spans 0-{settings.duration:g} s: the "
        "input is held at its first/last value outside the table"
    ]
