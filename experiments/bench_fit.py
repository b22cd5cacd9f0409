"""Benchmark of the identification (`fitting/`): what the global strategy recovers and costs on
the full-length virtual-rig cases of `fitting.cases`, against the plain Levenberg-Marquardt fit.

Cases (`fitting.cases.CASES`; sensors: 10 kPa on both pressures, 20 um on x, 100 Hz; seed 0):

- `80mm_4`: 80 mm, a 0.032 Hz flow sine over 50 s and a 6 -> 13 MPa valve opening over 40 ms
  (40 s); free F_C, F_S, F_v, tau started at -50 %, +60 %, -50 %, +100 % of the truth.
- `125mm_6`: 125 mm, a 0.032 Hz sine (50 s), a 0.25 Hz sine (12 s) and a 5 -> 16 MPa valve
  opening (40 s); free also v_S and the precharge, started off by up to a factor 2.

For each case it prints the machine, the wall and CPU seconds (the machine may be shared: CPU
time over wall time shows the contention) of the data start, the batched design evaluation, the
polishing and the whole strategy, compilation included; the iterations; each parameter's truth,
start, fitted value, error and Gauss-Newton std; and the distinct minima found. `--local` also
runs the plain Levenberg-Marquardt loop from the user's start (what `jaxacc fit` did before),
`--modes` the timing of one loss, gradient (reverse / forward mode) and Jacobian.

    python experiments/bench_fit.py [--case 80mm_4] [--starts 32] [--polish 2] [--local]
        [--solver Rodas4 --rtol 1e-5]

Results: experiments/results/bench_fit.json (per case: the seconds, the fitted values, their
errors and stds, the minima).
"""

import argparse
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxacc  # noqa: E402
from fitting import cases, loss, multistart, optimize, uncertainty  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class Clock:
    """Wall and CPU seconds since construction."""

    def __init__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def seconds(self):
        """`{"wall": s, "cpu": s}` so far."""
        return dict(wall=time.perf_counter() - self.wall, cpu=time.process_time() - self.cpu)

    def __str__(self):
        s = self.seconds()
        return f"{s['wall']:.1f} s wall, {s['cpu']:.1f} s CPU"


def timed(f, repeat=3):
    """(first call incl. compile [s], median of `repeat` further calls [s])."""
    t0 = time.perf_counter()
    jax.block_until_ready(f())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times))


def modes(pr):
    """Cost of one loss, loss+gradient in reverse and forward mode, and the Jacobian:
    `{name: {"first_s", "then_ms", "ratio"}}`."""
    u = pr.u0()
    rows = {
        "forward loss": lambda: pr.loss(u)[0],
        "loss+grad reverse (RecursiveCheckpointAdjoint)": lambda: pr.loss_and_grad(u, "reverse"),
        "loss+grad forward (ForwardMode, jacfwd)": lambda: pr.loss_and_grad(u, "forward"),
        "residual Jacobian (ForwardMode, jacfwd)": lambda: pr.jacobian(u),
    }
    base, out = None, {}
    for name, f in rows.items():
        first, run = timed(f)
        base = base or run
        print(f"  {name:48s} first {first:6.1f} s, then {run * 1e3:8.1f} ms ({run / base:.2f}x)")
        out[name] = dict(first_s=first, then_ms=run * 1e3, ratio=run / base)
    return out


def table(case, res, std):
    """Print truth, start, fitted value, error and std per free parameter; returns them."""
    out = {}
    print(
        f"  {'parameter':28s} {'truth':>10s} {'start':>10s} {'fitted':>11s} {'error':>8s} "
        f"{'std':>7s}"
    )
    for k, s in zip(case.free, std, strict=True):
        t, v = case.truth[k], res["values"][k]
        print(
            f"  {k:28s} {t:10.4g} {case.start[k]:10.4g} {v:11.5g} {100 * (v / t - 1):+7.2f}% "
            f"{100 * s / t:6.2f}%  ({abs(v - t) / s:.1f} std)"
        )
        out[k] = dict(truth=t, start=case.start[k], fitted=v, error=v / t - 1, std=s / t)
    return out


def run_case(name, args):
    """Run one case; returns its figures."""
    case = cases.CASES[name]
    cfg = jaxacc.load_config(ROOT / "configs" / case.config)
    clock = Clock()
    cols = cases.case_columns(cfg, case, args.seed)
    out = dict(rig_data_seconds=clock.seconds())
    print(f"\n== {name}: {case.config}, runs {case.runs}; rig data made in {clock}")
    fit_cfg = cases.start_config(cfg, case)
    if args.solver:  # the fit's solver and rtol (the rig data stay the config's)
        import dataclasses

        s = fit_cfg.settings
        rtol = args.rtol or s.rtol
        settings = dataclasses.replace(
            s, solver=args.solver, rtol=rtol, atol=rtol * s.atol / s.rtol
        )
        fit_cfg = dataclasses.replace(fit_cfg, settings=settings)
        print(f"  fit solved with {args.solver}, rtol {rtol:g}")
    pr = loss.Problem(cases.experiments(fit_cfg, cols), case.free)
    print(f"  {pr.n_residuals} residuals, {pr.n_params} unknowns (nuisance x0 included)")
    out.update(residuals=pr.n_residuals, unknowns=pr.n_params)
    n = len(case.free)
    if args.modes:
        out["modes"] = modes(pr)
    clock = Clock()
    res = multistart.fit_global(
        pr,
        starts=args.starts,
        polish=args.polish,
        iterations=args.iterations,
        progress=False,
        log=lambda m: print("  " + m),
    )
    total = str(clock)
    seconds = clock.seconds()
    dof = pr.n_residuals - pr.n_params
    _, std, _, _ = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
    st = res["strategy"]
    secs = ", ".join(f"{k} {v:.1f} s" for k, v in st["seconds"].items())
    print(
        f"global strategy ({st['candidates']} candidates, {st['polished']} polished): {total} "
        f"(compile included; wall per stage: {secs}); iterations per polish {st['iterations']}; "
        f"loss {res['loss']:.6g}, reduced chi-square {res['loss'] / dof:.4f}"
    )
    out["global"] = dict(
        seconds=seconds,
        stage_wall_seconds=st["seconds"],
        candidates=st["candidates"],
        polished=st["polished"],
        iterations=st["iterations"],
        loss=res["loss"],
        reduced_chi_square=res["loss"] / dof,
        parameters=table(case, res, std[:n]),
        minima=res["minima"],
    )
    print("  minima (loss: values):")
    for m in res["minima"]:
        print(f"    {m['loss']:.6g}: " + ", ".join(f"{k}={v:.5g}" for k, v in m["values"].items()))

    if args.local:
        clock = Clock()
        res = optimize.fit(pr, iterations=args.iterations, progress=False)
        _, std, _, _ = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
        print(
            f"plain Levenberg-Marquardt from the start: {clock} (compiled by the global run), "
            f"{res['iterations']} iterations, loss {res['loss']:.6g}"
        )
        out["local"] = dict(
            seconds=clock.seconds(),
            iterations=res["iterations"],
            loss=res["loss"],
            parameters=table(case, res, std[:n]),
        )
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", action="append", choices=list(cases.CASES))
    ap.add_argument("--starts", type=int, default=32)
    ap.add_argument("--polish", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--local", action="store_true")
    ap.add_argument("--solver", help="the fit's solver (default: the config's), e.g. Rodas4")
    ap.add_argument("--rtol", type=float, help="the fit's rtol with --solver")
    ap.add_argument("--modes", action="store_true")
    ap.add_argument("--name", help="results file name (default bench_fit[_SOLVER])")
    args = ap.parse_args()
    figures = {name: run_case(name, args) for name in args.case or list(cases.CASES)}
    name = args.name or (f"bench_fit_{args.solver}" if args.solver else "bench_fit")
    write_results(name, args, MACHINE, figures)


if __name__ == "__main__":
    main()
