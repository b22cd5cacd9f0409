"""Speed of the jaxacc FMU in a real FMI master (fmpy): the cost of each communication step.

Exports the FMU of a config (default tests/data/fmu_pressure_sine_100mm.toml: the 100 mm
accumulator on a 6 +- 1 MPa, 0.5 Hz line pressure), instantiates it with fmpy's FMU2Slave (the
compile, or the load from the cache, happens there, timed apart), then drives it at a fixed
communication step with the config's own input signal (tabulated before the loop: the master's
work is not the FMU's) and times every step: setReal of the port input, doStep, getReal of
p_hyd. Compares p_hyd with `jaxacc simulate` of the config at its sample times.

    python experiments/bench_fmu.py [--config C] [--step 1e-3] [--duration 2] [--repeat 2]

Prints one line per instance: instantiation, the median, p99 and max of the per-step wall time
and of the per-step CPU time of this thread (the FMU runs its compiled step in the calling
thread), the process CPU per step, and the error in p_hyd; writes
experiments/results/bench_fmu.json.
"""

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from common import ROOT, begin, write_results


def _distribution(seconds):
    import numpy as np

    us = 1e6 * np.asarray(seconds)
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "tests/data/fmu_pressure_sine_100mm.toml"))
    ap.add_argument("--step", type=float, default=1e-3, help="communication step [s]")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    ap.add_argument("--repeat", type=int, default=2, help="instances, one after the other")
    ap.add_argument(
        "--solver",
        nargs="+",
        default=None,
        help="fixed-step methods to compare (default: the FMU's, jaxacc.apps.fmu.FMU_SOLVER); "
        "the FMU runs in this process, so setting the module's constant before instantiating "
        "selects its method",
    )
    args = ap.parse_args()
    machine = begin()
    import jax

    # as the FMU does (jaxacc/apps/fmu_slave.py), but before this script's own JAX use creates
    # the CPU client, which reads the setting once
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    import fmpy
    import numpy as np
    from fmpy.fmi2 import FMU2Slave

    import jaxacc
    import jaxacc.apps.fmu as fmu_module
    from jaxacc.apps.fmu import export_fmu, port_name

    cfg = jaxacc.load_config(args.config)
    port = port_name(cfg.params.input.quantity)
    n = int(round(args.duration / args.step))
    signal = [float(cfg.params.input(k * args.step)) for k in range(n)]
    sol = jaxacc.simulate(cfg.model, cfg.params, cfg.settings)
    ref_t, ref_p = np.asarray(sol.ts), np.asarray(sol.states["p_hyd"])
    tmp = Path(tempfile.mkdtemp(prefix="bench_fmu_"))
    figures = {"instances": []}
    try:
        t0 = time.perf_counter()
        fmu = export_fmu(args.config, tmp / "acc.fmu")
        figures["export_s"] = time.perf_counter() - t0
        md = fmpy.read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        unzipped = fmpy.extract(str(fmu))
        runs = [
            (s, rep) for s in args.solver or [fmu_module.FMU_SOLVER] for rep in range(args.repeat)
        ]
        for solver, rep in runs:
            fmu_module.FMU_SOLVER = solver
            t0 = time.perf_counter()
            slave = FMU2Slave(
                guid=md.guid,
                unzipDirectory=unzipped,
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=f"acc{solver}{rep}",
            )
            slave.instantiate()
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
            t_inst = time.perf_counter() - t0
            p = np.empty(n + 1)
            p[0] = slave.getReal([vr["p_hyd"]])[0]
            wall, cpu = np.empty(n), np.empty(n)
            c0 = time.process_time()
            for k in range(n):
                w, c = time.perf_counter(), time.thread_time()
                slave.setReal([vr[port]], [signal[k]])
                slave.doStep(
                    currentCommunicationPoint=k * args.step, communicationStepSize=args.step
                )
                p[k + 1] = slave.getReal([vr["p_hyd"]])[0]
                wall[k], cpu[k] = time.perf_counter() - w, time.thread_time() - c
            process_cpu = time.process_time() - c0
            slave.terminate()
            slave.freeInstance()
            at = np.interp(ref_t, args.step * np.arange(n + 1), p)
            err = float(np.max(np.abs(at - ref_p)) / np.max(ref_p))
            inst = {
                "solver": solver,
                "instantiate_s": t_inst,
                "steps": n,
                "wall": _distribution(wall),
                "thread_cpu": _distribution(cpu),
                "process_cpu_per_step_us": 1e6 * process_cpu / n,
                "wall_per_simulated_s": float(wall.sum()) / args.duration,
                "p_hyd_error_of_max": err,
            }
            figures["instances"].append(inst)
            w, c = inst["wall"], inst["thread_cpu"]
            print(
                f"{solver} instance {rep}: instantiate+initialize {t_inst:.2f} s; {n} steps of "
                f"{args.step:g} s, per step (setReal + doStep + getReal) wall median "
                f"{w['median_us']:.0f} us, p99 {w['p99_us']:.0f} us, max {w['max_us']:.0f} us; "
                f"thread CPU median {c['median_us']:.0f} us, p99 {c['p99_us']:.0f} us, max "
                f"{c['max_us']:.0f} us; process CPU {inst['process_cpu_per_step_us']:.0f} us "
                f"per step; {inst['wall_per_simulated_s']:.3f} s wall per simulated s; p_hyd "
                f"within {err:.2e} of the maximum pressure of simulate",
                flush=True,
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    write_results("bench_fmu", args, machine, figures)


if __name__ == "__main__":
    main()
