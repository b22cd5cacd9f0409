"""Every PNG the commands write: one simulation, a sweep, a Monte Carlo study.

Figures are `matplotlib.figure.Figure` objects drawn and saved without `pyplot`, so no backend
is selected and no process-wide matplotlib state changes (a library must not switch a user's
backend); `Figure.savefig` renders through Agg by itself. Units: SI inside, the display units
of `DISPLAY` on the axes only.
"""

from pathlib import Path

import numpy as np

from ..solve import metrics as M

# series name -> (axis unit, factor from SI): the one table of display units
DISPLAY = dict(
    p_gas=("MPa", 1e-6),
    p_hyd=("MPa", 1e-6),
    p_line=("MPa", 1e-6),
    x=("mm", 1e3),
    v=("mm/s", 1e3),
    T_gas=("K", 1.0),
    T_wall=("K", 1.0),
    V_gas=("L", 1e3),
    F_friction=("N", 1.0),
)


def canvas(figsize=None):
    """An empty figure outside pyplot's registry (for layouts of its own: grid specs)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def figure(nrows=1, ncols=1, **kw):
    """`(fig, axes)` like `pyplot.subplots`, for a figure outside pyplot's registry."""
    fig = canvas(kw.pop("figsize", None))
    return fig, fig.subplots(nrows, ncols, **kw)


def save(fig, path, dpi=100, tight=True):
    """Lay out (`tight_layout`, unless `tight` is False: a figure that placed its axes itself)
    and write `fig` as PNG; returns the path."""
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return Path(path)


def scaled(name, values):
    """`(values in display units, unit)` for a series of `DISPLAY`."""
    unit, factor = DISPLAY[name]
    return np.asarray(values) * factor, unit


def simulation(out_dir, model, params, sol, title=""):
    """timeseries.png, pv_chart.png, friction.png (not for a gas spring) of one run; returns
    the paths written."""
    import equinox as eqx

    from .report import columns

    c = columns(model, sol)
    out_dir = Path(out_dir)
    written = []
    if len(c["t"]) < 2:
        return written  # nothing to draw: the solve failed at its first step

    spring = "p_hyd" not in c  # a gas spring (position input): no fluid, no friction
    fig, axes = figure(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(c["t"], scaled("p_gas", c["p_gas"])[0], label="p_gas")
    if not spring:
        axes[0].plot(c["t"], scaled("p_hyd", c["p_hyd"])[0], label="p_hyd", ls="--")
    if not spring and np.all(np.isfinite(c["p_line"])):
        axes[0].plot(c["t"], scaled("p_line", c["p_line"])[0], label="p_line", ls=":")
    axes[0].set_ylabel(f"pressure [{DISPLAY['p_gas'][0]}]")
    axes[0].legend()
    x, unit = scaled("x", c["x"])
    axes[1].plot(c["t"], x)
    if not spring:
        axes[1].axhline(scaled("x", float(params.geometry.stroke))[0], color="grey", lw=0.5)
    axes[1].set_ylabel(f"piston position [{unit}]")
    axes[2].plot(c["t"], c["T_gas"] - 273.15, label="T_gas")
    if "T_wall" in c:
        axes[2].plot(c["t"], c["T_wall"] - 273.15, label="T_wall")
    axes[2].set_ylabel("temperature [°C]")
    axes[2].set_xlabel("t [s]")
    axes[2].legend()
    fig.suptitle(title)
    written.append(save(fig, out_dir / "timeseries.png", dpi=110))

    fig, ax = figure(figsize=(6, 5))
    ax.plot(scaled("V_gas", c["V_gas"])[0], scaled("p_gas", c["p_gas"])[0])
    ax.set_xlabel(f"gas volume [{DISPLAY['V_gas'][0]}]")
    ax.set_ylabel(f"gas pressure [{DISPLAY['p_gas'][0]}]")
    ax.set_title(f"pV chart {title}")
    written.append(save(fig, out_dir / "pv_chart.png", dpi=110))
    if spring:
        return written

    fig, ax = figure(figsize=(6, 5))
    ax.plot(scaled("v", c["v"])[0], c["F_friction"], lw=0.8, label="simulated")
    vmax = max(float(np.max(np.abs(c["v"]))), 1e-6)
    v = np.linspace(-vmax, vmax, 801)
    curve = eqx.filter_jit(lambda f, v: f.stribeck_force(v))(params.friction, v)
    ax.plot(scaled("v", v)[0], np.asarray(curve), "k:", label="Stribeck curve (steady state)")
    ax.set_xlabel(f"piston velocity [{DISPLAY['v'][0]}]")
    ax.set_ylabel("friction force [N]")
    ax.legend()
    written.append(save(fig, out_dir / "friction.png", dpi=110))
    return written


def axis_label(key):
    """`"friction.coulomb [N]"`: a dotted key with its unit (the config reference's `GUIDE`)."""
    from .reference import GUIDE

    unit = GUIDE.get(key, ("",))[0]
    return f"{key} [{unit}]" if unit and unit != "-" else key


def sweep(out, keys, rows, mat, ok, names=M.NAMES, design=M.DESIGN):
    """sweep_<metric>.png: each design metric (`design`, columns of `mat` named by `names`)
    against each swept key, one line per combination of the other keys; returns the paths
    written."""
    written = []
    for name in design:
        m = names.index(name)
        fig, axes = figure(1, len(keys), figsize=(5 * len(keys), 4), squeeze=False)
        for j, (ax, key) in enumerate(zip(axes[0], keys, strict=True)):
            others = [i for i in range(len(keys)) if i != j]
            groups = {tuple(r[others]) for r in rows}
            for g in sorted(groups):
                sel = ok & np.all(rows[:, others] == np.array(g), axis=1) if others else ok
                order = np.argsort(rows[sel, j])
                label = ", ".join(f"{keys[i]}={v:g}" for i, v in zip(others, g, strict=True))
                ax.plot(rows[sel, j][order], mat[sel, m][order], "o-", label=label or None)
            ax.set_xlabel(axis_label(key))
            ax.set_ylabel(f"{name} [{M.UNITS[name]}]")
            ax.ticklabel_format(axis="y", useOffset=False)
            if others and len(groups) <= 8:
                ax.legend(fontsize=7)
        written.append(save(fig, Path(out) / f"sweep_{name}.png", dpi=90))
    return written


def bands(path, ts, names, q, n):
    """bands.png: the 5-95 % band and the median `q[3, V, n_t]` of each tracked series over
    `n` samples."""
    fig, axes = figure(len(names), 1, figsize=(9, 2.5 * len(names)), sharex=True)
    for v, (ax, name) in enumerate(zip(axes, names, strict=True)):
        unit, f = DISPLAY[name]
        ax.fill_between(ts, q[0, v] * f, q[2, v] * f, alpha=0.3, label="5-95 %")
        ax.plot(ts, q[1, v] * f, label="median")
        ax.set_ylabel(f"{name} [{unit}]")
    axes[0].legend()
    axes[0].set_title(f"{n} samples")
    axes[-1].set_xlabel("t [s]")
    return save(fig, path, dpi=100)


def histograms(path, metrics_ok, names=M.NAMES, design=M.DESIGN):
    """metrics.png: histograms of the design metrics `design` over the successful samples
    (`metrics_ok[n, len(names)]`), four to a row."""
    rows = -(-len(design) // 4)
    fig, axes = figure(rows, 4, figsize=(14, 3 * rows), squeeze=False)
    for ax in axes.ravel()[len(design) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.ravel(), design, strict=False):
        ax.hist(metrics_ok[:, names.index(name)], bins=30)
        ax.set_title(f"{name} [{M.UNITS[name]}]", fontsize=9)
    return save(fig, path, dpi=90)


def sizing(path, duty, curves, title=""):
    """sizing.png: the accumulator characteristic, port pressure against the oil volume
    delivered at the duty's flow, with the duty marked (`p_min`, `p_max`, the volume).
    `curves`: `[(label, volume [m^3][n_t], p_hyd [Pa][n_t], style)]`, each drawn up to the
    first sample below p_min."""
    unit, f = DISPLAY["p_hyd"]
    fig, ax = figure(figsize=(7.5, 5))
    for label, vol, p, style in curves:
        vol, p = np.asarray(vol), np.asarray(p)
        ok = np.isfinite(p)
        stop = int(np.argmax(~ok | (p < duty.p_min))) if np.any(~ok | (p < duty.p_min)) else len(p)
        stop = min(len(p), stop + 1)
        ax.plot(vol[:stop] * 1e3, p[:stop] * f, style, label=label, lw=1.2)
    ax.axhline(duty.p_min * f, color="k", lw=0.8, ls=":")
    ax.axhline(duty.p_max * f, color="k", lw=0.8, ls=":")
    ax.axvline(duty.volume * 1e3, color="k", lw=0.8, ls=":")
    ax.fill_between(
        [0.0, duty.volume * 1e3], duty.p_min * f, duty.p_max * f, color="tab:green", alpha=0.08
    )
    ax.annotate(
        f"duty: {duty.volume * 1e3:.3g} L in {duty.time:g} s, p >= {duty.p_min * f:.3g} {unit}",
        (duty.volume * 1e3, duty.p_min * f),
        textcoords="offset points",
        xytext=(4, -14),
        fontsize=8,
    )
    ax.set_xlabel("oil delivered at the duty's flow [L]")
    ax.set_ylabel(f"port pressure p_hyd [{unit}]")
    ax.ticklabel_format(useOffset=False)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return save(fig, path, dpi=110)
