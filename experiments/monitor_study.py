"""Condition-monitoring study: the monitor on full-length virtual-rig streams.

Scenarios (`jaxacc.monitor.scenarios.monitor_scenario`, configs/piston_100mm.toml, 0.05 Hz flow
duty cycle,
p_hyd at 10 kPa and x at 20 um noise, 50 Hz):

- leak: about 8 % of the gas lost over 10 minutes (the [leakage] extension makes the truth);
- friction: Coulomb and static friction grow by 50 % over 10 minutes;
- healthy: one hour of the nominal accumulator;
- leak_p_hyd: the first `--pressure-only` seconds of the leak stream with p_hyd alone.

The monitor gets the nominal config only (no [leakage]). Prints, per scenario: the RMSE of the
precharge equivalent after the first minute (absolute and relative to the nominal precharge),
the fraction of samples whose truth lies inside +-3 reported std (precharge equivalent,
friction, time constant), the alarms against the true crossing of 95 % of the precharge, what
is not estimable, and the speed: start-up (process CPU and wall) and the sustained rate, with
the real-time factor including start-up. Run it on one core for the speed figures:

    taskset -c 0 python experiments/monitor_study.py [--short] [--plot docs/img]

`--short` divides every duration by 10 (a quick check while developing). With `--plot` it
writes docs/img/monitor_study.png (estimates, +-3 std bands and truth) and docs/img/monitor.png
(what `jaxacc monitor` draws for the leak stream).
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import jaxacc
from jaxacc.monitor import scenarios
from jaxacc.monitor.files import plot_monitor
from jaxacc.monitor.filter import Monitor

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

ROOT = Path(__file__).resolve().parents[1]
NOISE = {
    "p_hyd": scenarios.MONITOR_SENSORS.pressure_noise,
    "x": scenarios.MONITOR_SENSORS.position_noise,
}


def monitor(cfg, cols, channels):
    """Run a fresh Monitor over the stream; returns (monitor, estimates, timing)."""
    c0, w0 = time.process_time(), time.perf_counter()
    mon = Monitor(cfg, channels, {c: NOISE[c] for c in channels})
    rows = []
    n = len(cols["t"])
    for k in range(n):
        rows.append(mon.update(cols["t"][k], cols["q"][k], {c: cols[c][k] for c in channels})[0])
        if k == 1:
            c1, w1 = time.process_time(), time.perf_counter()
    c2, w2 = time.process_time(), time.perf_counter()
    span = float(cols["t"][-1] - cols["t"][0])
    timing = dict(
        startup_cpu=c1 - c0,
        startup_wall=w1 - w0,
        rate_cpu=(n - 2) / (c2 - c1),
        rate_wall=(n - 2) / (w2 - w1),
        realtime_cpu=span / (c2 - c0),
        realtime_wall=span / (w2 - w0),
    )
    est = {k: np.array([r[k] for r in rows]) for k in rows[0] if k != "unidentified"}
    return mon, rows, est, timing


def scores(cfg, mon, est, truth, after=60.0):
    nominal = float(cfg.params.gas.precharge_pressure)
    sel = est["t"] >= min(after, 0.5 * est["t"][-1])
    out = {}
    for key in ("precharge_equivalent", "coulomb", "static", "thermal_time_constant"):
        err = est[key][sel] - truth[key][: len(est["t"])][sel]
        out[key] = dict(
            rmse=float(np.sqrt(np.mean(err**2))),
            covered=float(np.mean(np.abs(err) <= 3 * est[key + "_std"][sel])),
        )
    out["precharge_equivalent"]["rmse_relative"] = out["precharge_equivalent"]["rmse"] / nominal
    p_true = truth["precharge_equivalent"][: len(est["t"])]
    below = np.nonzero(p_true < mon.alarm_threshold)[0]
    out["true_crossing"] = float(est["t"][below[0]]) if below.size else None
    out["alarms"] = [(a["t"], a["kind"]) for a in mon.alarms]
    out["gas_lost"] = float(1.0 - truth["gas_mass"][len(est["t"]) - 1] / truth["gas_mass"][0])
    out["not_estimable"] = mon.not_estimable()
    return out


def report(name, s, timing):
    pe = s["precharge_equivalent"]
    print(f"== {name}")
    print(
        f"  precharge equivalent: RMSE {pe['rmse'] / 1e3:.2f} kPa "
        f"({100 * pe['rmse_relative']:.3f} % of nominal), inside +-3 std "
        f"{100 * pe['covered']:.1f} % of samples (after the first minute)"
    )
    for k in ("coulomb", "static", "thermal_time_constant"):
        print(f"  {k}: RMSE {s[k]['rmse']:.3g}, inside +-3 std {100 * s[k]['covered']:.1f} %")
    cross = s["true_crossing"]
    print(f"  gas lost (truth): {100 * s['gas_lost']:.2f} %")
    print(f"  true crossing of the alarm threshold: {cross}; alarms: {s['alarms']}")
    if cross is not None and s["alarms"]:
        print(f"  alarm delay after the true crossing: {s['alarms'][0][0] - cross:.2f} s")
    print(f"  not estimable: {list(s['not_estimable']) or 'none'}")
    print(
        f"  speed: start-up {timing['startup_cpu']:.1f} s CPU ({timing['startup_wall']:.1f} s "
        f"wall); sustained {timing['rate_cpu']:.0f} samples/s per CPU second "
        f"({timing['rate_wall']:.0f} wall); real-time factor including start-up "
        f"{timing['realtime_cpu']:.1f}x CPU, {timing['realtime_wall']:.1f}x wall"
    )


def plot(path, results):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 10))

    def band(ax, est, truth, key, scale, label, color):
        t, v, s = est["t"], est[key] * scale, est[key + "_std"] * scale
        ax.fill_between(t, v - 3 * s, v + 3 * s, color=color, alpha=0.3, lw=0)
        ax.plot(t, v, color=color, lw=1.0, label=f"{label} estimate (+-3 std)")
        ax.plot(truth["t"], truth[key] * scale, "k--", lw=0.8, label=f"{label} truth")

    mon, est, truth, s = results["leak"]
    ax = axes[0]
    band(ax, est, truth, "precharge_equivalent", 1e-6, "precharge eq.", "C0")
    ax.axhline(mon.alarm_threshold * 1e-6, color="grey", ls=":", label="alarm threshold (95 %)")
    for a in mon.alarms:
        ax.axvline(a["t"], color="r", lw=1.0, label=f"alarm {a['kind']} t = {a['t']:.1f} s")
    ax.set_ylim(0.9 * truth["precharge_equivalent"].min() * 1e-6, 5.1)
    ax.set_title("gas leak (~8 % in 10 min)")
    ax.set_ylabel("MPa")
    mon, est, truth, s = results["friction"]
    ax = axes[1]
    band(ax, est, truth, "coulomb", 1.0, "F_C", "C1")
    band(ax, est, truth, "static", 1.0, "F_S", "C2")
    ax.set_ylim(50, 400)
    ax.set_title("seal friction drift (+50 % in 10 min)")
    ax.set_ylabel("N")
    mon, est, truth, s = results["healthy"]
    ax = axes[2]
    band(ax, est, truth, "precharge_equivalent", 1e-6, "precharge eq.", "C0")
    ax.axhline(mon.alarm_threshold * 1e-6, color="grey", ls=":", label="alarm threshold (95 %)")
    ax.set_ylim(4.7, 5.1)
    ax.set_title(f"healthy, {est['t'][-1] / 60:.0f} min: {len(mon.alarms)} alarms")
    ax.set_ylabel("MPa")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", action="store_true", help="durations / 10")
    ap.add_argument("--plot", help="folder for monitor_study.png and monitor.png")
    ap.add_argument("--pressure-only", type=float, default=120.0, help="[s] of leak, p_hyd only")
    ap.add_argument("--scenarios", default="leak,friction,healthy,leak_p_hyd")
    ap.add_argument("--json", help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    f = 0.1 if args.short else 1.0
    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    runs = {
        "leak": dict(kind="leak", duration=600.0 * f, leak_time=600.0 * f),
        "friction": dict(kind="friction", duration=600.0 * f),
        "healthy": dict(kind="healthy", duration=3600.0 * f),
    }
    results, figures = {}, {}
    streams = {}
    for name in args.scenarios.split(","):
        base = "leak" if name == "leak_p_hyd" else name
        if base not in streams:
            w = time.perf_counter()
            kw = dict(runs[base])
            streams[base] = scenarios.monitor_scenario(cfg, kw.pop("kind"), seed=7, **kw)
            print(f"(rig truth of {base}: {time.perf_counter() - w:.0f} s)")
        cols, truth = streams[base]
        channels = ("p_hyd", "x")
        if name == "leak_p_hyd":
            n = int(round(args.pressure_only * f * scenarios.MONITOR_SENSORS.rate)) + 1
            cols = {k: v[:n] for k, v in cols.items()}
            channels = ("p_hyd",)
        mon, rows, est, timing = monitor(cfg, cols, channels)
        s = scores(cfg, mon, est, truth)
        report(name, s, timing)
        results[name] = (mon, est, truth, s)
        figures[name] = dict(scores=s, timing=timing)
        if name == "leak" and args.plot:
            plot_monitor(
                Path(args.plot) / "monitor.png",
                rows,
                mon.alarms,
                mon.alarm_threshold,
                mon.not_estimable(),
                "rig: gas leak, 8 % in 10 min",
            )
    if args.plot and all(k in results for k in ("leak", "friction", "healthy")):
        plot(Path(args.plot) / "monitor_study.png", results)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
