"""Speed of the jaxacc FMU in a real FMI master (fmpy): seconds of wall time per simulated second.

Exports the FMU of a config (default tests/data/fmu_pressure_sine_100mm.toml: the 100 mm
accumulator on a 6 +- 1 MPa, 0.5 Hz line pressure), instantiates it with fmpy's FMU2Slave (the
compile happens there, timed apart), then drives it at a fixed communication step with the
config's own input signal and times the doStep loop.

    python experiments/bench_fmu.py [--config C] [--step 1e-3] [--duration 2] [--repeat 2]

Prints one line per repeat; `s per simulated s` is the loop's wall time over the duration.
"""

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from jaxacc.setup import configure_process  # noqa: E402

configure_process()  # float64 and the compilation cache, as the CLI does

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "tests/data/fmu_pressure_sine_100mm.toml"))
    ap.add_argument("--step", type=float, default=1e-3, help="communication step [s]")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    ap.add_argument("--repeat", type=int, default=2, help="instances, one after the other")
    args = ap.parse_args()

    import fmpy
    from fmpy.fmi2 import FMU2Slave

    import jaxacc
    from jaxacc.apps.fmu import export_fmu, port_name

    cfg = jaxacc.load_config(args.config)
    port = port_name(cfg.params.input.quantity)
    tmp = Path(tempfile.mkdtemp(prefix="bench_fmu_"))
    try:
        t0 = time.perf_counter()
        fmu = export_fmu(args.config, tmp / "acc.fmu")
        print(f"export: {time.perf_counter() - t0:.2f} s")
        md = fmpy.read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        unzipped = fmpy.extract(str(fmu))
        n = int(round(args.duration / args.step))
        for rep in range(args.repeat):
            t0 = time.perf_counter()
            slave = FMU2Slave(
                guid=md.guid,
                unzipDirectory=unzipped,
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=f"acc{rep}",
            )
            slave.instantiate()
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            slave.exitInitializationMode()
            t_inst = time.perf_counter() - t0
            c0, w0 = time.process_time(), time.perf_counter()
            p_max = 0.0
            for k in range(n):
                t = k * args.step
                slave.setReal([vr[port]], [float(cfg.params.input(t))])
                slave.doStep(currentCommunicationPoint=t, communicationStepSize=args.step)
                p_max = max(p_max, slave.getReal([vr["p_hyd"]])[0])
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            slave.terminate()
            slave.freeInstance()
            print(
                f"instance {rep}: instantiate+initialize {t_inst:.2f} s; {n} steps of "
                f"{args.step:g} s: {wall:.2f} s wall ({cpu:.2f} s CPU) = "
                f"{wall / args.duration:.3f} s per simulated s, {1e3 * wall / n:.3f} ms per "
                f"doStep; p_hyd max {p_max / 1e6:.4f} MPa"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    import jax

    print(f"device: {jax.devices()[0].platform}, {os.cpu_count()} CPUs visible")


if __name__ == "__main__":
    main()
