"""One simulation of `configs/piston_100mm.toml`: jaxacc against the plain-numpy baselines.

Case: 62.5 s of the 0.032 Hz flow sine saved at `--rate` (50 Hz). jaxacc is the compiled
`jaxacc.simulate` of the config's model (with its energy bookkeeping) at each `--rtol`; the
baselines are the model of docs/model.md as a plain numpy RHS with an analytic Jacobian
(`baseline_numpy.py`): SUNDIALS CVODE BDF order <= 2 (scikit-sundae) and scipy Radau at each
`--base-rtol`, one core each. All runs are interleaved in this process (`--reps` rounds, min
and median reported), and every run's sample error (largest of p_hyd / max, x / range,
T / range against the rtol 1e-10 Radau solve of the numpy model) is printed beside its time, so
ratios can be read at equal accuracy (`work_precision.py` draws the whole curves).
The old comparison against a JAX-RHS Radau is `radau_baseline.py` (labelled as such there).

    PYTHONPATH=. python experiments/bench_single.py [--rtol 1e-5 1e-6] [--base-rtol 1e-6]
"""

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

import jaxacc

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline_numpy as bn
from work_precision import jaxacc_states, jaxacc_variant, machine, reference

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(bn.CONFIG))
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-6])
    ap.add_argument("--base-rtol", type=float, nargs="+", default=[1e-6])
    ap.add_argument("--solver", default="Kvaerno5")
    ap.add_argument("--root-finder", default=None, help="newton | chord (default: jaxacc's)")
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    cfg = jaxacc.load_config(args.config)
    model = bn.Model(cfg)
    ts = bn.settings_of(cfg, args.rate)
    print(f"machine: {machine()}")
    print(f"case: {args.config}, {ts[-1]} s, {len(ts)} samples, jax on {jax.devices()}")
    ref = (
        reference(cfg, model, ts)
        if args.rate == 50.0
        else bn.solve_scipy(model, ts, "Radau", 1e-10, 1e-13)[0]
    )
    runs = {}
    for rtol in args.rtol:
        call, tc = jaxacc_variant(cfg, args.solver, rtol, args.root_finder, args.rate)
        sol = call()
        err = bn.sample_errors(jaxacc_states(sol), ref)["err"]
        info = f"{int(sol.steps)} steps + {int(sol.rejected_steps)} rejected, compile {tc:.1f} s"
        runs[f"jaxacc {args.solver} rtol {rtol:g}"] = dict(
            call=lambda c=call: c().ts.block_until_ready(), err=err, info=info, t=[]
        )
    kinds = {"CVODE BDF order<=2": "CVODE2", "scipy Radau": "Radau"}
    if not bn.cvode_available():
        kinds.pop("CVODE BDF order<=2")
    for rtol in args.base_rtol:
        for label, kind in kinds.items():
            ys, info = bn.run(model, ts, kind, rtol, rtol * 1e-3)
            runs[f"{label} rtol {rtol:g}"] = dict(
                call=lambda k=kind, r=rtol: bn.run(model, ts, k, r, r * 1e-3),
                err=bn.sample_errors(ys, ref)["err"],
                info=f"nfev {info['nfev']}, njev {info['njev']}",
                t=[],
            )
    for _ in range(args.reps):
        for r in runs.values():
            t = time.perf_counter()
            r["call"]()
            r["t"].append(time.perf_counter() - t)
    best = min((k for k in runs if not k.startswith("jaxacc")), key=lambda k: min(runs[k]["t"]))
    for k, r in runs.items():
        ratio = min(runs[best]["t"]) / min(r["t"])
        print(
            f"{k:32s} min {min(r['t']) * 1e3:8.1f} ms, median {np.median(r['t']) * 1e3:8.1f} ms"
            f" ({args.reps} interleaved); sample error {r['err']:.2e}; {r['info']}; "
            f"{best} / this: {ratio:.2f}x"
        )


if __name__ == "__main__":
    main()
