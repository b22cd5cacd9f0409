"""Monte Carlo throughput in this process vs on a local Dask cluster, and the per-chunk overhead.

Same config and samples for each run: configs/piston_100mm.toml shortened to `--duration`
seconds saved at `--rate` Hz, `--samples` draws of its [uncertainty], `--chunk` samples per
task, block 16, no sensitivities or plots (those run in the client in every mode).

1. in-process: compiled first (a warm-up run, not timed), then one timed run;
2. `--workers 2` as the command does it: a fresh LocalCluster of 2 single-threaded workers,
   each tracing and compiling once (the persistent cache of JAXACC_CACHE_DIR is warm from
   step 1), so the wall time includes the cluster start;
3. the same run again on that cluster (workers compiled): the steady-state rate;
4. the per-chunk overhead: one task at a time on the warm cluster, the client's round trip
   minus the time `Batch.run_chunk` takes inside the worker (scheduling, moving the rows in and
   the results, trajectories included, out).

Also prints the checkpoint bytes written per chunk against a rewrite of the sketch's counts.
The files of runs 1-3 are checked to be byte-identical. Prints samples per second of each.

    python experiments/bench_cluster.py [--samples 128 --duration 10 --rate 50]

Results: experiments/results/bench_cluster.json.
"""

import argparse
import dataclasses
import logging
import os
import pickle
import tempfile
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import jaxacc  # noqa: E402
from jaxacc.studies import cluster, montecarlo, sampling  # noqa: E402
from jaxacc.studies.sketch import BINS, TRACKED  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def timed_chunk(blob, part):
    t = time.perf_counter()
    res = cluster.run_chunk(blob, part)
    return res, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--chunk", type=int, default=16)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    import distributed

    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    s = cfg.settings
    settings = jaxacc.Settings(
        duration=args.duration,
        sample_rate=args.rate,
        solver=s.solver,
        rtol=s.rtol,
        atol=s.atol,
        max_steps=s.max_steps,
    )
    cfg = dataclasses.replace(cfg, settings=settings)
    kw = dict(seed=0, chunk=args.chunk, block=16, progress=False, sensitivity=False, plots=False)
    print(
        f"{args.samples} samples of {args.duration:g} s at {args.rate:g} Hz, chunk {args.chunk}, "
        "block 16"
    )
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def files(d):
            return {f: (d / f).read_bytes() for f in ("samples.csv", "bands.csv")}

        montecarlo.run(cfg, 16, out=tmp / "warmup", **kw)
        t = time.perf_counter()
        montecarlo.run(cfg, args.samples, out=tmp / "a", **kw)
        inproc = time.perf_counter() - t
        print(f"in-process:            {inproc:7.1f} s, {args.samples / inproc:6.2f} samples/s")
        figures["in_process"] = dict(seconds=inproc, samples_per_s=args.samples / inproc)
        chunks = sorted((tmp / "a" / "checkpoint").glob("chunk_*.npz"))
        sizes = [p.stat().st_size for p in chunks]
        sketch = len(TRACKED) * settings.n_samples * (BINS + 2) * 4  # int32 counts
        print(
            f"checkpoint: {len(chunks)} chunk files, {sum(sizes) / 1e6:.2f} MB in all, "
            f"{sorted(sizes)[len(sizes) // 2] / 1e3:.0f} kB median per chunk of {args.chunk} "
            "samples; rewriting "
            f"the sketch counts after every chunk (the old design) wrote {sketch / 1e6:.2f} MB "
            f"each time, {len(chunks) * sketch / 1e6:.1f} MB in all"
        )
        figures["checkpoint"] = dict(
            chunk_files=len(chunks),
            mb_total=sum(sizes) / 1e6,
            kb_median_per_chunk=sorted(sizes)[len(sizes) // 2] / 1e3,
            sketch_rewrite_mb_each=sketch / 1e6,
            sketch_rewrite_mb_total=len(chunks) * sketch / 1e6,
        )

        t = time.perf_counter()
        with (
            distributed.LocalCluster(
                n_workers=args.workers,
                threads_per_worker=1,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            ) as lc,
            distributed.Client(lc) as client,
        ):
            start = time.perf_counter() - t
            montecarlo.run(cfg, args.samples, out=tmp / "b", client=client, **kw)
            cold = time.perf_counter() - t
            print(
                f"--workers {args.workers} (fresh):    {cold:7.1f} s, {args.samples / cold:6.2f} "
                f"samples/s (what the command does: {start:.1f} s cluster start, then each "
                "worker traces and compiles once)"
            )
            figures["workers_fresh"] = dict(
                seconds=cold, samples_per_s=args.samples / cold, cluster_start_s=start
            )
            t = time.perf_counter()
            montecarlo.run(cfg, args.samples, out=tmp / "c", client=client, **kw)
            warm = time.perf_counter() - t
            print(
                f"--workers {args.workers} (warm):     {warm:7.1f} s, {args.samples / warm:6.2f} "
                f"samples/s, x{inproc / warm:.2f} the in-process rate"
            )
            figures["workers_warm"] = dict(
                seconds=warm, samples_per_s=args.samples / warm, speedup=inproc / warm
            )
            keys, rows = sampling.sample(cfg.params, cfg.uncertainty, args.chunk, 0)
            job = cluster.Job(cfg.model, cfg.params, cfg.settings, keys, 16, args.chunk, TRACKED)
            blob = pickle.dumps(job)
            part = rows  # one chunk (`Batch.run_chunk` pads it to whole blocks)
            over = []
            for i in range(6):
                t = time.perf_counter()
                _, inside = client.submit(timed_chunk, blob, part, pure=False).result()
                if i:  # the first builds the worker's Batch
                    over.append(time.perf_counter() - t - inside)
            n_t = settings.n_samples
            mb = args.chunk * len(TRACKED) * n_t * 8 / 1e6
            print(
                f"per-chunk overhead: {1e3 * min(over):.0f} ms min, "
                f"{1e3 * sorted(over)[len(over) // 2]:.0f} ms median over {len(over)} tasks "
                f"(chunk of {args.chunk}: {mb:.1f} MB of trajectories back)"
            )
            figures["chunk_overhead_ms"] = dict(
                min=1e3 * min(over), median=1e3 * sorted(over)[len(over) // 2], tasks=len(over)
            )
        same = files(tmp / "a") == files(tmp / "b") == files(tmp / "c")
        print(f"files byte-identical across the three runs: {same}")
        print(f"load at the end: {os.getloadavg()[0]:.1f}")
        figures.update(files_identical=same, load_at_end=os.getloadavg()[0])
    write_results("bench_cluster", args, MACHINE, figures)


if __name__ == "__main__":
    main()
