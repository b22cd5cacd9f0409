"""Results out: trajectory.csv and summary.json of one simulation (docs/simulate.md), and the cases
table of `sweep.csv` / `samples.csv`. The plots are in `plots`."""

import csv
import json
import math
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from ..solve import Status, energy_balance

TRAJECTORY_COLUMNS = (
    "t",
    "x",
    "v",
    "z",
    "T_gas",
    "p_gas",
    "p_hyd",
    "q",
    "p_line",
    "F_friction",
    "V_gas",
)
EXTENSION_COLUMNS = ("T_wall", "gas_mass")
ENERGY_KEYS = ("energy_in", "heat_out", "friction_work", "orifice_work", "energy_balance_residual")


def columns(model, sol):
    """The trajectory as `{column: numpy array}` in the order of docs/simulate.md.

    Only the samples the solver reached are kept: after a failure (step limit, cavitation, ...)
    the trajectory ends at the last computed sample instead of carrying non-finite rows.
    """
    names = TRAJECTORY_COLUMNS + tuple(c for c in EXTENSION_COLUMNS if c in model.state_names)
    names = tuple(c for c in names if c in sol.names)  # a gas spring: t, x, v, T_gas, p_gas, V_gas
    states = np.stack([np.asarray(v) for v in sol.states.values()], axis=-1)
    bad = np.nonzero(~np.all(np.isfinite(states), axis=-1))[0]
    n = int(bad[0]) if bad.size else len(states)
    return {name: np.asarray(sol.series(name), float)[:n] for name in names}


def summary(model, params, sol, wall_time=None):
    """The metrics of `summary.json`: extremes, energy bookkeeping [J], solver statistics."""
    cols = columns(model, sol)
    code = int(sol.status)
    out = {}
    for name in (n for n in ("p_gas", "p_hyd", "T_gas", "x") if n in cols):
        out[f"{name}_max"] = float(np.max(cols[name])) if len(cols["t"]) else None
        out[f"{name}_min"] = float(np.min(cols[name])) if len(cols["t"]) else None
    n = len(cols["t"])
    if code != Status.OK:
        out["computed_until"] = float(cols["t"][-1]) if n else 0.0
    if model.energy and n:
        # Up to the last computed sample (the whole run unless it failed).
        computed = jax.tree.map(lambda a: a[:n] if np.ndim(a) else a, sol)
        balance = eqx.filter_jit(energy_balance)(model, params, computed)  # one compiled call
        out.update({k: float(v) for k, v in balance.items()})
    elif model.energy:
        out.update(dict.fromkeys(ENERGY_KEYS))
    if model.wall and "wall_heat_out" not in out:
        # Without the energy integrals: trapezoid of G_a (T_wall - T_amb) over the samples.
        t_amb = np.asarray(sol.series("T_amb"))[: len(cols["t"])]
        out["wall_heat_out"] = float(
            np.sum(
                params.wall.ambient_conductance
                * np.diff(cols["t"])
                * 0.5
                * _pair_sum(cols["T_wall"] - t_amb)
            )
        )
    if model.leakage:
        out["gas_lost"] = float(cols["gas_mass"][0] - cols["gas_mass"][-1])
    out.update(
        steps=int(sol.steps),
        rejected_steps=int(sol.rejected_steps),
        status=Status(code).message,
        status_code=code,
        wall_time=wall_time,
    )
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()
    }


def _pair_sum(a):
    return a[1:] + a[:-1]


def write_trajectory(path, cols):
    """Write `{column: array}` as CSV with a header row (`nan` for missing values)."""
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


def write_json(path, obj):
    Path(path).write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_member_warnings(path, config, members, index):
    """warnings.json of a batch: `{"config": [...], "<index>s": [{"<index>": i, "warnings":
    [...]}, ...]}` (`plausibility.member_warnings`; `index` "case" or "sample", the member's
    row in sweep.csv / samples.csv, from 0)."""
    cases = [{index: int(i), "warnings": w} for i, w in sorted(members.items())]
    write_json(path, {"config": config, f"{index}s": cases})
    return Path(path)


def cause(code, reason=""):
    """The `cause` cell of a case: "ok", the given `reason` (e.g. an invalid draw), or the
    message of the solver status `code`."""
    if reason:
        return reason
    return "ok" if int(code) == Status.OK else Status(int(code)).message


def write_cases(
    path, keys, rows, metrics, steps, status, reasons=None, index=None, names=None, units=None
):
    """The cases table of `sweep.csv` and `samples.csv`: one row per case, `[index column]`, the
    varied `keys`, the metrics `names` (`metrics[n, len(names)]`; default `metrics.NAMES`,
    `metrics.names(model)` for a gas spring), `steps`, `status` and `cause`. A failed case's
    metric cells are empty, never NaN. `index`: name of a leading column numbering the cases
    (`"sample"`), or None. `reasons[i]`: a cause that overrides the status message (an invalid
    draw). `units` (`jaxacc.io.units.Units`): converts the key and metric columns it has a unit
    for (the header names it); SI by default."""
    from ..solve import metrics as M
    from .units import SI, si_unit

    units = units or SI
    names = M.NAMES if names is None else tuple(names)
    columns, nk = [*keys, *names], len(keys)
    sis = [si_unit(n) for n in columns]
    table = np.column_stack([np.asarray(rows, float).reshape(len(rows), nk), metrics])
    table = np.column_stack(
        [units.to(col, si)[0] if si else col for col, si in zip(table.T, sis, strict=True)]
    )
    header = [units.header(n, si) if si else n for n, si in zip(columns, sis, strict=True)]

    def fmt(v):
        return f"{v:.10g}"

    status = np.asarray(status)
    with Path(path).open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*([index] if index else []), *header, "steps", "status", "cause"])
        for i in range(len(rows)):
            ok = int(status[i]) == Status.OK
            mvals = [fmt(v) for v in table[i, nk:]] if ok else [""] * len(names)
            reason = reasons[i] if reasons is not None else ""
            w.writerow(
                [
                    *([i] if index else []),
                    *(fmt(v) for v in table[i, :nk]),
                    *mvals,
                    int(steps[i]),
                    int(status[i]),
                    cause(status[i], reason),
                ]
            )
    return Path(path)
