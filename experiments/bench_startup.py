"""Start-up of the `jaxacc` command from a cold and a warm cache (issues 5 and 22).

Runs each command as a subprocess with `JAXACC_CACHE_DIR` set to an empty temporary folder
(cold: nothing compiled, nothing exported), then again with the same folder (warm: the persistent
compilation cache and the exported programs of `jaxacc.solve.compiled` are there). For every run
it records the wall time, the CPU time of the child process (`resource.getrusage` of the
children: on a shared, loaded machine the wall time is mostly waiting for a core, the CPU time
is what the command itself costs), the solve time `jaxacc simulate` reports itself, and whether
XLA printed its "Very slow compile?" banner. Commands:

- `simulate`: `jaxacc simulate configs/piston_100mm.toml` (the issue's target: it compiles in
  <= 10 s on a quiet 2-core machine);
- `montecarlo` (with `--montecarlo`): `jaxacc montecarlo configs/piston_100mm.toml --samples N
  --chunk N` (<= 20 s).

With warm runs it prints and records each command's compile share, the cold run's wall time
minus the fastest warm run's (`compile_share`), beside the cold command's whole wall time.

`--baseline PATH`: the same commands of another checkout (e.g. `git worktree add /tmp/base
REV`), each with its own cache folder, interleaved with this one's (cold of both, then each warm
round of both), so that load from other jobs hits both alike; the records are per checkout
("this", "baseline").

Writes `experiments/results/bench_startup.json`.

    PYTHONPATH=. python experiments/bench_startup.py [--warm-runs 2] [--montecarlo 4] \
        [--baseline PATH]
"""

import argparse
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import START_ENV, begin, write_results

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "piston_100mm.toml"
# the `jaxacc` command of the checkout `tree` (the console script's `command()` is its
# `__main__`), run in that folder: `-m` puts the working folder first on the path, ahead of
# PYTHONPATH, so run from another checkout's folder it would import that checkout's code
JAXACC = [sys.executable, "-m", "jaxacc.apps.cli"]
BANNER = "Very slow compile"


def children_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(cache, argv, tree=ROOT):
    """One `jaxacc` command of the checkout `tree` with `cache` as its cache folder: dict of
    wall, cpu, solve (the time `simulate` prints, NaN for other commands) and banner (XLA's
    slow-compile warning seen)."""
    env = dict(START_ENV, JAXACC_CACHE_DIR=str(cache), PYTHONPATH=str(tree))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    t, c = time.perf_counter(), children_cpu()
    p = subprocess.run([*JAXACC, *argv], env=env, capture_output=True, text=True, cwd=tree)
    wall, cpu = time.perf_counter() - t, children_cpu() - c
    if p.returncode != 0:
        raise RuntimeError(f"jaxacc {argv[0]} failed ({p.returncode}): {p.stderr[-2000:]}")
    m = re.search(r"([0-9.]+) s$", p.stdout.strip())
    solve = float(m.group(1)) if m and argv[0] == "simulate" else float("nan")
    return dict(wall=wall, cpu=cpu, solve=solve, banner=BANNER in p.stderr + p.stdout)


def _line(name, kind, r):
    return (
        f"{name} {kind}: {r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU (solve call "
        f"{r['solve']:.2f} s); slow-compile banner: {r['banner']}"
    )


def measure(name, argv_of, warm_runs, trees):
    """Cold then `warm_runs` warm runs of one command for each checkout of `trees` ({label:
    path}), interleaved (cold of each, then each warm round of each), printed; returns
    {label: record}."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        caches = {label: Path(tmp) / label / "cache" for label in trees}
        for label, tree in trees.items():
            cold = run(caches[label], argv_of(Path(tmp) / label / "cold"), tree)
            files = sorted(p.name for p in caches[label].rglob("*") if p.is_file())
            exported = [f for f in files if f.endswith(".pkl")]
            print(f"{_line(name, f'cold ({label})', cold)}; exported {exported}", flush=True)
            out[label] = dict(command=argv_of(Path("OUT")), cold=cold, warm=[], exported=exported)
        for i in range(warm_runs):
            for label, tree in trees.items():
                w = run(caches[label], argv_of(Path(tmp) / label / f"warm{i}"), tree)
                print(_line(name, f"warm {i + 1} ({label})", w), flush=True)
                out[label]["warm"].append(w)
    for label, rec in out.items():
        if rec["warm"]:
            rec["compile"] = compile_share(rec)
            print(
                f"{name} ({label}): compile {rec['compile']:.1f} s (cold - warm), target <= "
                f"{TARGET[name]:g} s; the cold command {rec['cold']['wall']:.1f} s",
                flush=True,
            )
    return out


# the issue's compile-time targets [s]: "the first `jaxacc simulate` of a config in a fresh
# process compiles in <= 10 s on a quiet 2-core machine, a `fit` or `montecarlo` in <= 20 s"
TARGET = {"simulate": 10.0, "montecarlo": 20.0}


def compile_share(record):
    """What a cold run spends beyond a warm one (its wall time minus the fastest warm run's):
    the tracing and compiling the command does from an empty cache, the figure the targets are
    read on (the imports, the solve and the outputs are in both runs; `bench_fit.py`'s cold
    and warm fits are read the same way)."""
    return record["cold"]["wall"] - min(w["wall"] for w in record["warm"])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warm-runs", type=int, default=2)
    ap.add_argument("--montecarlo", type=int, default=0, help="samples (0: not measured)")
    ap.add_argument("--skip-simulate", action="store_true")
    ap.add_argument(
        "--baseline",
        default=None,
        help="another checkout (e.g. a worktree of the previous revision) run interleaved",
    )
    ap.add_argument(
        "--name", default="bench_startup", help="results: experiments/results/NAME.json"
    )
    args = ap.parse_args()
    machine = begin()
    trees = {"this": ROOT} if args.baseline is None else {"this": ROOT, "baseline": args.baseline}
    config = str(CONFIG.relative_to(ROOT))
    figures = {}
    if not args.skip_simulate:
        figures["simulate"] = measure(
            "simulate", lambda out: ["simulate", config, "--out", str(out)], args.warm_runs, trees
        )
    if args.montecarlo:
        n = str(args.montecarlo)
        figures["montecarlo"] = measure(
            "montecarlo",
            lambda out: ["montecarlo", config, "--samples", n, "--chunk", n, "--out", str(out)],
            args.warm_runs,
            trees,
        )
    write_results(args.name, args, machine, figures)


if __name__ == "__main__":
    main()
