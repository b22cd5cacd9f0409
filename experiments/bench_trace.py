"""Trace and compile time of one simulation's program, in fresh processes (issue 22).

Each measurement is a new Python process without the persistent cache (`JAXACC_CACHE_DIR`
empty), which traces and lowers `simulate` on `configs/piston_100mm.toml` (`eqx.filter_jit(...)
.lower`), compiles it (`.compile`), runs it five times and prints the seconds and a checksum of
the saved states. Programs:

- `primal`: the config's Kvaerno5 with the projected dense output, `jaxacc.solve.PRIMAL` (the
  program `jaxacc simulate` compiles);
- `default`: the same with `simulate`'s default adjoint (reverse mode possible);
- `rodas4`: Rodas4 with its own dense output, `PRIMAL`.

`--baseline PATH`: the same programs of another checkout (e.g. `git worktree add /tmp/base
REV`), interleaved with this one's; the checksums say whether the two compute the same samples
to the last bit.

    PYTHONPATH=. python experiments/bench_trace.py [--repeat 2] [--baseline PATH]

Writes `experiments/results/bench_trace.json` (or `--name`).
"""

import argparse
import hashlib
import json
import subprocess
import sys
import time
from pathlib import Path

from common import START_ENV

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "piston_100mm.toml"
PROGRAMS = {
    "primal": dict(primal=True),
    "default": dict(primal=False),
    "rodas4": dict(primal=True, solver="Rodas4", dense_output="hermite"),
}


def child(program):
    """One measurement in this process (a fresh one): prints a JSON line."""
    from common import begin

    begin()
    from dataclasses import replace

    import equinox as eqx
    import jax
    import numpy as np

    import jaxacc
    from jaxacc.solve import PRIMAL, simulate

    spec = dict(PROGRAMS[program])
    primal = spec.pop("primal")
    cfg = jaxacc.load_config(CONFIG)
    args = (cfg.model, cfg.params, replace(cfg.settings, **spec))
    fn = eqx.filter_jit(lambda m, p, s: simulate(m, p, s, PRIMAL if primal else None))
    t0 = time.perf_counter()
    lowered = fn.lower(*args)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    sol = jax.block_until_ready(fn(*args))
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - t)
    states = np.stack([np.asarray(v) for v in sol.states.values()])
    out = dict(
        trace_lower_s=t1 - t0,
        compile_s=t2 - t1,
        run_min_ms=1e3 * min(runs),
        steps=int(sol.steps),
        checksum=hashlib.sha256(states.tobytes()).hexdigest()[:16],
    )
    print(json.dumps(out))


def measure(program, tree):
    env = dict(START_ENV, JAXACC_CACHE_DIR="", PYTHONPATH=f"{tree}:{Path(__file__).parent}")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    p = subprocess.run(
        [sys.executable, __file__, "--child", program],
        env=env,
        capture_output=True,
        text=True,
        cwd=Path(__file__).parent,
    )
    if p.returncode != 0:
        raise RuntimeError(f"{program} in {tree} failed: {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--program", action="append", choices=list(PROGRAMS))
    ap.add_argument("--baseline", type=Path, help="another checkout, measured interleaved")
    ap.add_argument("--name", default="bench_trace")
    ap.add_argument("--child", choices=list(PROGRAMS), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child)
    from common import begin, write_results

    line = begin()  # the children's process settings, for the machine line
    trees = {"this": ROOT}
    if args.baseline:
        trees["baseline"] = args.baseline.resolve()
    records = []
    for k in range(args.repeat):
        for program in args.program or list(PROGRAMS):
            for label, tree in trees.items():
                r = dict(measure(program, tree), program=program, checkout=label, round=k)
                records.append(r)
                print(
                    f"{program:8s} {label:8s} trace + lower {r['trace_lower_s']:5.2f} s, "
                    f"compile {r['compile_s']:5.2f} s, run {r['run_min_ms']:6.1f} ms, "
                    f"{r['steps']} steps, states {r['checksum']}",
                    flush=True,
                )
    write_results(args.name, args, line, records)


if __name__ == "__main__":
    main()
