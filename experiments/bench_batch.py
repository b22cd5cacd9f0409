"""Batched cost per sample of jaxacc against the plain-numpy baselines, and Monte Carlo memory.

1. (default) `configs/piston_100mm.toml`, 62.5 s saved at 50 Hz, the draws of its
   `[uncertainty]` table, row 0 set to the nominal values: marginal cost per sample of
   `jaxacc.studies.batch.Batch` for each block size in `--blocks`, with one thread and with one per
   core (wall of one chunk of `threads` blocks / its rows: chunks are independent sequential
   calls, so each further chunk costs the same; min of `--reps` interleaved repetitions), the
   sample
   error of the nominal member against the rtol 1e-10 Radau solve of the numpy model, and, in
   the same process and interleaved, one simulation of the plain-numpy baselines
   (`baseline_numpy.py`: CVODE BDF order <= 2 and scipy Radau, one core each) at each
   `--base-rtol`. Prints the machine, the CPU/wall ratio of the batched call (cores it used)
   and the ratio at equal sample error: the best baseline's time per simulation, log-log
   interpolated to the nominal member's sample error, over jaxacc's time per sample.
2. `--montecarlo N [--duration D]`: peak resident memory (`resource.getrusage` maxrss) of an
   N-sample `montecarlo.run` (default chunk 256), with its wall time and rate.

    PYTHONPATH=. python experiments/bench_batch.py [--blocks 16 64 256] [--rtol 1e-5]
    PYTHONPATH=. python experiments/bench_batch.py --montecarlo 100000 --duration 62.5

(The JAX-RHS Radau of `radau_baseline.py`, the first comparison, is not used here: it
pays ~100 us of JAX dispatch per RHS call, which no user writing a numpy RHS would.)
"""

import argparse
import dataclasses
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import jaxacc
from jaxacc.studies import montecarlo, sampling
from jaxacc.studies.batch import Batch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline_numpy as bn
from work_precision import interp_time, machine, reference

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "piston_100mm.toml"


def settings(cfg, duration, rate=50.0, rtol=None):
    s = cfg.settings
    rtol = s.rtol if rtol is None else rtol
    return jaxacc.Settings(
        duration=duration,
        sample_rate=rate,
        solver=s.solver,
        rtol=rtol,
        atol=rtol * s.atol / s.rtol,
        max_steps=s.max_steps,
    )


def bench_batch(blocks, rtol, base_rtols, reps):
    cfg = jaxacc.load_config(CONFIG)
    cfg = dataclasses.replace(cfg, settings=settings(cfg, 62.5, rtol=rtol))
    s = cfg.settings
    print(f"machine: {machine()}")
    print(f"config: {CONFIG.name}, {s.duration} s, {s.sample_rate} Hz, rtol {s.rtol}, {s.solver}")
    model = bn.Model(cfg)
    ts = bn.settings_of(cfg, 50.0)
    ref = reference(cfg, model, ts)
    n_threads = os.cpu_count() or 1
    keys, rows = sampling.sample(cfg.params, cfg.uncertainty, max(blocks) * n_threads, seed=0)
    rows[0] = [float(np.asarray(jaxacc.parameters.get(cfg.params, k))) for k in keys]
    engines = {}
    for b in blocks:
        for th in sorted({1, n_threads}):
            eng = Batch(
                cfg.model,
                cfg.params,
                s,
                keys,
                block=b,
                chunk=b * th,
                trajectories=bn.STATES,
                threads=th,
            )
            t = time.perf_counter()
            res = eng.run(rows[: b * th])
            tc = time.perf_counter() - t
            traj = {n: res["traj"][n][0] for n in bn.STATES}
            err = bn.sample_errors(traj, ref)["err"]
            ok = int(np.sum(res["status"] == 0))
            print(
                f"block {b}, {th} thread(s), {eng.vectorize}: compile + first chunk {tc:.1f} s; "
                f"nominal member error {err:.2e}; {ok}/{b * th} ok; "
                f"steps {int(res['steps'].min())}..{int(res['steps'].max())}",
                flush=True,
            )
            engines[b, th] = eng
            err_nominal = err
    base = {"CVODE BDF order<=2": "CVODE2", "scipy Radau": "Radau"}
    if not bn.cvode_available():
        base.pop("CVODE BDF order<=2")
    runs = {(label, r): [] for label in base for r in base_rtols}
    berr = {}
    one = {k: [] for k in engines}
    cpu = {k: [] for k in engines}
    for _ in range(reps):  # interleaved
        for (b, th), eng in engines.items():
            t, c = time.perf_counter(), time.process_time()
            eng.run(rows[: b * th])
            one[b, th].append(time.perf_counter() - t)
            cpu[b, th].append(time.process_time() - c)
        for label, r in runs:
            ys, info = bn.run(model, ts, base[label], r, r * 1e-3)
            runs[label, r].append(info["wall"])
            berr[label, r] = bn.sample_errors(ys, ref)["err"]
    for (label, r), t in runs.items():
        print(
            f"{label} rtol {r:g}: {min(t) * 1e3:.1f} ms/simulation (min of {reps}, median "
            f"{np.median(t) * 1e3:.1f}), sample error {berr[label, r]:.2e}; one core"
        )
    # the best baseline at the nominal member's sample error, log-log interpolated per solver
    at = {}
    for label in base:
        curve = [(min(runs[label, r]), berr[label, r]) for r in base_rtols]
        t = interp_time(curve, err_nominal)
        if t is not None:
            at[label] = t
    for b, th in engines:
        marg = min(one[b, th]) / (b * th)
        i = int(np.argmin(one[b, th]))
        line = (
            f"block {b}, {th} thread(s): {marg * 1e3:.2f} ms/sample (one chunk of {b * th} min "
            f"{min(one[b, th]):.2f} s, median {np.median(one[b, th]):.2f} s; CPU/wall "
            f"{cpu[b, th][i] / one[b, th][i]:.2f})"
        )
        if at:
            best = min(at, key=at.get)
            line += (
                f"; at equal sample error {err_nominal:.2e}: {best} {at[best] * 1e3:.1f} ms, "
                f"{at[best] / marg:.1f}x; against {th} baseline process(es) in parallel "
                f"{at[best] / th / marg:.1f}x"
            )
        else:
            line += "; no baseline curve reaches its sample error (widen --base-rtol)"
        print(line)


def bench_montecarlo(n, duration, chunk=256, out=None):
    cfg = jaxacc.load_config(CONFIG)
    cfg = dataclasses.replace(cfg, settings=settings(cfg, duration))
    out = Path(out or tempfile.mkdtemp(prefix="mc_bench_"))
    print(f"machine: {machine()}")
    print(f"montecarlo: {n} samples, {duration} s at 50 Hz, chunk {chunk}, out {out}", flush=True)
    t = time.perf_counter()
    res = montecarlo.run(
        cfg, n, seed=0, out=out, chunk=chunk, resume=True, sensitivity=False, plots=False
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
    ap.add_argument("--blocks", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--rtol", type=float, default=None, help="jaxacc rtol (default: config's)")
    ap.add_argument("--base-rtol", type=float, nargs="+", default=[1e-5, 1e-6, 1e-7])
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    if a.montecarlo:
        bench_montecarlo(a.montecarlo, a.duration, a.chunk, out=a.out)
    else:
        bench_batch(a.blocks, a.rtol, a.base_rtol, a.reps)
