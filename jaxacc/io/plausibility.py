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


EXTREMES = ("p_gas_min", "p_gas_max", "T_gas_min", "T_gas_max")  # summary.json / metrics names


def _warnings(eos, values):
    """The messages of the `(name, value, "p" or "T")` outside `VALIDATED[eos]`."""
    (p_lo, p_hi), t_range = VALIDATED[eos]
    out = []
    for name, v, kind in values:
        if kind == "p":
            why = _outside(name, v, (p_lo, p_hi), "MPa", MPA, eos, accept_low=ATMOSPHERE)
        else:
            why = _outside(name, v, t_range, "K", 1.0, eos)
        if why:
            out.append(why)
    return out


def _extreme_values(extremes):
    values = []
    for name in EXTREMES:
        v = extremes.get(name)
        if v is not None and np.isfinite(v):
            values.append((name.replace("_max", " max").replace("_min", " min"), v, name[0]))
    return values


def _key_kind(key):
    return "p" if key in PRESSURE_KEYS else "T" if key in TEMPERATURE_KEYS else None


def range_warnings(model, params, extremes=None):
    """Messages, one per value outside `VALIDATED[eos]`: the pressure and temperature keys of
    the config (`params`), and `extremes` (`{"p_gas_max": Pa, "T_gas_min": K, ...}`, e.g. a
    summary.json) of a solved run. Pressures below the range down to one atmosphere are not
    warned about: there every equation here tends to the ideal gas, which is exact in that limit."""
    from ..physics import parameters as P

    given = set(P.keys(params))
    keys = [k for k in PRESSURE_KEYS + TEMPERATURE_KEYS if k in given]
    values = [(k, float(P.get(params, k)), _key_kind(k)) for k in keys]
    return _warnings(eos_name(model), values + _extreme_values(extremes or {}))


def member_warnings(model, params, keys, rows, metrics=None, ok=None, names=(), invalid=None):
    """`range_warnings` for each member of a batch (sweep case, Monte Carlo sample): member i
    has the values `rows[i]` of `keys` and the config's (`params`) elsewhere; `metrics[i]`
    (columns `names`, e.g. `metrics.NAMES`) are its simulated extremes where `ok[i]`; a member
    with a non-empty `invalid[i]` (it broke a config rule: that is its cause) is left out.
    Returns `(config, members)`: the warnings of the config's own values that no member
    changes, and `{i: [messages]}` for the members with any."""
    eos = eos_name(model)
    config = [
        w for w in range_warnings(model, params) if not any(w.startswith(f"{k} =") for k in keys)
    ]
    rows = np.asarray(rows, float).reshape(len(rows), len(keys))
    varied = [(j, k, _key_kind(k)) for j, k in enumerate(keys) if _key_kind(k)]
    cols = [names.index(n) for n in EXTREMES if n in names] if metrics is not None else []
    members = {}
    for i in range(len(rows)):
        if invalid is not None and invalid[i]:
            continue
        values = [(k, float(rows[i, j]), kind) for j, k, kind in varied]
        if cols and (ok is None or ok[i]):
            values += _extreme_values({names[c]: float(metrics[i, c]) for c in cols})
        said = _warnings(eos, values) if values else []
        if said:
            members[i] = said
    return config, members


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
