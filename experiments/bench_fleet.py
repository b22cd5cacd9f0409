"""Throughput of the fleet monitor (`jaxacc.monitor.fleet.Fleet`): samples per CPU second.

N streams of configs/piston_100mm.toml at 50 Hz, made from the three 4 s virtual-rig streams of
tests/data/monitor_fleet/ (stream i is stored stream i mod 3 with its own extra white noise on
p_hyd and x, seeded by i, so that no two streams are equal), fed to one `Fleet` sample by sample.
The first sample (initialisation) and the first update (the compile) are timed apart; the rest
gives samples per CPU second (process time, all threads) and per wall second, and the
distribution of the time per `Fleet.update` (one sample of every stream). With `--single`, one
`Monitor` on one stream for comparison.

    python experiments/bench_fleet.py [--streams 200] [--samples 150] [--single]

Writes experiments/results/bench_fleet.json.
"""

import argparse
import time

from common import ROOT, begin, write_results


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--streams", type=int, default=200)
    ap.add_argument("--samples", type=int, default=150, help="samples per stream (<= 201)")
    ap.add_argument("--single", action="store_true", help="also time one Monitor")
    args = ap.parse_args()
    machine = begin()

    import numpy as np

    import jaxacc
    from jaxacc.io.measurements import estimate_noise, read_measurement
    from jaxacc.monitor.filter import Monitor
    from jaxacc.monitor.fleet import Fleet

    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    folder = ROOT / "tests" / "data" / "monitor_fleet"
    stored = [read_measurement(folder / f"{n}.csv") for n in ("healthy_1", "leak_2", "healthy_3")]
    n, k = args.streams, min(args.samples, len(stored[0].t))
    channels = ("p_hyd", "x")
    t = np.stack([stored[i % 3].t[:k] for i in range(n)])
    u = np.stack([stored[i % 3].input[:k] for i in range(n)])
    z = np.empty((n, k, 2))
    for i in range(n):
        rng = np.random.default_rng(i)
        for j, c in enumerate(channels):
            v = stored[i % 3].channels[c][:k]
            z[i, :, j] = v + estimate_noise(v) * rng.standard_normal(k)
    noise = np.array([[estimate_noise(z[i, :, j]) for j in range(2)] for i in range(n)])
    fleet = Fleet(cfg, channels, noise)
    c0, w0 = time.process_time(), time.perf_counter()
    fleet.update(t[:, 0], u[:, 0], z[:, 0])
    init_s = time.perf_counter() - w0
    w0 = time.perf_counter()
    fleet.update(t[:, 1], u[:, 1], z[:, 1])
    compile_s = time.perf_counter() - w0
    calls = []
    c0, w0 = time.process_time(), time.perf_counter()
    for j in range(2, k):
        a = time.perf_counter()
        fleet.update(t[:, j], u[:, j], z[:, j])
        calls.append(time.perf_counter() - a)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    samples = n * (k - 2)
    calls = 1e3 * np.array(calls)
    figures = dict(
        streams=n,
        samples_per_stream=k,
        initialisation_s=init_s,
        first_update_s=compile_s,
        samples_per_cpu_second=samples / cpu,
        samples_per_wall_second=samples / wall,
        streams_at_50hz_per_core=samples / cpu / 50.0,
        update_ms=dict(
            median=float(np.median(calls)),
            p99=float(np.percentile(calls, 99)),
            max=float(calls.max()),
        ),
        failed=int(np.isfinite(fleet.failed).sum()),
    )
    print(
        f"{n} streams x {k - 2} samples: {samples / cpu:.0f} samples per CPU s "
        f"({samples / wall:.0f} per wall s) = {samples / cpu / 50:.0f} streams at 50 Hz per "
        f"core; Fleet.update median {figures['update_ms']['median']:.1f} ms, p99 "
        f"{figures['update_ms']['p99']:.1f} ms, max {figures['update_ms']['max']:.1f} ms; "
        f"initialisation {init_s:.1f} s, first update (compile) {compile_s:.1f} s",
        flush=True,
    )
    if args.single:
        m = stored[0]
        mon = Monitor(cfg, channels, {c: estimate_noise(m.channels[c]) for c in channels})
        for j in range(2):
            mon.update(m.t[j], m.input[j], {c: m.channels[c][j] for c in channels})
        c0 = time.process_time()
        for j in range(2, k):
            mon.update(m.t[j], m.input[j], {c: m.channels[c][j] for c in channels})
        figures["single_monitor_samples_per_cpu_second"] = (k - 2) / (time.process_time() - c0)
        print(f"one Monitor: {figures['single_monitor_samples_per_cpu_second']:.0f} samples/CPU s")
    write_results("bench_fleet", args, machine, figures)


if __name__ == "__main__":
    main()
