"""Results out: trajectory.csv, summary.json and the plots of one simulation (SPEC section 3)."""

import json
import math
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .solve import Status, energy_balance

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
    """The trajectory as `{column: numpy array}` in the order of SPEC section 3.

    Only the samples the solver reached are kept: after a failure (step limit, cavitation, ...)
    the trajectory ends at the last computed sample instead of carrying non-finite rows.
    """
    names = TRAJECTORY_COLUMNS + tuple(c for c in EXTENSION_COLUMNS if c in model.state_names)
    states = np.stack([np.asarray(v) for v in sol.states.values()], axis=-1)
    bad = np.nonzero(~np.all(np.isfinite(states), axis=-1))[0]
    n = int(bad[0]) if bad.size else len(states)
    return {name: np.asarray(sol.series(name), float)[:n] for name in names}


def summary(model, params, sol, wall_time=None):
    """The metrics of `summary.json`: extremes, energy bookkeeping [J], solver statistics."""
    cols = columns(model, sol)
    code = int(sol.status)
    out = {}
    for name in ("p_gas", "p_hyd", "T_gas", "x"):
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


def plot_simulation(out_dir, model, params, sol, title=""):
    """PNG plots of one run: pressures, position, temperature, pV chart, friction vs velocity."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = columns(model, sol)
    out_dir = Path(out_dir)
    written = []
    if len(c["t"]) < 2:
        return written  # nothing to draw: the solve failed at its first step

    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(c["t"], c["p_gas"] / 1e6, label="p_gas")
    axes[0].plot(c["t"], c["p_hyd"] / 1e6, label="p_hyd", ls="--")
    if np.all(np.isfinite(c["p_line"])):
        axes[0].plot(c["t"], c["p_line"] / 1e6, label="p_line", ls=":")
    axes[0].set_ylabel("pressure [MPa]")
    axes[0].legend()
    axes[1].plot(c["t"], c["x"] * 1e3)
    axes[1].axhline(float(params.geometry.stroke) * 1e3, color="grey", lw=0.5)
    axes[1].set_ylabel("piston position [mm]")
    axes[2].plot(c["t"], c["T_gas"] - 273.15, label="T_gas")
    if "T_wall" in c:
        axes[2].plot(c["t"], c["T_wall"] - 273.15, label="T_wall")
    axes[2].set_ylabel("temperature [°C]")
    axes[2].set_xlabel("t [s]")
    axes[2].legend()
    fig.suptitle(title)
    fig.tight_layout()
    written.append(_save(fig, out_dir / "timeseries.png"))

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(c["V_gas"] * 1e3, c["p_gas"] / 1e6)
    ax.set_xlabel("gas volume [L]")
    ax.set_ylabel("gas pressure [MPa]")
    ax.set_title(f"pV chart {title}")
    fig.tight_layout()
    written.append(_save(fig, out_dir / "pv_chart.png"))

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(c["v"] * 1e3, c["F_friction"], lw=0.8, label="simulated")
    vmax = max(float(np.max(np.abs(c["v"]))), 1e-6)
    v = np.linspace(-vmax, vmax, 801)
    curve = eqx.filter_jit(lambda f, v: f.stribeck_force(v))(params.friction, v)
    ax.plot(v * 1e3, np.asarray(curve), "k:", label="Stribeck curve (steady state)")
    ax.set_xlabel("piston velocity [mm/s]")
    ax.set_ylabel("friction force [N]")
    ax.legend()
    fig.tight_layout()
    written.append(_save(fig, out_dir / "friction.png"))
    return written


def _save(fig, path):
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
