"""Scaling of the batched engine : cost against the number of samples and against the
simulated duration, on configs/piston_100mm.toml (rtol 1e-6, 50 Hz saved, metrics only).

For each batch size (at a fixed horizon) and each horizon (at a fixed batch size) the engine is
compiled and run once, then timed on a second run; printed: wall time, time per sample and
per simulated second, and the ratio to the smallest case. Linear scaling means a constant time
per sample and per simulated second. Memory: `jaxacc.studies.batch.Batch` holds one chunk of
trajectories at a time, so its peak does not grow with the number of samples (see
`bench_batch.py --montecarlo`).

    python experiments/bench_scaling.py [--sizes 64 128 256] [--durations 7.8125 15.625 31.25]

Results: experiments/results/bench_scaling.json.
"""

import argparse
import dataclasses
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import jaxacc  # noqa: E402
from jaxacc.studies import sampling  # noqa: E402
from jaxacc.studies.batch import Batch  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "piston_100mm.toml"


def timed_run(cfg, n, duration):
    cfg = dataclasses.replace(
        cfg, settings=dataclasses.replace(cfg.settings, duration=duration, sample_rate=50.0)
    )
    keys, rows = sampling.sample(cfg.params, cfg.uncertainty, n, seed=0)
    eng = Batch(cfg.model, cfg.params, cfg.settings, keys, block=16, chunk=n)
    eng.run(rows)  # compile + first run
    t = time.perf_counter()
    res = eng.run(rows)
    wall = time.perf_counter() - t
    assert (res["status"] == 0).all()
    return wall


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--durations", type=float, nargs="+", default=[7.8125, 15.625, 31.25])
    args = ap.parse_args()
    cfg = jaxacc.load_config(CONFIG)
    figures = dict(samples=[], horizon=[])
    d0 = args.durations[-1]
    base = None
    print(f"samples (horizon {d0} s): n, wall [s], ms/sample, ratio to the first")
    for n in args.sizes:
        per = timed_run(cfg, n, d0) / n
        base = base or per
        print(f"  {n:6d} {per * n:8.2f} {per * 1e3:8.2f} {per / base:6.2f}")
        figures["samples"].append(
            dict(n=n, duration_s=d0, wall_s=per * n, ms_per_sample=per * 1e3, ratio=per / base)
        )
    n0 = args.sizes[0]
    base = None
    print(
        f"horizon (batch {n0}): duration [s], wall [s], ms per sample and simulated second, "
        "ratio to the first"
    )
    for d in args.durations:
        per = timed_run(cfg, n0, d) / (n0 * d)
        base = base or per
        print(f"  {d:8.3f} {per * n0 * d:8.2f} {per * 1e3:8.3f} {per / base:6.2f}")
        figures["horizon"].append(
            dict(
                n=n0,
                duration_s=d,
                wall_s=per * n0 * d,
                ms_per_sample_second=per * 1e3,
                ratio=per / base,
            )
        )
    write_results("bench_scaling", args, MACHINE, figures)


if __name__ == "__main__":
    main()
