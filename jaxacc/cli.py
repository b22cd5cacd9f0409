"""The `jaxacc` command (SPEC section 4). Parses, calls the API, prints where files went.

User mistakes (`JaxaccError`) are printed as one line on stderr with exit code 2; a simulation
that fails prints its cause and exits 1.
"""

import argparse
import sys
import time
from pathlib import Path

from .errors import JaxaccError


def _simulate(args):
    from . import report
    from .compiled import simulate_cached
    from .config import load

    cfg = load(args.config)
    out = Path(args.out or Path("runs") / Path(args.config).stem)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    sol = simulate_cached(cfg.model, cfg.params, cfg.settings)
    sol.ts.block_until_ready()
    wall = time.perf_counter() - start
    summary = report.summary(cfg.model, cfg.params, sol, wall_time=wall)
    report.write_trajectory(out / "trajectory.csv", report.columns(cfg.model, sol))
    report.write_json(out / "summary.json", summary)
    plots = report.plot_simulation(out, cfg.model, cfg.params, sol, title=Path(args.config).stem)
    print(f"wrote {out / 'trajectory.csv'}")
    print(f"wrote {out / 'summary.json'}")
    for p in plots:
        print(f"wrote {p}")
    if summary["status"] != "ok":
        print(
            f"jaxacc: simulation failed: {summary['status']} at t = "
            f"{summary['computed_until']:g} s (trajectory.csv ends there)",
            file=sys.stderr,
        )
        return 1
    print(
        f"ok: {summary['steps']} steps ({summary['rejected_steps']} rejected), "
        f"p_gas {summary['p_gas_min'] / 1e6:.3f}..{summary['p_gas_max'] / 1e6:.3f} MPa, "
        f"{wall:.2f} s"
    )
    return 0


def _fit(args):
    from fitting.report import run_fit

    rep, paths = run_fit(
        args.config,
        args.data,
        args.free,
        out=args.out,
        resume=args.resume,
        iterations=args.iterations,
        adam_steps=args.adam,
        starts=args.starts,
    )
    for p in paths:
        print(f"wrote {p}")
    for k, v in rep["parameters"].items():
        print(f"{k} = {v['value']:.6g} +- {v['std']:.3g} (initial {v['initial']:.6g})")
    print(f"loss {rep['loss']:.6g} after {rep['iterations']} iterations")
    return 0


def _sweep(args):
    from . import sweep
    from .config import load

    cfg = load(args.config)
    values = sweep.parse_sets(args.set, cfg)
    out = Path(args.out or Path("runs") / f"sweep_{Path(args.config).stem}")
    res = sweep.run(cfg, values, out)
    for p in res["written"]:
        print(f"wrote {p}")
    print(f"{res['n_ok']} cases ok, {res['n_failed']} failed (see status/cause in sweep.csv)")
    return 0 if res["n_ok"] else 1


def _montecarlo(args):
    from . import montecarlo
    from .config import load

    cfg = load(args.config)
    out = Path(args.out or Path("runs") / f"montecarlo_{Path(args.config).stem}")
    res = montecarlo.run(
        cfg, args.samples, seed=args.seed, out=out, chunk=args.chunk, resume=args.resume
    )
    for p in res["written"]:
        print(f"wrote {p}")
    print(f"{res['n_ok']} samples ok, {res['n_failed']} failed (see status/cause in samples.csv)")
    return 0 if res["n_ok"] else 1


def parser():
    ap = argparse.ArgumentParser(prog="jaxacc", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate one config")
    s.add_argument("config")
    s.add_argument("--out", help="output folder (default runs/<config name>)")
    s.set_defaults(func=_simulate)
    f = sub.add_parser("fit", help="fit free parameters to measurement CSVs")
    f.add_argument("config")
    f.add_argument("--data", action="append", required=True, help="measurement CSV (repeat)")
    f.add_argument("--free", action="append", required=True, help="dotted keys, comma-separated")
    f.add_argument("--out", help="output folder (default runs/fit_<config name>)")
    f.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.json")
    f.add_argument("--iterations", type=int, default=30, help="Levenberg-Marquardt iterations")
    f.add_argument("--adam", type=int, default=0, help="Adam steps before Levenberg-Marquardt")
    f.add_argument(
        "--starts", type=int, default=16, help="multi-start design points (0: local fit only)"
    )
    f.set_defaults(func=_fit)
    w = sub.add_parser("sweep", help="design metrics over a cartesian product of values")
    w.add_argument("config")
    w.add_argument(
        "--set",
        action="append",
        required=True,
        metavar="KEY=V1,V2,...",
        help="dotted key and its values (repeat for a cartesian product)",
    )
    w.add_argument("--out", help="output folder (default runs/sweep_<config name>)")
    w.set_defaults(func=_sweep)
    m = sub.add_parser("montecarlo", help="sample [uncertainty]: metrics, bands, sensitivities")
    m.add_argument("config")
    m.add_argument("--samples", type=int, required=True)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--chunk", type=int, default=256, help="samples per compiled call")
    m.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint/")
    m.add_argument("--out", help="output folder (default runs/montecarlo_<config name>)")
    m.set_defaults(func=_montecarlo)
    return ap


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except JaxaccError as e:
        print(f"jaxacc: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output folder that cannot be written, a file in the way, ...
        where = f": {e.filename}" if e.filename else ""
        print(f"jaxacc: error: {e.strerror or e}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxacc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
