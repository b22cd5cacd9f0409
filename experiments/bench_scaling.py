"""Scaling of the batched engine (issue 5): cost against the number of samples and against the
simulated duration, on configs/piston_100mm.toml (rtol 1e-6, 50 Hz saved, metrics only).

For each batch size (at a fixed horizon) and each horizon (at a fixed batch size) the engine is
compiled and run once, then timed on a second run; printed: wall time, time per sample and
per simulated second, and the ratio to the smallest case. Linear scaling means a constant time
per sample and per simulated second. Memory: `jaxacc.studies.batch.Batch` holds one chunk of
trajectories at a time, so its peak does not grow with the number of samples (see
`bench_batch.py --montecarlo`).

    python experiments/bench_scaling.py [--sizes 64 128 256] [--durations 7.8125 15.625 31.25]
"""

import argparse
import dataclasses
import os
import platform
import time
from pathlib import Path

import jax

import jaxacc
from jaxacc.studies import sampling
from jaxacc.studies.batch import Batch

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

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
    print(
        f"machine: {platform.platform()}, {os.cpu_count()} CPUs, JAX {jax.__version__} "
        f"{jax.devices()}"
    )
    d0 = args.durations[-1]
    base = None
    print(f"samples (horizon {d0} s): n, wall [s], ms/sample, ratio to the first")
    for n in args.sizes:
        per = timed_run(cfg, n, d0) / n
        base = base or per
        print(f"  {n:6d} {per * n:8.2f} {per * 1e3:8.2f} {per / base:6.2f}")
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


if __name__ == "__main__":
    main()
