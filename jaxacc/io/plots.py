"""Every PNG the commands write: one simulation, a sweep, a Monte Carlo study.

Figures are `matplotlib.figure.Figure` objects drawn and saved without `pyplot`, so no backend
is selected and no process-wide matplotlib state changes (a library must not switch a user's
backend); `Figure.savefig` renders through Agg by itself. Units: SI inside, the display units
of `jaxacc.io.units.PLOT` on the axes only, each axis labelled with a physical name and its unit
(`units.label`), never an offset or a scientific-notation multiplier (`plain`).
"""

from pathlib import Path

import numpy as np

from ..solve import metrics as M
from .units import PLOT, QUANTITIES, key_name, label

GAMMA_N2 = 1.4  # c_p / c_v of nitrogen as an ideal diatomic gas: the adiabat guide's exponent


def load_library():
    """Import the parts of matplotlib that `save` uses (0.4-0.8 s on a 2-core machine,
    measured): `jaxacc simulate` runs it in a thread while its solve compiles
    (`jaxacc.solve.compiled.simulate_cached`'s `meanwhile`), so that the import is not paid
    after the solve. A failure is left to the plots' own import, which reports it."""
    try:
        import matplotlib.backends.backend_agg  # the renderer `Figure.savefig` picks
        import matplotlib.figure  # noqa: F401
    except Exception:  # noqa: BLE001 - raised again, in the command's thread, by the plots
        pass


def canvas(figsize=None):
    """An empty figure outside pyplot's registry (for layouts of its own: grid specs)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize)


def figure(nrows=1, ncols=1, **kw):
    """`(fig, axes)` like `pyplot.subplots`, for a figure outside pyplot's registry."""
    fig = canvas(kw.pop("figsize", None))
    return fig, fig.subplots(nrows, ncols, **kw)


# zlib level of the PNGs: 1 instead of Pillow's 6 halves the encoding (a 9 x 8 in figure of
# three panels at 110 dpi, 3126 points per line: 0.28 -> 0.15 s, scratch) for files ~14 %
# larger (192 -> 218 kB); `jaxacc simulate` writes three, after its solve.
PNG_COMPRESS_LEVEL = 1


def save(fig, path, dpi=100, tight=True):
    """Lay out (`tight_layout`, unless `tight` is False: a figure that placed its axes itself)
    and write `fig` as PNG; returns the path."""
    plain(fig)
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    return Path(path)


def plain(fig):
    """Tick labels as plain numbers on every linear axis of `fig`: no offset ("+5e6") and no
    scientific multiplier ("1e-3") at the axis end, which a reader misses or misreads."""
    from matplotlib.ticker import ScalarFormatter

    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            fmt = axis.get_major_formatter()
            if isinstance(fmt, ScalarFormatter):
                fmt.set_useOffset(False)
                fmt.set_scientific(False)


def scaled(name, values):
    """`(values in the plots' display units, unit)` of the series `name` (SI values)."""
    return PLOT.to(values, QUANTITIES[name][1])


def positive_band(value, std, k=3.0):
    """`(lower, upper)`: a +-k std band of a positive quantity, computed in log space,
    `value * exp(-+k * std / value)`, so it never reaches zero or below.

    For an estimate whose filter state is the logarithm (friction, tau: `std = value * sd(log)`,
    jaxacc/monitor/filter.py) this is that state's own +-k sigma band; for one with a linear
    state (gas mass, precharge) it is the lognormal band of the same relative std (first order:
    `value +- k std` when `std << value`). Non-positive values give NaN bounds (not drawn)."""
    value, std = np.asarray(value, float), np.asarray(std, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(value > 0, std / value, np.nan)
        return value * np.exp(-k * rel), value * np.exp(k * rel)


def guide_curves(volume, v0, p0, gamma=GAMMA_N2):
    """Ideal-gas guides through the point `(v0, p0)` at the volumes `volume`: the isotherm
    `p V = p0 v0` and the adiabat `p V^gamma = p0 v0^gamma`. Returns `(isotherm, adiabat)`."""
    volume = np.asarray(volume, float)
    return p0 * v0 / volume, p0 * (v0 / volume) ** gamma


def arrow_indices(x, y, n=6, span=0.03):
    """`[(i, j)]`: `n` pairs of sample indices along the curve `(x, y)`, evenly spread over its
    length (measured on axes scaled to unit range), `j` a few percent further along than `i`:
    an arrow from sample i to sample j points in the direction of travel."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    sx, sy = np.ptp(x) or 1.0, np.ptp(y) or 1.0
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x) / sx, np.diff(y) / sy))])
    if s[-1] <= 0:
        return []
    out = []
    for f in (np.arange(n) + 0.5) / n:
        i = int(np.searchsorted(s, f * s[-1]))
        j = int(np.searchsorted(s, min(f + span, 1.0) * s[-1]))
        i, j = min(i, len(s) - 2), min(max(j, i + 1), len(s) - 1)
        out.append((i, j))
    return out


def pv_loop(ax, volume, pressure, gamma=GAMMA_N2):
    """The pV chart of a run on `ax` (SI inputs): the path with arrows in the direction of
    travel, and the ideal-gas isotherm and adiabat through its start point as guides (the
    limits of a slow and of a fast compression of an ideal gas; the gap to them shows the heat
    exchanged and the real gas)."""
    v, v_unit = scaled("V_gas", volume)
    p, p_unit = scaled("p_gas", pressure)
    (line,) = ax.plot(v, p, lw=1.2, label="simulated")
    for i, j in arrow_indices(v, p):
        ax.annotate(
            "",
            xy=(v[j], p[j]),
            xytext=(v[i], p[i]),
            arrowprops=dict(arrowstyle="-|>", color=line.get_color(), lw=1.2, mutation_scale=14),
        )
    grid = np.linspace(np.min(v), np.max(v), 200)
    iso, adi = guide_curves(grid, v[0], p[0], gamma)
    ax.plot(grid, iso, "k--", lw=0.8, label="isotherm pV = const (through the start)")
    ax.plot(grid, adi, "k:", lw=0.8, label=f"adiabat pV^{gamma:g} = const (ideal gas)")
    ax.plot(v[:1], p[:1], "o", color=line.get_color(), ms=4, label="start")
    ax.set_xlabel(f"gas volume [{v_unit}]")
    ax.set_ylabel(f"gas pressure [{p_unit}]")
    ax.legend(fontsize=7)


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
    axes[0].plot(c["t"], scaled("p_gas", c["p_gas"])[0], label="gas p_gas")
    if not spring:
        axes[0].plot(c["t"], scaled("p_hyd", c["p_hyd"])[0], label="oil at the port p_hyd", ls="--")
    if not spring and np.all(np.isfinite(c["p_line"])):
        axes[0].plot(c["t"], scaled("p_line", c["p_line"])[0], label="line p_line", ls=":")
    axes[0].set_ylabel(f"pressure [{PLOT.unit('Pa')}]")
    axes[0].legend()
    axes[1].plot(c["t"], scaled("x", c["x"])[0])
    if not spring:
        axes[1].axhline(scaled("x", float(params.geometry.stroke))[0], color="grey", lw=0.5)
    axes[1].set_ylabel(label("x"))
    axes[2].plot(c["t"], scaled("T_gas", c["T_gas"])[0], label="gas T_gas")
    if "T_wall" in c:
        axes[2].plot(c["t"], scaled("T_wall", c["T_wall"])[0], label="wall T_wall")
    axes[2].set_ylabel(f"temperature [{PLOT.unit('K')}]")
    axes[2].set_xlabel(label("t"))
    axes[2].legend()
    fig.suptitle(title)
    written.append(save(fig, out_dir / "timeseries.png", dpi=110))

    fig, ax = figure(figsize=(6, 5))
    pv_loop(ax, c["V_gas"], c["p_gas"])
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
    ax.set_xlabel(label("v"))
    ax.set_ylabel(label("F_friction"))
    ax.legend()
    written.append(save(fig, out_dir / "friction.png", dpi=110))
    return written


def key_axis(key):
    """`(label, (factor, offset))` of a config key on a plot axis: its physical name and
    display unit (`"precharge pressure [MPa]"`), and the conversion of its SI values; the unit is
    the config reference's (`GUIDE`)."""
    from .reference import GUIDE
    from .units import CONVERSIONS

    si = GUIDE.get(key, ("",))[0]
    unit = PLOT.unit(si)
    conv = CONVERSIONS.get(si, {}).get(unit, (1.0, 0.0))
    return (f"{key_name(key)} [{unit}]" if si and si != "-" else key_name(key)), conv


def key_value(key, value):
    """`"precharge pressure = 4 MPa"`: a config key's SI value in words, in display units."""
    label, (factor, offset) = key_axis(key)
    unit = label.rsplit(" [", 1)[1].rstrip("]") if label.endswith("]") else ""
    return f"{key_name(key)} = {value * factor + offset:g} {unit}".rstrip()


def axis_label(key):
    """`"Coulomb friction F_C [N]"`: a config key on an axis, in words with its unit."""
    return key_axis(key)[0]


def metric_axis(name):
    """`(label, values -> display values)` of a metric of `metrics.NAMES`."""
    si = QUANTITIES[name][1]
    return label(name), (lambda v: PLOT.to(v, si)[0])


def sweep(out, keys, rows, mat, ok, names=M.NAMES, design=M.DESIGN):
    """sweep_<metric>.png: each design metric (`design`, columns of `mat` named by `names`)
    against each swept key, one line per combination of the other keys; returns the paths
    written."""
    written = []
    for name in design:
        m = names.index(name)
        fig, axes = figure(1, len(keys), figsize=(5 * len(keys), 4), squeeze=False)
        ylabel, to = metric_axis(name)
        for j, (ax, key) in enumerate(zip(axes[0], keys, strict=True)):
            xlabel, (factor, offset) = key_axis(key)
            others = [i for i in range(len(keys)) if i != j]
            groups = {tuple(r[others]) for r in rows}
            for g in sorted(groups):
                sel = ok & np.all(rows[:, others] == np.array(g), axis=1) if others else ok
                order = np.argsort(rows[sel, j])
                legend = ", ".join(key_value(keys[i], v) for i, v in zip(others, g, strict=True))
                x = rows[sel, j][order] * factor + offset
                ax.plot(x, to(mat[sel, m][order]), "o-", label=legend or None)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            if others and len(groups) <= 8:
                ax.legend(fontsize=7)
        written.append(save(fig, Path(out) / f"sweep_{name}.png", dpi=90))
    return written


def bands(path, ts, names, q, n):
    """bands.png: the 5-95 % band and the median `q[3, V, n_t]` of each tracked series over
    `n` samples."""
    fig, axes = figure(len(names), 1, figsize=(9, 2.5 * len(names)), sharex=True)
    for v, (ax, name) in enumerate(zip(axes, names, strict=True)):
        ax.fill_between(ts, scaled(name, q[0, v])[0], scaled(name, q[2, v])[0], alpha=0.3,
                        label="5-95 %")  # fmt: skip
        ax.plot(ts, scaled(name, q[1, v])[0], label="median")
        ax.set_ylabel(label(name))
    axes[0].legend()
    axes[0].set_title(f"{n} samples")
    axes[-1].set_xlabel(label("t"))
    return save(fig, path, dpi=100)


def histograms(path, metrics_ok, names=M.NAMES, design=M.DESIGN):
    """metrics.png: histograms of the design metrics `design` over the successful samples
    (`metrics_ok[n, len(names)]`), four to a row."""
    rows = -(-len(design) // 4)
    fig, axes = figure(rows, 4, figsize=(14, 3 * rows), squeeze=False)
    for ax in axes.ravel()[len(design) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.ravel(), design, strict=False):
        title, to = metric_axis(name)
        ax.hist(to(metrics_ok[:, names.index(name)]), bins=30)
        ax.set_title(title, fontsize=9)
        ax.set_ylabel("samples", fontsize=8)
    return save(fig, path, dpi=90)


def sizing(path, duty, curves, title=""):
    """sizing.png: the accumulator characteristic, port pressure against the oil volume
    delivered at the duty's flow, with the duty marked (`p_min`, `p_max`, the volume).
    `curves`: `[(label, volume [m^3][n_t], p_hyd [Pa][n_t], style)]`, each drawn up to the
    first sample below p_min."""
    unit, f = PLOT.unit("Pa"), float(PLOT.to(1.0, "Pa")[0])
    fig, ax = figure(figsize=(7.5, 5))
    for name, vol, p, style in curves:
        vol, p = np.asarray(vol), np.asarray(p)
        ok = np.isfinite(p)
        stop = int(np.argmax(~ok | (p < duty.p_min))) if np.any(~ok | (p < duty.p_min)) else len(p)
        stop = min(len(p), stop + 1)
        ax.plot(vol[:stop] * 1e3, p[:stop] * f, style, label=name, lw=1.2)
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
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return save(fig, path, dpi=110)
