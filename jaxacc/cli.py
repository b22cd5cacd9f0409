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
    import equinox as eqx

    from . import report
    from .config import load
    from .solve import simulate

    cfg = load(args.config)
    out = Path(args.out or Path("runs") / Path(args.config).stem)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    sol = eqx.filter_jit(simulate)(cfg.model, cfg.params, cfg.settings)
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
        print(f"jaxacc: simulation failed: {summary['status']}", file=sys.stderr)
        return 1
    print(f"ok: {summary['steps']} steps ({summary['rejected_steps']} rejected), "
          f"p_gas {summary['p_gas_min'] / 1e6:.3f}..{summary['p_gas_max'] / 1e6:.3f} MPa, "
          f"{wall:.2f} s")
    return 0


def parser():
    ap = argparse.ArgumentParser(prog="jaxacc", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate one config")
    s.add_argument("config")
    s.add_argument("--out", help="output folder (default runs/<config name>)")
    s.set_defaults(func=_simulate)
    return ap


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except JaxaccError as e:
        print(f"jaxacc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxacc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
