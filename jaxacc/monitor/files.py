"""The files of `jaxacc monitor`: a measurement stream through a `Monitor`, estimates.csv,
alarms.json, monitor.json and monitor.png (docs/monitor.md); several streams through `Fleet`s,
the same files under DIR/<stream>/ and DIR/fleet.json."""

import numpy as np

from ..errors import ConfigError, DataError
from ..io.measurements import estimate_noise
from ..io.outputs import Outputs
from ..solve.compiled import compiling
from .filter import Monitor, Tuning
from .fleet import Fleet

COLUMNS = (
    ("gas_mass", "gas_mass"),
    ("precharge_equivalent", "precharge_equivalent"),
    ("friction_coulomb", "coulomb"),
    ("friction_static", "static"),
    ("thermal_time_constant", "thermal_time_constant"),
    ("gas_mass_rate", "gas_mass_rate"),
    ("T_gas", "T_gas"),
)  # estimates.csv: (column, estimate); a gas spring has no friction columns (`Monitor.reported`)


NIS_LIMIT = 3.0  # mean normalised innovation squared above which the filter is inconsistent


def consistency(nis):
    """`(nis_mean, warnings)` of a stream's normalised innovations squared after the first
    sample (`nis`, about 1 each for a filter whose model and noise explain the stream). A mean
    above `NIS_LIMIT` says the innovations are several times their predicted variance: the model
    misses the stream (a real machine, docs/validation.md) and the stds of the estimates are
    optimistic by about sqrt(mean); their excursions are then not evidence of a change."""
    nis = np.asarray(nis, float)[1:]
    nis = nis[np.isfinite(nis)]
    if not len(nis):
        return None, []
    mean = float(np.mean(nis))
    if not mean > NIS_LIMIT:
        return mean, []
    return mean, [
        f"mean normalised innovation squared {mean:.3g} (about 1 for a consistent filter, limit "
        f"{NIS_LIMIT:g}): the model does not explain the stream; the stds are optimistic by "
        f"~x{np.sqrt(mean):.2g} and drifts of the estimates within that are not evidence"
    ]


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


def write_estimates(path, rows, units=None):
    """`estimates.csv`: t, then each estimate and its std (docs/monitor.md), then `nis`; SI
    unless `units` (`jaxacc.io.units.Units`) converts some (the header then names the unit)."""
    return _write_estimate_columns(path, _columns(rows), units)


def _columns(rows):
    """`{key: array}` of a list of `Monitor.update` estimates."""
    return {k: np.array([r[k] for r in rows]) for k in rows[0] if k != "unidentified"}


def _fleet_columns(t, rows, reported):
    """`{key: array}` of one stream's `Fleet.update` rows (values, stds, nis) at times t, for
    the estimates `reported` (`Monitor.reported`)."""
    n = len(reported)
    cols = {"t": np.asarray(t), "nis": rows[:, 2 * n]}
    for i, k in enumerate(reported):
        cols[k], cols[k + "_std"] = rows[:, i], rows[:, n + i]
    return cols


def _write_estimate_columns(path, cols, units=None):
    from ..io.units import SI, si_unit

    have = [(c, k) for c, k in COLUMNS if k in cols]  # a gas spring: no friction columns
    names = ["t"] + [f"{c}{s}" for c, _ in have for s in ("", "_std")] + ["nis"]
    keys = ["t"] + [f"{k}{s}" for _, k in have for s in ("", "_std")] + ["nis"]
    table = (units or SI).columns(dict(zip(names, (cols[k] for k in keys), strict=True)), si_unit)
    data = np.stack(list(table.values()), axis=1)
    np.savetxt(path, data, delimiter=",", header=",".join(table), comments="", fmt="%.10g")
    return path


def plot_monitor(path, rows, alarms, threshold, not_estimable, title=""):
    """`monitor.png`: precharge equivalent, friction, time constant with +-3 std bands and the
    alarms marked; estimates the data do not inform are labelled so. The bands of the positive
    quantities are computed in log space (`plots.positive_band`: never below zero), the gas
    mass rate's (either sign) linearly. `rows`: the list of estimates, or `{key: array}`."""
    from ..io.plots import figure, positive_band, save, scaled
    from ..io.units import QUANTITIES, label

    cols = rows if isinstance(rows, dict) else _columns(rows)
    t = cols["t"]
    panels = [  # (axis label, series, positive)
        (label("precharge_equivalent"), ["precharge_equivalent"], True),
        ("friction force [N]", ["coulomb", "static"], True),
        (label("thermal_time_constant"), ["thermal_time_constant"], True),
        (label("gas_mass_rate"), ["gas_mass_rate"], False),
    ]
    panels = [p for p in panels if all(k in cols for k in p[1])]  # a gas spring: no friction
    fig, axes = figure(len(panels), 1, figsize=(9, 2.5 * len(panels)), sharex=True)
    for ax, (ylabel, series, positive) in zip(axes, panels, strict=True):
        for key in series:
            v, s = cols[key], cols[key + "_std"]
            lo, hi = positive_band(v, s) if positive else (v - 3 * s, v + 3 * s)
            name = QUANTITIES[key][0]
            if key in not_estimable:
                name += " (NOT ESTIMABLE)"
            (line,) = ax.plot(t, scaled(key, v)[0], lw=1.0, label=name)
            ax.fill_between(t, scaled(key, lo)[0], scaled(key, hi)[0], color=line.get_color(),
                            alpha=0.25, lw=0)  # fmt: skip
        ax.set_ylabel(ylabel)
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].axhline(
        scaled("precharge_equivalent", threshold)[0], color="k", ls="--", lw=0.8,
        label="alarm threshold",
    )  # fmt: skip
    for a in alarms:
        for ax in axes:
            ax.axvline(a["t"], color="r", lw=1.0)
        axes[0].annotate(
            a["kind"], (a["t"], scaled("precharge_equivalent", threshold)[0]), color="r", fontsize=8
        )
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(label("t"))
    fig.suptitle(f"{title} (bands: +-3 std, in log space where positive; red: alarms)")
    save(fig, path, dpi=110)
    return path


def run_files(config, data, out=None, alarm=0.95, announce=None, units=None):
    """The whole `jaxacc monitor` command: load, monitor the stream, write estimates.csv,
    alarms.json, monitor.json and monitor.png. Returns `(summary, written paths)`.
    `announce(message)`, if given, is called once the inputs are checked, before the compile
    of the filter's update. `units`: of estimates.csv (`write_estimates`)."""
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
        if announce is not None:
            announce(compiling("the filter's update"))
        return _monitor_into(cfg, meas, Path(data), out, alarm, units)


def _monitor_into(cfg, meas, data, out, alarm, units=None):
    """`run_files` once the inputs are checked and `out` is locked; the files are staged
    (`io.outputs.Outputs`)."""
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
    nis_mean, warnings = consistency([r["nis"] for r in rows])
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
        nis_mean=nis_mean,
        warnings=warnings,
        final={k: rows[-1][k] for k in rows[-1] if k not in ("unidentified",)},
    )
    with Outputs(out) as stage:  # all files or none (an interrupted run leaves none)
        with stage.writing("estimates.csv") as p:
            write_estimates(p, rows, units)
        with stage.writing("alarms.json") as p:
            write_json(p, mon.alarms)
        with stage.writing("monitor.json") as p:
            write_json(p, summary)
        with stage.writing("monitor.png") as p:
            plot_monitor(p, rows, mon.alarms, mon.alarm_threshold, unknown, data.name)
    names = ["estimates.csv", "alarms.json", "monitor.json", "monitor.png"]
    return summary, stage.final(names)


GAP_FACTOR = 3.0  # a sample interval this many times the median one is a gap in the stream
STUCK_SAMPLES = 50  # this many equal consecutive values of a channel: a stuck sensor (1 s at 50 Hz)


def data_flags(m):
    """Suspect data in a stream (`Measurement`), by row (the header is row 1): gaps in time
    (an interval over `GAP_FACTOR` x the median; `row` the first sample after it), channels
    stuck at one value for at least `STUCK_SAMPLES` samples (`row` the first of them). The
    monitor still takes these samples (a gap is one long prediction, a stuck value a
    measurement), so its estimates there are suspect, not refused: `{"gaps": [...],
    "stuck": {...}}` for the stream's monitor.json."""
    dt = np.diff(m.t)
    gaps = [
        dict(row=int(k) + 3, t=float(m.t[k + 1]), interval=float(dt[k]))
        for k in np.nonzero(dt > GAP_FACTOR * np.median(dt))[0]
    ]
    stuck = {}
    for c, v in m.channels.items():
        same = np.concatenate([[False], v[1:] == v[:-1], [False]])
        edges = np.flatnonzero(np.diff(same.astype(int)))
        runs = [(a, b - a + 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]
        long = [(a, n) for a, n in runs if n >= STUCK_SAMPLES]
        if long:
            a, n = max(long, key=lambda r: r[1])
            stuck[c] = dict(row=int(a) + 2, samples=int(n), value=float(v[a]))
    return dict(gaps=gaps, stuck=stuck)


def _padded(values, k):
    """The 1-d arrays `values` as rows of an (n, k) array, NaN after each one's end."""
    a = np.full((len(values), k), np.nan)
    for i, v in enumerate(values):
        a[i, : len(v)] = v
    return a


def run_fleet(cfg, measurements, alarm=0.95, tuning=None):
    """Feed the streams `measurements` (`{name: Measurement}`) through `Fleet`s, one per group
    of streams with the same channels, input quantity and ambient column, sample k of every
    stream in one compiled call; each stream's noise estimated from its data as in
    `run_stream`. Returns `{name: (columns, fleet, index, noise)}`: the stream's estimates
    (`{key: array}`, up to its last good sample) and its fleet and index in it."""
    tuning = Tuning() if tuning is None else tuning
    groups = {}
    for name, m in measurements.items():
        key = (tuple(m.channels), m.quantity, m.ambient is not None)
        groups.setdefault(key, []).append(name)
    out = {}
    for (channels, quantity, ambient), names in groups.items():
        ms = [measurements[n] for n in names]
        noise = [{c: estimate_noise(v) for c, v in m.channels.items()} for m in ms]
        fleet = Fleet(
            cfg,
            channels,
            [[nz[c] for c in channels] for nz in noise],
            quantity,
            tuning,
            alarm,
            ambient,
        )
        order = [channels.index(c) for c in fleet.channels]
        lengths = np.array([len(m.t) for m in ms])
        k_max = int(lengths.max())

        t, u = _padded([m.t for m in ms], k_max), _padded([m.input for m in ms], k_max)
        z = np.stack([_padded([m.channels[c] for m in ms], k_max) for c in channels], axis=2)
        z = z[..., order]
        ta = _padded([m.ambient for m in ms], k_max) if ambient else None
        rows = np.full((k_max, len(ms), fleet.n_reported), np.nan)
        for k in range(k_max):
            rows[k], _ = fleet.update(
                t[:, k], u[:, k], z[:, k], None if ta is None else ta[:, k], k < lengths
            )
        for i, (n, m) in enumerate(zip(names, ms, strict=True)):
            good = np.isfinite(rows[: lengths[i], i, 0])
            cols = _fleet_columns(m.t[good], rows[: lengths[i], i][good], fleet.design.reported)
            out[n] = (cols, fleet, i, noise[i])
    return out


def _json(path, obj):
    from ..io.report import write_json

    write_json(path, obj)
    return path


def stream_names(paths):
    """Folder names of the streams: each file's stem, made unique with `_2`, `_3`, ..."""
    from pathlib import Path

    names = []
    for p in paths:
        stem, k = Path(p).stem, 1
        while (name := stem if k == 1 else f"{stem}_{k}") in names:
            k += 1
        names.append(name)
    return names


def run_fleet_files(config, data, out=None, alarm=0.95, plot=True, announce=None, units=None):
    """`jaxacc monitor CONFIG --data A.csv --data B.csv ...`: every readable stream through
    `run_fleet`, then DIR/<stream>/ estimates.csv, alarms.json, monitor.json (with
    `data_flags` and, for a stream that stopped, `stopped`), monitor.png (unless `plot` is
    False), and DIR/fleet.json. A stream that cannot be read (DataError) gets only a
    monitor.json with its `error`; the others go on. The `--out` folder is locked and the
    files are staged (`io.outputs.Outputs`): all of them or none. Returns `(fleet summary,
    written paths)`. `announce(message)`, `units`: as `run_files`'."""
    from pathlib import Path

    from ..io.config import load
    from ..studies.checkpoint import OutLock

    if not (0.0 < alarm < 10.0):
        raise ConfigError(f"--precharge-alarm: {alarm:g} is not a fraction of the precharge")
    cfg = load(config)
    names = stream_names(data)
    out = Path(out or Path("runs") / f"monitor_fleet_{Path(config).stem}")
    with OutLock(out), Outputs(out) as stage:
        summary, paths = _fleet_into(cfg, names, data, stage.dir, alarm, plot, announce, units)
    return summary, stage.final(paths)


def _fleet_into(cfg, names, data, out, alarm, plot, announce=None, units=None):
    """`run_fleet_files` with `out` locked: its files written into `out` (the staging folder)."""
    import time
    from pathlib import Path

    from ..io.measurements import read_measurement

    measurements, errors = {}, {}
    for name, path in zip(names, data, strict=True):
        try:
            measurements[name] = read_measurement(path)
        except DataError as e:
            errors[name] = str(e)
    if announce is not None and measurements:
        announce(compiling(f"the fleet filter's update ({len(measurements)} streams)"))
    start = time.perf_counter()
    results = run_fleet(cfg, measurements, alarm) if measurements else {}
    wall = time.perf_counter() - start
    paths, streams = [], {}
    for name in names:
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        if name in errors:
            paths.append(_json(folder / "monitor.json", dict(error=errors[name])))
            streams[name] = dict(status="refused", error=errors[name])
            continue
        m = measurements[name]
        cols, fleet, i, noise = results[name]
        unknown = fleet.not_estimable(i)
        nis_mean, warnings = consistency(cols["nis"])
        stopped = None
        if np.isfinite(fleet.failed[i]):
            stopped = dict(t=float(fleet.failed[i]), error=fleet.errors[i])
        summary = dict(
            samples=len(cols["t"]),
            duration=float(cols["t"][-1] - cols["t"][0]) if len(cols["t"]) else 0.0,
            channels=list(fleet.channels),
            noise=noise,
            alarm_threshold=fleet.alarm_threshold,
            not_estimable=unknown,
            nis_mean=nis_mean,
            warnings=warnings,
            final={k: float(v[-1]) for k, v in cols.items()} if len(cols["t"]) else {},
            data_flags=data_flags(m),
            stopped=stopped,
        )
        written = [
            _write_estimate_columns(folder / "estimates.csv", cols, units),
            _json(folder / "alarms.json", fleet.alarms[i]),
            _json(folder / "monitor.json", summary),
        ]
        if plot and len(cols["t"]):
            title = Path(m.path).name
            written.append(
                plot_monitor(
                    folder / "monitor.png",
                    cols,
                    fleet.alarms[i],
                    fleet.alarm_threshold,
                    unknown,
                    title,
                )
            )
        paths += written
        flags = summary["data_flags"]
        streams[name] = dict(
            status="stopped" if stopped else "ok",
            samples=summary["samples"],
            alarms=len(fleet.alarms[i]),
            suspect_data=bool(flags["gaps"] or flags["stuck"]),
            consistent=not summary["warnings"],
            **({"error": stopped["error"]} if stopped else {}),
        )
    total = sum(s.get("samples", 0) for s in streams.values())
    fleet_summary = dict(
        streams=streams,
        samples=total,
        wall_time=wall,
        sample_rate_sustained=total / wall if wall > 0 else None,
    )
    paths.append(_json(out / "fleet.json", fleet_summary))
    return fleet_summary, paths
