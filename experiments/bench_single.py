"""One simulation of `configs/piston_100mm.toml`: jaxacc against scipy Radau (issues 2 and 5).

Prints, in one process on one machine: the compile time of `eqx.filter_jit(jaxacc.simulate)`,
the wall time of one solve after compilation (median and min of several), its steps and
rejected steps; the same for scipy's Radau on the same vector field, states and tolerances
(`experiments/radau_baseline.py`); and the accuracy of both against a tight solve (jaxacc at
rtol 1e-10): the largest relative error of p_hyd and the largest error of T_gas over the saved
samples. Target of issue 5: jaxacc at least 5x faster than Radau. With `--matched`, jaxacc is
also run at tighter tolerances, to compare at (about) Radau's accuracy of the saved samples.

    /work/venv/bin/python experiments/bench_single.py [--config PATH] [--reps 9]
"""

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

import jaxacc

sys.path.insert(0, str(Path(__file__).resolve().parent))
from radau_baseline import radau_simulate  # noqa: E402

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

ROOT = Path(__file__).resolve().parents[1]


def machine():
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{cpu}, {os.cpu_count()} cores, load {load:.1f}, {jax.default_backend()}, "
        f"jax {jax.__version__}, python {platform.python_version()}"
    )


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t


def errors(states, ref):
    p = np.asarray(states["p_hyd"])
    return (
        float(np.max(np.abs(p - ref["p_hyd"]) / ref["p_hyd"])),
        float(np.max(np.abs(np.asarray(states["T_gas"]) - ref["T_gas"]))),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "piston_100mm.toml"))
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument(
        "--matched",
        type=float,
        nargs="*",
        default=[1e-7, 3e-8],
        help="extra jaxacc rtols to compare at (closer) matched accuracy",
    )
    args = ap.parse_args()
    cfg = jaxacc.load_config(args.config)
    s = cfg.settings
    print(f"machine: {machine()}")
    print(
        f"config: {args.config}: {s.duration} s, {s.n_samples} samples, {s.solver}, "
        f"rtol {s.rtol}, atol {s.atol}"
    )

    sim = eqx.filter_jit(jaxacc.simulate)
    trace = jax.jit(lambda p, st: jaxacc.simulate(cfg.model, p, st), static_argnums=1)
    t = time.perf_counter()
    exe = trace.lower(cfg.params, s).compile()
    compile_s = time.perf_counter() - t
    walls = [timed(exe, cfg.params)[1] for _ in range(args.reps)]
    sol = exe(cfg.params)

    tight = jaxacc.Settings(
        duration=s.duration,
        sample_rate=s.sample_rate,
        solver=s.solver,
        rtol=1e-10,
        atol=1e-13,
        max_steps=400_000,
    )
    ref_sol = sim(cfg.model, cfg.params, tight)
    ref = {k: np.asarray(v) for k, v in ref_sol.states.items()}

    radau = [radau_simulate(cfg, s.rtol, s.atol) for _ in range(max(3, args.reps // 3))]
    _, r_states, nfev, r_steps, _ = radau[0]
    r_walls = [r[-1] for r in radau]

    ours, theirs = float(np.median(walls)), float(np.median(r_walls))
    e_ours, e_theirs = errors(sol.states, ref), errors(r_states, ref)
    print(
        f"tight reference: jaxacc rtol 1e-10: {int(ref_sol.steps)} steps, status "
        f"{int(ref_sol.status)}"
    )
    print(
        f"jaxacc: compile {compile_s:.2f} s (trace+lower+XLA, no persistent cache hit "
        f"guaranteed); solve median {ours * 1e3:.1f} ms (min {min(walls) * 1e3:.1f}, "
        f"{args.reps} runs); {int(sol.steps)} steps, {int(sol.rejected_steps)} rejected; "
        f"max rel p_hyd err {e_ours[0]:.1e}, max T err {e_ours[1]:.1e} K"
    )
    print(
        f"Radau:  solve median {theirs * 1e3:.1f} ms (min {min(r_walls) * 1e3:.1f}, "
        f"{len(r_walls)} runs); {r_steps} steps, {nfev} RHS evaluations; "
        f"max rel p_hyd err {e_theirs[0]:.1e}, max T err {e_theirs[1]:.1e} K"
    )
    print(
        f"ratio Radau / jaxacc (median): {theirs / ours:.1f}x  (min/min: "
        f"{min(r_walls) / min(walls):.1f}x); target >= 5x"
    )

    # Radau's saved samples are more accurate at the same rtol: Kvaerno5's dense output between
    # steps is a cubic Hermite, so the error at the 100 Hz samples exceeds that at the step ends.
    # Tighter jaxacc tolerances show the cost at matched sample accuracy.
    for rtol in args.matched:
        st = jaxacc.Settings(
            duration=s.duration,
            sample_rate=s.sample_rate,
            solver=s.solver,
            rtol=rtol,
            atol=rtol * s.atol / s.rtol,
            max_steps=s.max_steps,
        )
        exe_m = trace.lower(cfg.params, st).compile()
        w = [timed(exe_m, cfg.params)[1] for _ in range(args.reps)]
        sol_m = exe_m(cfg.params)
        e = errors(sol_m.states, ref)
        print(
            f"jaxacc rtol {rtol:g}: solve median {np.median(w) * 1e3:.1f} ms (min "
            f"{min(w) * 1e3:.1f}); {int(sol_m.steps)} steps, {int(sol_m.rejected_steps)} "
            f"rejected; max rel p_hyd err {e[0]:.1e}, max T err {e[1]:.1e} K; Radau (rtol "
            f"{s.rtol:g}) / this: {theirs / np.median(w):.1f}x"
        )


if __name__ == "__main__":
    main()
