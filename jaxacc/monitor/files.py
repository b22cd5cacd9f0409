"""The files of `jaxacc monitor`: a measurement stream through a `Monitor`, estimates.csv,
alarms.json, monitor.json and monitor.png (docs/monitor.md)."""

import numpy as np

from ..errors import ConfigError
from ..io.measurements import estimate_noise
from .filter import Monitor, Tuning

COLUMNS = (
    ("gas_mass", "gas_mass"),
    ("precharge_equivalent", "precharge_equivalent"),
    ("friction_coulomb", "coulomb"),
    ("friction_static", "static"),
    ("thermal_time_constant", "thermal_time_constant"),
    ("gas_mass_rate", "gas_mass_rate"),
    ("T_gas", "T_gas"),
)


def run_stream(cfg, measurement, alarm=0.95, noise=None, tuning=None, progress=None):
    """Feed a measurement (`jaxacc.io.measurements.Measurement`) through a `Monitor`, one sample
    at a time. The sensor noise of each channel is `noise[channel]` when given, else estimated from
    the stream (`jaxacc.io.measurements.estimate_noise`). Returns `(rows, monitor, noise)`."""
    m = measurement
    tuning = Tuning() if tuning is None else tuning
    noise = {c: (noise or {}).get(c) or estimate_noise(v) for c, v in m.channels.items()}
    mon = Monitor(cfg, tuple(m.channels), noise, m.quantity, tuning, alarm)
    rows = []
    amb = m.ambient
    for k in range(len(m.t)):
        meas = {c: v[k] for c, v in m.channels.items()}
        est, _ = mon.update(m.t[k], m.input[k], meas, None if amb is None else amb[k])
        rows.append(est)
        if progress is not None:
            progress(k)
    return rows, mon, noise


def write_estimates(path, rows):
    """`estimates.csv`: t, then each estimate and its std (SPEC section 6), then `nis`."""
    names = ["t"] + [f"{c}{s}" for c, _ in COLUMNS for s in ("", "_std")] + ["nis"]
    data = np.array(
        [
            [r["t"]] + [r[f"{k}{s}"] for _, k in COLUMNS for s in ("", "_std")] + [r["nis"]]
            for r in rows
        ]
    )
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    return path


def plot_monitor(path, rows, alarms, threshold, not_estimable, title=""):
    """`monitor.png`: precharge equivalent, friction, time constant with +-3 std bands and the
    alarms marked; estimates the data do not inform are labelled so."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([r["t"] for r in rows])
    panels = [
        ("precharge equivalent [MPa]", [("precharge_equivalent", 1e-6)]),
        ("friction [N]", [("coulomb", 1.0), ("static", 1.0)]),
        ("thermal time constant [s]", [("thermal_time_constant", 1.0)]),
        ("gas mass rate [g/min]", [("gas_mass_rate", 6e4)]),
    ]
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 10), sharex=True)
    for ax, (label, series) in zip(axes, panels, strict=True):
        for key, scale in series:
            v = np.array([r[key] for r in rows]) * scale
            s = np.array([r[key + "_std"] for r in rows]) * scale
            name = {"coulomb": "Coulomb F_C", "static": "static F_S"}.get(key, key)
            if key in not_estimable:
                name += " (NOT ESTIMABLE)"
            (line,) = ax.plot(t, v, lw=1.0, label=name)
            ax.fill_between(t, v - 3 * s, v + 3 * s, color=line.get_color(), alpha=0.25, lw=0)
        ax.set_ylabel(label)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].axhline(threshold * 1e-6, color="k", ls="--", lw=0.8, label="alarm threshold")
    for a in alarms:
        for ax in axes:
            ax.axvline(a["t"], color="r", lw=1.0)
        axes[0].annotate(a["kind"], (a["t"], threshold * 1e-6), color="r", fontsize=8)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{title} (bands: +-3 std; red: alarms)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_files(config, data, out=None, alarm=0.95):
    """The whole `jaxacc monitor` command: load, monitor the stream, write estimates.csv,
    alarms.json, monitor.json and monitor.png. Returns `(summary, written paths)`."""
    from pathlib import Path

    from ..io.config import load
    from ..io.measurements import check_stream, read_measurement
    from ..studies.checkpoint import OutLock

    if not (0.0 < alarm < 10.0):
        raise ConfigError(f"--precharge-alarm: {alarm:g} is not a fraction of the precharge")
    cfg = load(config)
    meas = read_measurement(data)
    check_stream(meas, cfg)  # a stuck sensor, a stream in MPa
    out = Path(out or Path("runs") / f"monitor_{Path(data).stem}")
    with OutLock(out):
        return _monitor_into(cfg, meas, Path(data), out, alarm)


def _monitor_into(cfg, meas, data, out, alarm):
    """`run_files` once the inputs are checked and `out` is locked."""
    import time

    from ..io.report import write_json

    first = []  # the first sample compiles the filter's update: the throughput excludes it
    start = time.perf_counter()
    rows, mon, noise = run_stream(
        cfg, meas, alarm, progress=lambda k: first.append(time.perf_counter()) if k == 0 else None
    )
    wall = max(time.perf_counter() - first[0], 1e-9)
    compile_time = first[0] - start
    unknown = rows[-1]["unidentified"]
    span = float(meas.t[-1] - meas.t[0])
    summary = dict(
        samples=len(rows),
        duration=span,
        wall_time=wall,  # after the first sample (compilation: `first_sample_time`)
        first_sample_time=compile_time,
        real_time_factor=span / wall,  # samples 1..n-1 cover t[0]..t[-1]
        sample_rate_sustained=(len(rows) - 1) / wall,
        channels=list(mon.channels),
        noise=noise,
        alarm_threshold=mon.alarm_threshold,
        not_estimable=unknown,
        final={k: rows[-1][k] for k in rows[-1] if k not in ("unidentified",)},
    )
    paths = [
        write_estimates(out / "estimates.csv", rows),
        out / "alarms.json",
        out / "monitor.json",
    ]
    write_json(paths[1], mon.alarms)
    write_json(paths[2], summary)
    paths.append(
        plot_monitor(out / "monitor.png", rows, mon.alarms, mon.alarm_threshold, unknown, data.name)
    )
    return summary, paths
