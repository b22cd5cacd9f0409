"""Start-up of `jaxacc simulate configs/piston_100mm.toml` from a cold and a warm cache (issue 5).

Runs the command as a subprocess with `JAXACC_CACHE_DIR` set to an empty temporary folder (cold:
nothing compiled, nothing exported), then again with the same folder (warm: the persistent
compilation cache and the exported program of `jaxacc.solve.compiled` are there), and prints the
wall time of each run, the solve time the command reports itself, and what the cache folder holds.
Targets: < 20 s cold, < 3 s warm.

    /work/venv/bin/python experiments/bench_startup.py [--warm-runs 3]
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "piston_100mm.toml"
JAXACC = Path(sys.executable).with_name("jaxacc")


def run(cache, out, **env_extra):
    env = dict(os.environ, JAXACC_CACHE_DIR=str(cache), **env_extra)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    t = time.perf_counter()
    p = subprocess.run(
        [str(JAXACC), "simulate", str(CONFIG), "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"jaxacc simulate failed ({p.returncode}): {p.stderr[-2000:]}")
    m = re.search(r"([0-9.]+) s$", p.stdout.strip())
    return wall, float(m.group(1)) if m else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm-runs", type=int, default=3)
    ap.add_argument(
        "--before",
        action="store_true",
        help="also time the pre-fix behaviour (EQX_ON_ERROR=raise) on the warm cache",
    )
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(
        f"machine: {os.cpu_count()} cores, load {load:.1f}; command: {JAXACC} simulate "
        f"{CONFIG.relative_to(ROOT)}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        cache, out = Path(tmp) / "cache", Path(tmp) / "out"
        cold, cold_solve = run(cache, out)
        files = sorted(p.name for p in cache.rglob("*") if p.is_file())
        big = [f for f in files if "simulate" in f]
        print(
            f"cold: {cold:.2f} s wall ({cold_solve:.2f} s in the solve call); cache holds "
            f"{len(files)} files, simulate entries: {big}"
        )
        warm = [run(cache, out) for _ in range(args.warm_runs)]
        for i, (w, ws) in enumerate(warm):
            print(f"warm {i + 1}: {w:.2f} s wall ({ws:.2f} s in the solve call)")
        best = min(w for w, _ in warm)
        print(
            f"result: cold {cold:.2f} s (target < 20 s), warm best {best:.2f} s, median "
            f"{sorted(w for w, _ in warm)[len(warm) // 2]:.2f} s (target < 3 s)"
        )
        if args.before:
            # The behaviour before issue 5: with EQX_ON_ERROR=raise diffrax's save-time checks
            # are host callbacks, so nothing is cached or exported and every run recompiles.
            old = [run(cache, out, EQX_ON_ERROR="raise") for _ in range(args.warm_runs)]
            for i, (w, ws) in enumerate(old):
                print(
                    f"before (EQX_ON_ERROR=raise), warm cache {i + 1}: {w:.2f} s wall "
                    f"({ws:.2f} s in the solve call)"
                )


if __name__ == "__main__":
    main()
