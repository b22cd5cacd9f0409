"""Cost of the batched engine against scipy's Radau on the same model, and Monte Carlo memory.

What it shows (issue 3, "Figures to report"):

1. Marginal cost per sample of `jaxacc.batch.Batch` at batch 1024 on configs/piston_100mm.toml
   (62.5 s at its rtol 1e-6, atol 1e-9, saved at 50 Hz; metrics only), after compilation,
   with the draws of its `[uncertainty]` table; and the cost of one scipy Radau simulation of
   the same vector field on the same scaled states, same rtol/atol (`radau_baseline`), in the
   same process. Prints the machine (platform, CPU count, JAX devices) and the ratio.
2. `--montecarlo N [--duration D]`: peak resident memory (`resource.getrusage` maxrss) of an
   N-sample `montecarlo.run` (default chunk 256), with its wall time and rate.

    /work/venv/bin/python experiments/bench_batch.py                  # part 1
    /work/venv/bin/python experiments/bench_batch.py --montecarlo 100000 --duration 62.5
"""

import argparse
import dataclasses
import os
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

import jaxacc
from jaxacc import montecarlo, sampling
from jaxacc.batch import Batch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from radau_baseline import radau_simulate  # noqa: E402

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "piston_100mm.toml"


def machine():
    return (
        f"{platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} CPUs, JAX {jax.__version__} devices {jax.devices()}"
    )


def settings(cfg, duration, rate=50.0):
    s = cfg.settings
    return jaxacc.Settings(
        duration=duration,
        sample_rate=rate,
        solver=s.solver,
        rtol=s.rtol,
        atol=s.atol,
        max_steps=s.max_steps,
    )


def bench_batch(n=1024, block=16, radau_runs=3):
    cfg = jaxacc.load_config(CONFIG)
    cfg = dataclasses.replace(cfg, settings=settings(cfg, 62.5))
    s = cfg.settings
    print(f"machine: {machine()}")
    print(
        f"config: {CONFIG.name}, {s.duration} s, {s.sample_rate} Hz saved, rtol {s.rtol}, "
        f"atol {s.atol}, solver {s.solver}"
    )
    keys, rows = sampling.sample(cfg.params, cfg.uncertainty, n, seed=0)
    eng = Batch(cfg.model, cfg.params, cfg.settings, keys, block=block, chunk=n)
    t = time.perf_counter()
    eng.run(rows[:block])
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    res = eng.run(rows)
    wall = time.perf_counter() - t
    ok = int(np.sum(res["status"] == 0))
    per = wall / n
    print(
        f"batch: {n} samples (block {block}) in {wall:.2f} s after a {compile_s:.1f} s "
        f"compile+first block: {per * 1e3:.2f} ms/sample, {ok}/{n} ok, "
        f"steps {int(res['steps'].min())}..{int(res['steps'].max())}"
    )
    walls = []
    for _ in range(radau_runs):
        _, states, nfev, nsteps, w = radau_simulate(cfg, s.rtol, s.atol)
        walls.append(w)
    radau = float(np.median(walls))
    print(
        f"scipy Radau (same RHS, jitted RHS + jacfwd Jacobian): {nsteps} steps, {nfev} RHS "
        f"evaluations, median {radau:.3f} s/simulation over {radau_runs} runs"
    )
    print(f"ratio Radau / batched per sample: {radau / per:.1f}x")


def bench_montecarlo(n, duration, chunk=256, block=16, out=None):
    cfg = jaxacc.load_config(CONFIG)
    cfg = dataclasses.replace(cfg, settings=settings(cfg, duration))
    out = Path(out or tempfile.mkdtemp(prefix="mc_bench_"))
    print(f"machine: {machine()}")
    print(
        f"montecarlo: {n} samples, {duration} s at 50 Hz, chunk {chunk}, block {block}, out {out}",
        flush=True,
    )
    t = time.perf_counter()
    res = montecarlo.run(
        cfg,
        n,
        seed=0,
        out=out,
        chunk=chunk,
        block=block,
        resume=True,
        sensitivity=False,
        plots=False,
    )
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB -> MiB on Linux
    print(
        f"done: {res['n_ok']} ok, {res['n_failed']} failed in {wall:.0f} s "
        f"({n / wall:.1f} samples/s); peak RSS {rss:.0f} MiB"
    )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--montecarlo", type=int, help="samples of a Monte Carlo memory run")
    ap.add_argument("--duration", type=float, default=62.5)
    ap.add_argument("--chunk", type=int, default=256)
    ap.add_argument("--out")
    a = ap.parse_args()
    if a.montecarlo:
        bench_montecarlo(a.montecarlo, a.duration, a.chunk, out=a.out)
    else:
        bench_batch()
