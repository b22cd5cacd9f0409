"""The strongest afternoon baseline: the model of docs/model.md in CasADi, solved by SUNDIALS IDAS
and CVODES.

The right-hand side is `baseline_numpy.Model.field`, the plain-numpy model's own code, called
on CasADi `SX` symbols (its `ops` argument supplies CasADi's exp, sin, fabs and fmax), so the
physics is written once for both baselines. CasADi differentiates it (exact Jacobian by its AD)
and `casadi.integrator` solves it with SUNDIALS IDAS or CVODES (BDF, Newton with a dense direct
linear solver), output on the 50 Hz save grid. States are scaled as jaxacc scales them (stroke,
v_S, F_S/sigma0, T_amb, precharge pressure), so the scalar `abstol` means jaxacc's `atol`.

Parameters that Monte Carlo varies (`[uncertainty]` of the config: friction.coulomb,
friction.static, gas.precharge_pressure -> gas mass and pressure scale, gas.thermal_time_constant)
are symbolic inputs `p` of the integrator, so one integrator serves every member, and
`Function.map(n, "thread", threads)` runs the members on a pool of threads (CasADi's own map,
no Python between members).

    PYTHONPATH=. python experiments/casadi_baseline.py [--reps 3] [--members 32]

1. checks the baseline: IDAS and CVODES at rtol 1e-10 against jaxacc's rtol 1e-10 solve
   (relative sample error of p_hyd, target <= 1e-8);
2. one simulation of IDAS and CVODES (max BDF order 5 and 2) at several rtol: wall (min of
   `--reps`), steps, sample error;
3. `--members N`: the Monte Carlo map with one thread per core against jaxacc's
   `studies.batch.Batch`, interleaved, at the rtols given; the member errors against each
   member's IDAS (tuned) rtol 1e-10 solve.

Writes `experiments/results/casadi_baseline.json`. `experiments/work_precision.py` draws the
IDAS/CVODES curves beside jaxacc's from `solve` below.
"""

import argparse
import copy
import dataclasses
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baseline_numpy as bn
import casadi as ca
import numpy as np
from common import begin, write_results

# CasADi's elementary functions for `Model.field`
OPS = SimpleNamespace(exp=ca.exp, sin=ca.sin, fabs=ca.fabs, fmax=ca.fmax)
# Model attributes that are inputs of the integrator, and the parameter key each comes from
SYMBOLIC = ("FC", "FS", "m", "tau")
KEYS = {
    "friction.coulomb": "FC",
    "friction.static": "FS",
    "gas.precharge_pressure": "m",  # the gas mass (and the pressure scale) follow from it
    "gas.thermal_time_constant": "tau",
}
# IDAS's Newton iteration stops when its estimated error is below nonlin_conv_coeff (default
# 0.33) times the local error tolerance. On this model that is too loose: at rtol 1e-10 IDAS's
# samples were 6.9e-7 off in p_hyd near the flow reversal at 46 s in 253 000 steps; with 0.01,
# 2.2e-10 in 18 700 steps, 25x faster (measured here). "tuned" is that setting: a user who
# checks their solver against a tight reference finds it in an afternoon.
TUNED = {"nonlin_conv_coeff": 0.01}
SOLVERS = {  # label: (SUNDIALS solver, max BDF order, further options)
    "CasADi IDAS": ("idas", 5, {}),
    "CasADi IDAS tuned": ("idas", 5, TUNED),
    "CasADi IDAS order<=2": ("idas", 2, {}),
    "CasADi CVODES": ("cvodes", 5, {}),
    "CasADi CVODES tuned": ("cvodes", 5, TUNED),
    "CasADi CVODES order<=2": ("cvodes", 2, {}),
}


def integrator(model, ts, label, rtol, atol):
    """`casadi.integrator` of `model` on the save times `ts`: `F(x0=scaled y0, p=parameters)`
    -> `xf` [5, len(ts)] scaled states (the first column is x0)."""
    solver, order, extra = SOLVERS[label]
    y, t = ca.SX.sym("y", 5), ca.SX.sym("t")
    p = ca.SX.sym("p", len(SYMBOLIC) + 1)
    sym = copy.copy(model)
    for k, name in enumerate(SYMBOLIC):
        setattr(sym, name, p[k])
    scales = ca.vertcat(*model.scales[:4], p[len(SYMBOLIC)])
    phys = y * scales
    rates = ca.vertcat(*sym.field(t, *(phys[i] for i in range(5)), ops=OPS)) / scales
    opts = dict(reltol=rtol, abstol=atol, max_num_steps=10_000_000, max_order=order, **extra)
    dae = {"x": y, "t": t, "p": p, "ode": rates}
    return ca.integrator(f"F_{solver}", solver, dae, float(ts[0]), [float(v) for v in ts], opts)


def inputs(model):
    """`(x0, p)` of `integrator` for one member (a `baseline_numpy.Model`)."""
    par = [getattr(model, n) for n in SYMBOLIC] + [model.scales[4]]
    return model.y0 / model.scales, np.array(par)


def solve(model, ts, label, rtol, atol, F=None):
    """One simulation: `(states [n_t, 5] physical, info)` with wall time and SUNDIALS' counts."""
    F = integrator(model, ts, label, rtol, atol) if F is None else F
    x0, p = inputs(model)
    t = time.perf_counter()
    out = F(x0=x0, p=p)
    wall = time.perf_counter() - t
    ys = np.asarray(out["xf"]).T * model.scales
    st = F.stats()
    info = dict(
        wall=wall, steps=int(st["nsteps"]), nfev=int(st["nfevals"]), njev=int(st["nlinsetups"])
    )
    return ys, info


def members(cfg, n, seed=0):
    """`(keys, rows, models)`: `n` draws of the config's `[uncertainty]` (row 0 nominal), and
    each row's `baseline_numpy.Model`; refuses keys that `SYMBOLIC` does not cover."""
    import jaxacc
    from jaxacc.studies import sampling

    keys, rows = sampling.sample(cfg.params, cfg.uncertainty, n, seed=seed)
    rows[0] = [float(np.asarray(jaxacc.parameters.get(cfg.params, k))) for k in keys]
    missing = [k for k in keys if k not in KEYS]
    if missing:
        raise SystemExit(f"casadi_baseline: keys {missing} are not inputs of the integrator")
    models = [
        bn.Model(
            dataclasses.replace(
                cfg, params=jaxacc.parameters.set_many(cfg.params, dict(zip(keys, r, strict=True)))
            )
        )
        for r in rows
    ]
    return keys, rows, models


def run_map(F, models, threads):
    """All members through `F.map(n, "thread", threads)`: `(ys [n, n_t, 5] physical, wall,
    cpu)`."""
    n = len(models)
    fm = F.map(n, "thread", threads)
    x0 = np.stack([inputs(m)[0] for m in models], axis=1)
    p = np.stack([inputs(m)[1] for m in models], axis=1)
    t, c = time.perf_counter(), time.process_time()
    out = fm(x0=x0, p=p)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    xf = np.asarray(out["xf"]).reshape(5, n, -1)  # map concatenates the members' columns
    ys = np.stack([xf[:, i, :].T * models[i].scales for i in range(n)])
    return ys, wall, cpu


def p_err(ys, ref):
    """Relative sample error of p_hyd: max |p - ref| / max |ref|."""
    return bn.sample_errors(ys, ref)["p_hyd"]


def check(cfg, model, ts, jref):
    """IDAS and CVODES at rtol 1e-10 against jaxacc's rtol 1e-10 solve."""
    out = {}
    for label in ("CasADi IDAS", "CasADi IDAS tuned", "CasADi CVODES"):
        ys, info = solve(model, ts, label, 1e-10, 1e-13)
        e = bn.sample_errors(ys, jref)
        out[label] = dict(p_hyd=e["p_hyd"], err=e["err"], **info)
        print(
            f"check {label} rtol 1e-10 vs jaxacc rtol 1e-10: p_hyd {e['p_hyd']:.1e} (target "
            f"<= 1e-8), x {e['x']:.1e}, T {e['T_gas']:.1e}; {info['steps']} steps, "
            f"{info['wall']:.2f} s",
            flush=True,
        )
    return out


def single(model, ts, jref, labels, rtols, reps):
    """Wall time of one simulation of each solver at every rtol (interleaved, min of reps)."""
    runs = []
    for label in labels:
        for rtol in rtols:
            F = integrator(model, ts, label, rtol, rtol * 1e-3)
            ys, info = solve(model, ts, label, rtol, rtol * 1e-3, F)
            if info["wall"] > 10.0:  # BDF order 5 at loose tolerances: seconds per run
                print(f"{label} rtol {rtol:g}: {info['wall']:.1f} s, left out of the repeats")
            e = bn.sample_errors(ys, jref)
            runs.append(dict(label=label, rtol=rtol, F=F, times=[info["wall"]], **info, **e))
    for _ in range(reps - 1):
        for r in runs:
            if r["times"][0] < 10.0:
                r["times"].append(solve(model, ts, r["label"], 0, 0, r["F"])[1]["wall"])
    for r in runs:
        r.pop("F")
        r["min_s"] = min(r.pop("times"))
        print(
            f"{r['label']:24s} rtol {r['rtol']:7.0e}: {r['min_s'] * 1e3:8.1f} ms, "
            f"{r['steps']} steps, {r['nfev']} RHS, {r['njev']} Jacobians; p_hyd error "
            f"{r['p_hyd']:.2e} (max of three {r['err']:.2e})",
            flush=True,
        )
    return runs


def montecarlo(cfg, ts, n, base_rtols, jax_rtols, reps, threads, block, label, jax_solvers=None):
    """Per-sample cost of CasADi's threaded map against jaxacc's `Batch` (with each of
    `jax_solvers`, default the config's), interleaved, with the members' largest p_hyd error
    against their own IDAS rtol 1e-10 solves."""
    import jaxacc
    from jaxacc.studies.batch import Batch

    keys, rows, models = members(cfg, n)
    F_ref = integrator(models[0], ts, "CasADi IDAS tuned", 1e-10, 1e-13)
    refs = run_map(F_ref, models, threads)[0]
    fs = {r: integrator(models[0], ts, label, r, r * 1e-3) for r in base_rtols}
    engines = {}
    s = cfg.settings
    for solver, r in [(v, r) for v in (jax_solvers or [s.solver]) for r in jax_rtols]:
        st = jaxacc.Settings(
            duration=float(s.duration),
            sample_rate=float(1.0 / (ts[1] - ts[0])),
            solver=solver,
            rtol=float(r),
            atol=float(r) * 1e-3,
            max_steps=int(s.max_steps),
        )
        engines[solver, r] = Batch(
            cfg.model,
            cfg.params,
            st,
            keys,
            block=block,
            chunk=block * threads,
            trajectories=("p_hyd",),
            threads=threads,
        )
        engines[solver, r].run(rows)  # compile
    times = {("casadi", r): [] for r in fs} | {("jaxacc", k): [] for k in engines}
    errs = {}
    for _ in range(reps):
        for r, F in fs.items():
            ys, wall, cpu = run_map(F, models, threads)
            times["casadi", r].append((wall, cpu))
            errs["casadi", r] = [p_err(ys[i], refs[i]) for i in range(n)]
        for k, eng in engines.items():
            t, c = time.perf_counter(), time.process_time()
            res = eng.run(rows)
            times["jaxacc", k].append((time.perf_counter() - t, time.process_time() - c))
            p = np.asarray(res["traj"]["p_hyd"])
            errs["jaxacc", k] = [
                float(np.max(np.abs(p[i] - refs[i][:, 4])) / np.max(np.abs(refs[i][:, 4])))
                for i in range(n)
            ]
    out = []
    for (kind, key), tt in times.items():
        wall, cpu = min(w for w, _ in tt), min(c for _, c in tt)
        e = errs[kind, key]
        r = key if kind == "casadi" else key[1]
        out.append(
            dict(
                solver=f"{label} map" if kind == "casadi" else f"jaxacc Batch {key[0]}",
                rtol=r,
                members=n,
                threads=threads,
                wall_per_sample_s=wall / n,
                cpu_per_sample_s=cpu / n,
                max_member_p_hyd_error=max(e),
                median_member_p_hyd_error=float(np.median(e)),
            )
        )
        print(
            f"{out[-1]['solver']:24s} rtol {r:7.0e}: {wall / n * 1e3:7.2f} ms/sample wall, "
            f"{cpu / n * 1e3:7.2f} ms/sample CPU ({threads} threads, {n} members); member "
            f"p_hyd error max {max(e):.2e}, median {np.median(e):.2e}",
            flush=True,
        )
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(bn.CONFIG))
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--rtols", type=float, nargs="+", default=[1e-5, 1e-6, 1e-7, 1e-8])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument(
        "--solvers",
        nargs="+",
        choices=list(SOLVERS),
        default=[
            "CasADi IDAS",
            "CasADi IDAS tuned",
            "CasADi CVODES tuned",
            "CasADi CVODES order<=2",
        ],
        help="CasADi CVODES (order <= 5, default settings) takes seconds per run",
    )
    ap.add_argument("--members", type=int, default=0, help="Monte Carlo members (0: skip)")
    ap.add_argument("--mc-rtols", type=float, nargs="+", default=[1e-6, 1e-7, 1e-8])
    ap.add_argument("--jax-rtols", type=float, nargs="+", default=[1e-5, 1e-6])
    ap.add_argument(
        "--jax-solvers", nargs="+", default=None, help="jaxacc solvers (default: the config's)"
    )
    ap.add_argument("--block", type=int, default=16)
    ap.add_argument("--mc-solver", default="CasADi IDAS tuned", choices=list(SOLVERS))
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--skip-single", action="store_true")
    ap.add_argument("--skip-check", action="store_true")
    ap.add_argument("--results", default="casadi_baseline", help="results file name")
    args = ap.parse_args()
    machine = begin()
    import jaxacc

    cfg = jaxacc.load_config(args.config)
    model = bn.Model(cfg)
    ts = bn.settings_of(cfg, args.rate)
    print(f"case: {args.config}, {ts[-1]} s, {len(ts)} samples; casadi {ca.__version__}")
    need = not (args.skip_check and args.skip_single)
    jref = bn.jaxacc_reference(cfg, args.rate) if need else None
    figures = dict(casadi=ca.__version__)
    if not args.skip_check:
        figures["check"] = check(cfg, model, ts, jref)
    if not args.skip_single:
        figures["single"] = single(model, ts, jref, args.solvers, args.rtols, args.reps)
    if args.members:
        figures["montecarlo"] = montecarlo(
            cfg,
            ts,
            args.members,
            args.mc_rtols,
            args.jax_rtols,
            args.reps,
            args.threads,
            args.block,
            args.mc_solver,
            args.jax_solvers,
        )
    write_results(args.results, args, machine, figures)


if __name__ == "__main__":
    main()
