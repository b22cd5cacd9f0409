"""Where the time of one simulation goes outside the steps: the saved samples, the projected
dense output and the energy bookkeeping, for a solver and an rtol.

`configs/piston_100mm.toml` (62.5 s), each variant compiled once and then timed interleaved
with the others (`--reps`, minimum and median), so that load from other processes hits all
alike:

- the default: 50 Hz samples, projected dense output, energy bookkeeping (13 states);
- energy bookkeeping off (5 states; `Accumulator.energy = False`);
- the solver's own dense output (`dense_output = "hermite"`: no projection, no slope samples);
- 0.2 Hz samples (13 instead of 3126: what the steps cost alone);
- all three.

    PYTHONPATH=. python experiments/profile_output.py [--solver Rodas4] [--rtol 1e-5] [--reps 9]

Writes experiments/results/profile_output_<solver>.json.
"""

import argparse
import dataclasses
import time

import numpy as np
from common import ROOT, begin, write_results

VARIANTS = {
    "default (50 Hz, projected, energy)": dict(),
    "energy off": dict(energy=False),
    "own dense output": dict(dense="hermite"),
    "0.2 Hz saved": dict(rate=0.2),
    "energy off, own dense output, 0.2 Hz": dict(energy=False, dense="hermite", rate=0.2),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default="Rodas4")
    ap.add_argument("--rtol", type=float, default=1e-5)
    ap.add_argument("--reps", type=int, default=9)
    args = ap.parse_args()
    machine = begin()
    import jax

    import jaxacc
    from jaxacc.solve import PRIMAL

    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    s = cfg.settings

    def variant(energy=True, dense="projected", rate=50.0):
        st = jaxacc.Settings(
            duration=s.duration,
            sample_rate=rate,
            solver=args.solver,
            rtol=args.rtol,
            atol=args.rtol * s.atol / s.rtol,
            max_steps=s.max_steps,
            dense_output=dense,
        )
        model = cfg.model if energy else dataclasses.replace(cfg.model, energy=False)
        exe = jax.jit(lambda p: jaxacc.simulate(model, p, st, PRIMAL)).lower(cfg.params).compile()
        return lambda: exe(cfg.params)

    runs = {}
    for name, options in VARIANTS.items():
        call = variant(**options)
        sol = call()
        runs[name] = dict(
            call=call, times=[], steps=int(sol.steps), rejected=int(sol.rejected_steps)
        )
    for _ in range(args.reps):
        for r in runs.values():
            t = time.perf_counter()
            r["call"]().ts.block_until_ready()
            r["times"].append(time.perf_counter() - t)
    figures = {}
    for name, r in runs.items():
        lo, med = min(r["times"]) * 1e3, float(np.median(r["times"])) * 1e3
        print(
            f"{name:40s} min {lo:7.2f} ms  median {med:7.2f} ms  {r['steps']}+{r['rejected']} steps"
        )
        figures[name] = dict(min_ms=lo, median_ms=med, steps=r["steps"], rejected=r["rejected"])
    write_results(f"profile_output_{args.solver}", args, machine, figures)


if __name__ == "__main__":
    main()
