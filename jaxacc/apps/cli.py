"""The `jaxacc` command (docs/simulate.md). Parses, calls the API, prints where files went.

User mistakes (`JaxaccError`) are printed as one line on stderr with exit code 2; a simulation
that fails prints its cause and exits 1, and so does a cluster run that cannot go on
(`ClusterError`: its checkpoint is kept for `--resume`), and so does a full disk (the file is
named). SIGTERM is handled as Ctrl-C (exit 130). Result files appear all at once
(`io.outputs.Outputs`); values outside the validated range of the physics are warned about
(`io.plausibility`).

The command, not the library, makes the process-wide settings (`jaxacc.setup.configure_process`:
`EQX_ON_ERROR=nan` before equinox is imported, float64, the persistent compilation cache): this
module imports nothing that imports equinox before `main` has made them.
"""

import argparse
import errno
import json
import signal
import sys
import threading
import time
from pathlib import Path

from ..errors import ClusterError, JaxaccError


def _announce(message):
    """A progress line on stderr (`jaxacc: ...`), flushed at once: every command says so before
    a compile that may take minutes, instead of leaving the terminal silent."""
    print(f"jaxacc: {message}", file=sys.stderr, flush=True)


def _units(args):
    """`(units of the CSV files, units of the printed figures)` from `--units` (SI files and
    MPa on the terminal unless asked otherwise)."""
    from ..io.units import PRINTED, Units

    chosen = Units.parse(args.units)
    return chosen, PRINTED.merged(chosen)


def _simulate(args):
    from ..io.config import load
    from ..studies.checkpoint import OutLock

    _units(args)  # a bad --units before anything runs
    cfg = load(args.config)
    out = Path(args.out or Path("runs") / Path(args.config).stem)
    with OutLock(out):
        return _simulate_into(args, cfg, out)


def _simulate_into(args, cfg, out):
    from ..io import plots, report
    from ..io.outputs import Outputs
    from ..io.plausibility import input_warnings, range_warnings
    from ..io.units import si_unit
    from ..solve.compiled import simulate_cached

    csv_units, shown = _units(args)
    # matplotlib is imported in a thread while XLA compiles the solve (the main thread waits
    # for the compile, without Python's lock), so the solve's time below is the solve's
    importing = threading.Thread(target=plots.load_library, name="jaxacc-import-plots")
    start = time.perf_counter()
    sol = simulate_cached(
        cfg.model, cfg.params, cfg.settings, announce=_announce, meanwhile=importing.start
    )
    sol.ts.block_until_ready()
    wall = time.perf_counter() - start
    if importing.ident is not None:
        importing.join()
    summary = report.summary(cfg.model, cfg.params, sol, wall_time=wall)
    summary["warnings"] = range_warnings(cfg.model, cfg.params, summary)
    summary["warnings"] += input_warnings(cfg.params, cfg.settings)
    for w in summary["warnings"]:
        print(f"jaxacc: warning: {w}", file=sys.stderr)
    with Outputs(out) as stage:
        with stage.writing("trajectory.csv") as p:
            cols = report.columns(cfg.model, sol)
            report.write_trajectory(p, csv_units.columns(cols, si_unit))
        with stage.writing("summary.json") as p:
            report.write_json(p, summary)
        with stage.writing("the plots"):
            pngs = plots.simulation(stage.dir, cfg.model, cfg.params, sol, Path(args.config).stem)
    for p in stage.final(["trajectory.csv", "summary.json", *pngs]):
        print(f"wrote {p}")
    if summary["status"] != "ok":
        print(
            f"jaxacc: simulation failed: {summary['status']} at t = "
            f"{summary['computed_until']:g} s (trajectory.csv ends there)",
            file=sys.stderr,
        )
        return 1
    lo, unit = shown.to(summary["p_gas_min"], "Pa")
    hi, _ = shown.to(summary["p_gas_max"], "Pa")
    digits = 3 if unit == "MPa" else 2
    print(
        f"ok: {summary['steps']} steps ({summary['rejected_steps']} rejected), "
        f"p_gas {lo:.{digits}f}..{hi:.{digits}f} {unit}, "
        f"{wall:.2f} s"
        + (f"; {len(summary['warnings'])} warnings (above)" if summary["warnings"] else "")
    )
    return 0


def _fit(args):
    import math

    from fitting.report import run_fit

    profile = ()
    if args.profile is not None:
        profile = "all" if args.profile == "all" else [k.strip() for k in args.profile.split(",")]
    rep, paths = run_fit(
        args.config,
        args.data,
        args.free,
        out=args.out,
        resume=args.resume,
        iterations=args.iterations,
        adam_steps=args.adam,
        profile=profile,
        starts=args.starts,
        announce=_announce,
    )
    for p in paths:
        print(f"wrote {p}")
    for k, v in rep["parameters"].items():
        std = "std undefined (at a bound)" if math.isnan(v["std"]) else f"+- {v['std']:.3g}"
        line = f"{k} = {v['value']:.6g} {std} (initial {v['initial']:.6g})"
        if "profile_interval" in v:
            lo, hi = (f"{x:.6g}" if x is not None else "unbounded" for x in v["profile_interval"])
            line += f", {rep['profile'][k]['level']:.0%} profile interval [{lo}, {hi}]"
        print(line)
    print(
        f"loss {rep['loss']:.6g} (reduced chi-square {rep['reduced_chi_square']:.3g}) after "
        f"{rep['iterations']} iterations, {len(rep['warnings'])} warnings"
    )
    return 0


def _sweep(args):
    from ..io.config import load
    from ..studies import sweep

    cfg = load(args.config)
    values = sweep.parse_sets(args.set, cfg)
    out = Path(args.out or Path("runs") / f"sweep_{Path(args.config).stem}")
    res = sweep.run(
        cfg,
        values,
        out,
        chunk=args.chunk,
        resume=args.resume,
        workers=args.workers,
        scheduler=args.scheduler,
        announce=_announce,
        units=_units(args)[0],
    )
    for p in res["written"]:
        print(f"wrote {p}")
    _member_warnings(res["warnings"], "case")
    print(f"{res['n_ok']} cases ok, {res['n_failed']} failed (see status/cause in sweep.csv)")
    return 0 if res["n_ok"] else 1


SHOWN_MEMBER_WARNINGS = 5  # members whose warnings go to stderr; all of them in warnings.json


def _member_warnings(warned, index):
    """The range warnings of a batch (`plausibility.member_warnings`) on stderr: the config's,
    then each member's by index (the first `SHOWN_MEMBER_WARNINGS`), then how many in all."""
    config, members = warned
    for w in config:
        print(f"jaxacc: warning: {w}", file=sys.stderr)
    for i in sorted(members)[:SHOWN_MEMBER_WARNINGS]:
        for w in members[i]:
            print(f"jaxacc: warning: {index} {i}: {w}", file=sys.stderr)
    if len(members) > SHOWN_MEMBER_WARNINGS:
        print(
            f"jaxacc: warning: {len(members)} {index}s in all have values outside the validated "
            "range (each one in warnings.json)",
            file=sys.stderr,
        )


def _montecarlo(args):
    from ..io.config import load
    from ..studies import montecarlo

    cfg = load(args.config)
    out = Path(args.out or Path("runs") / f"montecarlo_{Path(args.config).stem}")
    res = montecarlo.run(
        cfg,
        args.samples,
        seed=args.seed,
        out=out,
        chunk=args.chunk,
        resume=args.resume,
        workers=args.workers,
        scheduler=args.scheduler,
        announce=_announce,
        units=_units(args)[0],
    )
    for p in res["written"]:
        print(f"wrote {p}")
    if res.get("complete"):
        _member_warnings(res["warnings"], "sample")
    print(f"{res['n_ok']} samples ok, {res['n_failed']} failed (see status/cause in samples.csv)")
    return 0 if res["n_ok"] else 1


def _monitor_fleet(args):
    from ..monitor.files import run_fleet_files

    summary, paths = run_fleet_files(
        args.config, args.data, args.out, args.precharge_alarm, plot=not args.no_plot,
        announce=_announce, units=_units(args)[0],
    )  # fmt: skip
    print(f"wrote {len(paths)} files under {paths[-1].parent}")
    failed = 0
    for name, s in summary["streams"].items():
        if s["status"] != "ok":
            failed += 1
            print(f"jaxacc: stream {name}: {s['status']}: {s['error']}", file=sys.stderr)
        elif s["suspect_data"]:
            print(
                f"jaxacc: warning: stream {name}: suspect data (see its monitor.json)",
                file=sys.stderr,
            )
        if s["status"] != "refused" and not s["consistent"]:
            print(
                f"jaxacc: warning: stream {name}: the filter is inconsistent with the stream, "
                "its stds are optimistic (see its monitor.json)",
                file=sys.stderr,
            )
        if s.get("alarms"):
            print(f"stream {name}: {s['alarms']} alarms")
    rate = summary["sample_rate_sustained"]
    print(
        f"{len(summary['streams'])} streams, {failed} failed; {summary['samples']} samples"
        + (f" at {rate:.0f} samples/s" if rate else "")
    )
    return 1 if failed else 0


def _monitor(args):
    from ..monitor import FilterDivergence, run_files

    _units(args)  # a bad --units before anything runs
    if len(args.data) > 1:
        return _monitor_fleet(args)
    args.data = args.data[0]
    try:
        summary, paths = run_files(
            args.config, args.data, args.out, args.precharge_alarm, announce=_announce,
            units=_units(args)[0],
        )  # fmt: skip
    except FilterDivergence as e:
        print(f"jaxacc: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(f"wrote {p}")
    for name, why in summary["not_estimable"].items():
        print(f"jaxacc: warning: cannot estimate {name}: {why}", file=sys.stderr)
    for w in summary["warnings"]:
        print(f"jaxacc: warning: {w}", file=sys.stderr)
    f, shown = summary["final"], _units(args)[1]
    p, unit = shown.to(f["precharge_equivalent"], "Pa")
    std = shown.to_difference(f["precharge_equivalent_std"], "Pa")
    digits = 4 if unit == "MPa" else 3
    print(
        f"precharge equivalent {p:.{digits}f} +- {std:.{digits}f} {unit} at t = {f['t']:g} s; "
        f"{len(json.loads(paths[1].read_text()))} alarms; "
        f"{summary['sample_rate_sustained']:.0f} samples/s "
        f"({summary['real_time_factor']:.1f}x real time)"
    )
    return 0


def _export_fmu(args):
    from .fmu import export_fmu

    print(f"wrote {export_fmu(args.config, args.out, native=args.native)}")
    return 0


def _size(args):
    from ..io.config import load
    from ..solve.compiled import compiling
    from ..studies import sizing

    cfg = load(args.config)
    temps = sizing.temperatures(
        args.temperature, args.t_min, args.t_max, float(cfg.params.ambient.temperature)
    )
    duty = sizing.Duty(
        p_min=args.p_min,
        p_max=args.p_max,
        volume=args.volume,
        time=args.time,
        temperatures=temps,
        precharge=args.precharge,
    )
    out = Path(args.out or Path("runs") / f"size_{Path(args.config).stem}")
    print(f"sizing {Path(args.config).name}")
    _announce(compiling("the duty's batched solve"))
    try:
        sized = sizing.size(cfg, duty, rtol=args.rtol)
    except sizing.SizingError as e:
        print(f"jaxacc: {e}", file=sys.stderr)
        return 1
    if args.samples:
        if not cfg.uncertainty:
            print(
                "jaxacc: warning: --samples: the config has no [uncertainty] table", file=sys.stderr
            )
        else:
            sized.result["margin"] = sizing.margin(sized, args.samples, args.seed)
    for p in sizing.write(out, sized, title=Path(args.config).stem):
        print(f"wrote {p}")
    print(sizing.table(sized.result))
    return 0


def _precharge(args):
    from ..io.config import load
    from ..studies import sizing

    cfg = load(args.config)
    rows = sizing.precharge_table(cfg, args.to, pressure=args.pressure, at=args.at)
    print(sizing.precharge_text(rows))
    return 0


class _Defaults(argparse.ArgumentDefaultsHelpFormatter):
    """Help with each option's default, except where there is none to show (None, False) or
    the help text says it already."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


def _version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxacc")
    except PackageNotFoundError:  # a source checkout that was never installed
        return "unknown (not installed)"


def parser():
    ap = argparse.ArgumentParser(
        prog="jaxacc", description=__doc__.splitlines()[0], formatter_class=_Defaults
    )
    ap.add_argument("--version", action="version", version=f"jaxacc {_version()}")
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate one config")
    s.add_argument("config")
    s.add_argument("--out", help="output folder (default runs/<config name>)")
    _units_option(s)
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
        "--profile",
        nargs="?",
        const="all",
        metavar="KEY,KEY,...",
        help="profile-likelihood intervals of these free keys (all without a value)",
    )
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
    w.add_argument("--chunk", type=int, default=64, help="cases per compiled call (one task)")
    w.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint/")
    w.add_argument("--out", help="output folder (default runs/sweep_<config name>)")
    _cluster_options(w)
    _units_option(w)
    w.set_defaults(func=_sweep)
    m = sub.add_parser("montecarlo", help="sample [uncertainty]: metrics, bands, sensitivities")
    m.add_argument("config")
    m.add_argument("--samples", type=int, required=True)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--chunk", type=int, default=256, help="samples per compiled call (one task)")
    m.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint/")
    m.add_argument("--out", help="output folder (default runs/montecarlo_<config name>)")
    _cluster_options(m)
    _units_option(m)
    m.set_defaults(func=_montecarlo)
    c = sub.add_parser("monitor", help="condition monitoring of a measurement stream")
    c.add_argument("config")
    c.add_argument(
        "--data",
        action="append",
        required=True,
        help="measurement CSV (docs/measurement-csv.md); repeat for a fleet (DIR/<stream>/ each)",
    )
    c.add_argument("--precharge-alarm", type=float, default=0.95, help="fraction of precharge")
    c.add_argument(
        "--out",
        help="output folder (default runs/monitor_<data name>, runs/monitor_fleet_<config name>)",
    )
    c.add_argument("--no-plot", action="store_true", help="fleet: no monitor.png per stream")
    _units_option(c)
    c.set_defaults(func=_monitor)
    z = sub.add_parser("size", help="smallest accumulator of the config's family for a duty")
    z.add_argument("config")
    z.add_argument("--p-min", type=float, required=True, metavar="PA", help="lowest port pressure")
    z.add_argument("--p-max", type=float, required=True, metavar="PA", help="charge pressure")
    z.add_argument("--volume", type=float, required=True, metavar="M3", help="oil to deliver")
    z.add_argument("--time", type=float, default=10.0, metavar="S", help="discharge time")
    g = z.add_mutually_exclusive_group()
    g.add_argument("--temperature", type=float, metavar="K", help="operating temperature")
    g.add_argument("--t-min", type=float, metavar="K", help="lowest operating temperature")
    z.add_argument("--t-max", type=float, metavar="K", help="highest operating temperature")
    z.add_argument(
        "--precharge",
        type=float,
        metavar="PA",
        help="precharge at gas.precharge_temperature (default: 0.9 p_min at the hottest)",
    )
    z.add_argument("--rtol", type=float, default=1e-3, help="relative bracket on the gas volume")
    z.add_argument(
        "--samples", type=int, default=0, help="Monte Carlo margin over [uncertainty] (0: off)"
    )
    z.add_argument("--seed", type=int, default=0, help="of the Monte Carlo draws")
    z.add_argument("--out", help="output folder (default runs/size_<config name>)")
    z.set_defaults(func=_size)
    r = sub.add_parser("precharge", help="a precharge at other temperatures (real-gas EOS)")
    r.add_argument("config")
    r.add_argument("--to", type=float, nargs="+", required=True, metavar="K", help="temperatures")
    r.add_argument("--pressure", type=float, metavar="PA", help="default gas.precharge_pressure")
    r.add_argument("--at", type=float, metavar="K", help="default gas.precharge_temperature")
    r.set_defaults(func=_precharge)
    e = sub.add_parser("export-fmu", help="FMI 2.0 co-simulation FMU of the config")
    e.add_argument("config")
    e.add_argument("--out", help="FMU file (default <config name>.fmu)")
    e.add_argument(
        "--native",
        action="store_true",
        help="the step as C code compiled into the FMU (needs a C compiler; runs without "
        "Python); default: pythonfmu's FMU, which embeds Python",
    )
    e.set_defaults(func=_export_fmu)
    for p in sub.choices.values():
        p.formatter_class = _Defaults
    return ap


def _units_option(p):
    s = "printed figures and CSV columns in these units, e.g. eng (= bar,L,L/min,C) or bar,C"
    p.add_argument("--units", default="si", metavar="UNITS", help=f"{s} (default: si)")


def _cluster_options(p):
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers", type=int, metavar="N", help="run on a local Dask cluster of N worker processes"
    )
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on the Dask cluster at ADDRESS (tcp://host:8786)",
    )


# I/O errors that are the machine's, not the user's: no space, quota, a failing device.
DEVICE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _sigterm_as_interrupt():
    """SIGTERM (a batch system's time limit, `kill`) is handled as Ctrl-C: the lock is released,
    staged outputs are removed, the checkpoint is kept (exit 130). Returns the previous handler."""
    if threading.current_thread() is not threading.main_thread():
        return signal.getsignal(signal.SIGTERM)
    return signal.signal(signal.SIGTERM, _raise_interrupt)


def main(argv=None):
    args = parser().parse_args(argv)
    from ..setup import configure_process

    configure_process()
    previous = _sigterm_as_interrupt()
    try:
        return args.func(args)
    except ClusterError as e:  # not the user's input: the run stopped, its checkpoint is kept
        print(f"jaxacc: error: {e}", file=sys.stderr)
        return 1
    except JaxaccError as e:
        print(f"jaxacc: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a full disk (exit 1); a folder that cannot be written (exit 2)
        where = f": {e.filename}" if e.filename else ""
        print(f"jaxacc: error: {e.strerror or e}{where}", file=sys.stderr)
        return 1 if e.errno in DEVICE_ERRNOS else 2
    except KeyboardInterrupt:
        print("jaxacc: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, previous)


def command():
    """The console script `jaxacc`: `main()`, then `gc.freeze()` before the interpreter ends,
    so that its teardown does not walk every object JAX's tracing left: 0.3-0.7 s of each
    command's exit on 2 cores (docs/performance.md, "Session 8"). Not in `main`, which tests
    and other programs call in a process that goes on."""
    import gc

    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(command())
