"""Speed of the jaxacc FMU in a real FMI master (fmpy): the cost of each communication step.

Exports the FMU of a config (default tests/data/fmu_pressure_sine_100mm.toml: the 100 mm
accumulator on a 6 +- 1 MPa, 0.5 Hz line pressure) and runs it in fresh Python processes that
import nothing but fmpy and NumPy, as a master that does not use JAX itself would: each
instantiates the FMU with fmpy's FMU2Slave (the FMU's import of jaxacc and JAX, and the load of
its compiled step from the persistent cache, happen there and are timed as instantiation), then
drives it at a fixed communication step with the config's own input signal (tabulated before the
loop: the master's work is not the FMU's) and times every step: setReal of the port input,
doStep, getReal of p_hyd, as thread CPU, process CPU and wall time, and doStep alone (thread
CPU); and a fixed JAX-free workload before and after each instance's steps (the machine's speed
then: this VM runs it at two speeds ~1.8x apart). Each process runs `--repeat` instances one
after the other (the first: a fresh process, warm disk cache; the next: the same process).
Compares p_hyd with `jaxacc simulate` of the config at its sample times.

    python experiments/bench_fmu.py [--config C] [--step 1e-3] [--duration 2] [--repeat 2]
        [--processes 2] [--async-dispatch] [--c-master] [--native] [--name NAME]

`--c-master` interleaves two processes of a minimal C master (experiments/fmu_c_master.c, built
here with `cc`; Linux), one instance each: the FMU as exported, and a copy whose slave does not
keep the calling thread's Python thread state (`fmu_slave.keep_thread_state`; pythonfmu's
wrapper then creates and deletes one at every FMI call of a thread Python did not start).

`--native` adds the native FMU (`jaxacc export-fmu --native`: the step as generated C, no
Python in the FMU) to the interleaved masters: in fmpy ("fmpy only, native") and, with
`--c-master`, in the C master ("C master, native"; no Python in that process at all).

`--async-dispatch` alternates the processes with ones whose master used JAX (with JAX's default
async CPU dispatch, and the FMU's single-kernel loops) before instantiating the FMU, which then
cannot switch async dispatch off (`jaxacc.apps.fmu.cpu_dispatch_is_synchronous`): the
comparison, interleaved.

Prints one line per instance (the load average next to it); writes
experiments/results/NAME.json (default bench_fmu).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import ROOT, begin, write_results

C_BASELINE = "C master, thread state not kept"


def _distribution(ns):
    import numpy as np

    us = np.asarray(ns) / 1e3
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "mean_us": float(us.mean()),
    }


def _reference_us(reps=200):
    """Median thread CPU [us] of a fixed JAX-free workload (50 small NumPy dot products in a
    Python loop): the machine's speed at that moment. This 2-core VM runs the same workload at
    two speeds about 1.8x apart, switching every few seconds (docs/system.md, "The FMU"), so a
    per-step figure is read next to this one."""
    import numpy as np

    a = np.linspace(0.0, 1.0, 64)
    times = np.empty(reps, dtype=np.int64)
    for k in range(reps):
        c = time.thread_time_ns()
        x = 0.0
        for j in range(50):
            x += float(np.dot(a, a)) * j
        times[k] = time.thread_time_ns() - c
    return float(np.median(times)) / 1e3


def child(fmu, signal_file, out_file, step, repeat, jax_first, native):
    """One master process: `repeat` instances of the FMU at `fmu` driven by the signal in
    `signal_file`; per-step times and p_hyd to `out_file` (JSON). `jax_first`: the master uses
    JAX (default settings) before instantiating the FMU. `native`: the FMU is a native one
    (no JAX in this process, no dispatch to ask about)."""
    import fmpy
    import numpy as np
    from fmpy.fmi2 import FMU2Slave

    if jax_first:  # as the FMU would, but for the dispatch: single-kernel loops, then JAX
        from jaxacc.setup import enable_small_loop_kernels

        enable_small_loop_kernels()
        import jax.numpy as jnp

        jnp.zeros(3).block_until_ready()  # JAX's CPU client starts here, with async dispatch
    signal = np.load(signal_file).tolist()
    n = len(signal)
    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    port = [vr["q"] if "p_line" not in vr else vr["p_line"]]
    p_hyd = [vr["p_hyd"]]
    unzipped = fmpy.extract(fmu)
    runs = []
    for rep in range(repeat):
        load = os.getloadavg()[0]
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
        p = [slave.getReal(p_hyd)[0]]
        reference_before = _reference_us()
        wall, thread, process, do_step = (np.empty(n, dtype=np.int64) for _ in range(4))
        for k in range(n):
            w, c, pc = time.perf_counter_ns(), time.thread_time_ns(), time.process_time_ns()
            slave.setReal(port, [signal[k]])
            d = time.thread_time_ns()
            slave.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
            do_step[k] = time.thread_time_ns() - d
            p.append(slave.getReal(p_hyd)[0])
            process[k] = time.process_time_ns() - pc
            thread[k] = time.thread_time_ns() - c
            wall[k] = time.perf_counter_ns() - w
        reference_after = _reference_us()
        slave.terminate()
        if native:
            synchronous = None
        else:
            from jaxacc.apps.fmu import cpu_dispatch_is_synchronous  # the FMU imported it

            synchronous = cpu_dispatch_is_synchronous()

        runs.append(
            {
                "instance": rep,
                "load_before": load,
                "load_after": os.getloadavg()[0],
                "instantiate_s": t_inst,
                "synchronous_dispatch": synchronous,
                "reference_us": [reference_before, reference_after],
                "wall_ns": wall.tolist(),
                "thread_ns": thread.tolist(),
                "process_ns": process.tolist(),
                "do_step_thread_ns": do_step.tolist(),
                "p_hyd": p,
            }
        )
        # written before freeInstance: pythonfmu 0.6's wrapper has been seen to corrupt the
        # heap at freeInstance or exit (NTNU-IHB/PythonFMU#228; once here, SIGABRT)
        Path(out_file).write_text(json.dumps(runs))
        slave.freeInstance()


def build_c_master(folder):
    """Compile experiments/fmu_c_master.c (with fmpy's copy of the FMI headers) into `folder`;
    its path, or None (with the reason printed) where there is no C compiler or not Linux."""
    import fmpy

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None or not sys.platform.startswith("linux"):
        print("--c-master: needs Linux and a C compiler (cc); skipped", flush=True)
        return None
    exe = Path(folder) / "fmu_c_master"
    headers = Path(fmpy.__file__).parent / "c-code"
    source = Path(__file__).with_name("fmu_c_master.c")
    subprocess.run([cc, "-O2", f"-I{headers}", "-o", str(exe), str(source), "-ldl"], check=True)
    return exe


def without_kept_thread_state(fmu, out):
    """A copy of the FMU at `fmu` whose slave does not keep the calling thread's Python thread
    state (`fmu_slave.keep_thread_state` made a no-op): the baseline of `--c-master`."""
    import zipfile

    script = "resources/jaxacc_accumulator.py"
    keep = "        ctypes.pythonapi.PyGILState_Ensure()\n"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == script:
                text = data.decode()
                if keep not in text:
                    raise RuntimeError(f"{script}: keep_thread_state's call not found")
                data = text.replace(keep, "        pass  # baseline: not kept\n").encode()
            dst.writestr(item, data)
    return out


def c_master(exe, fmu, signal, out_file, step):
    """One C master process (`build_c_master`) driving one instance of the FMU at `fmu` with the
    values of `signal`; (return code, the run as `child` writes it, or None). The embedded
    Python is this one: its shared library preloaded (the FMU's wrapper expects the host to
    provide it), its prefix and this process's `sys.path` (the checkout first)."""
    import sysconfig

    import fmpy
    import numpy as np

    md = fmpy.read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    port = vr["p_line"] if "p_line" in vr else vr["q"]
    unzipped = Path(fmpy.extract(fmu))
    library = unzipped / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    signal_txt = Path(out_file).with_suffix(".in")
    np.savetxt(signal_txt, signal)
    libpython = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("LDLIBRARY")
    path = [str(ROOT)] + [p for p in sys.path if p and Path(p).is_dir()]
    env = dict(
        os.environ,
        LD_PRELOAD=str(libpython),
        PYTHONHOME=sys.base_prefix,
        PYTHONPATH=os.pathsep.join(path),
    )
    cmd = [str(exe), str(library), (unzipped / "resources").as_uri(), md.guid, str(port)]
    cmd += [str(vr["p_hyd"]), repr(step), str(signal_txt), str(out_file)]
    load = os.getloadavg()[0]
    reference_before = _reference_us()
    code = subprocess.run(cmd, env=env).returncode
    reference_after = _reference_us()
    lines = Path(out_file).read_text().split("\n") if Path(out_file).exists() else []
    rows = [line.split() for line in lines if line]
    shutil.rmtree(unzipped, ignore_errors=True)
    if len(rows) != len(signal) + 1:
        return code, None
    inst_s, p0 = rows[0]
    cols = list(zip(*rows[1:], strict=True))
    return code, {
        "instance": 0,
        "load_before": load,
        "load_after": os.getloadavg()[0],
        "instantiate_s": float(inst_s),
        "synchronous_dispatch": None,  # not observable from C
        "reference_us": [reference_before, reference_after],
        "wall_ns": [int(x) for x in cols[2]],
        "thread_ns": [int(x) for x in cols[0]],
        "process_ns": [int(x) for x in cols[1]],
        "do_step_thread_ns": [int(x) for x in cols[3]],
        "p_hyd": [float(p0)] + [float(x) for x in cols[4]],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "tests/data/fmu_pressure_sine_100mm.toml"))
    ap.add_argument("--step", type=float, default=1e-3, help="communication step [s]")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated time [s]")
    ap.add_argument("--repeat", type=int, default=2, help="instances per process")
    ap.add_argument("--processes", type=int, default=2, help="fresh master processes")
    ap.add_argument("--name", default="bench_fmu", help="results: experiments/results/NAME.json")
    ap.add_argument(
        "--async-dispatch",
        action="store_true",
        help="interleave processes whose master used JAX before the FMU (async dispatch)",
    )
    ap.add_argument(
        "--c-master",
        action="store_true",
        help="interleave a C master process (experiments/fmu_c_master.c, one instance each)",
    )
    ap.add_argument(
        "--native",
        action="store_true",
        help="interleave the native FMU (export-fmu --native) in fmpy and the C master",
    )
    ap.add_argument("--child", nargs=7, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        fmu, signal, out, step, repeat, jax_first, native = args.child
        return child(fmu, signal, out, float(step), int(repeat), jax_first == "1", native == "1")
    machine = begin()
    import numpy as np

    import jaxacc
    from jaxacc.apps.fmu import export_fmu

    cfg = jaxacc.load_config(args.config)
    n = int(round(args.duration / args.step))
    sol = jaxacc.simulate(cfg.model, cfg.params, cfg.settings)
    ref_t, ref_p = np.asarray(sol.ts), np.asarray(sol.states["p_hyd"])
    tmp = Path(tempfile.mkdtemp(prefix="bench_fmu_"))
    figures: dict = {"instances": []}
    try:
        t0 = time.perf_counter()
        fmu = export_fmu(args.config, tmp / "acc.fmu")
        figures["export_s"] = time.perf_counter() - t0
        if args.native:
            t0 = time.perf_counter()
            native = export_fmu(args.config, tmp / "native.fmu", native=True)
            figures["export_native_s"] = time.perf_counter() - t0
        signal = cfg.params.input
        np.save(tmp / "signal.npy", np.array([signal(k * args.step) for k in range(n)], float))
        exe = build_c_master(tmp) if args.c_master else None
        masters = ["fmpy only"] + ["C master", C_BASELINE] * (exe is not None)
        baseline = without_kept_thread_state(fmu, tmp / "baseline.fmu") if exe else None
        masters += ["JAX first"] * args.async_dispatch
        masters += ["fmpy only, native"] * args.native
        masters += ["C master, native"] * (args.native and exe is not None)
        for proc in range(args.processes):
            for master in masters:
                out = tmp / f"run{proc}_{masters.index(master)}.json"
                if master.startswith("C master"):
                    values = np.load(tmp / "signal.npy")
                    which = {"C master": fmu, C_BASELINE: baseline}.get(master, native)
                    txt = tmp / f"run{proc}_{masters.index(master)}.txt"
                    code, run = c_master(exe, which, values, txt, args.step)
                    runs = [] if run is None else [run]
                else:
                    which = native if master.endswith("native") else fmu
                    cmd = [sys.executable, __file__, "--child", str(which)]
                    cmd += [str(tmp / "signal.npy"), str(out), str(args.step), str(args.repeat)]
                    cmd += [str(int(master == "JAX first")), str(int(which != fmu))]
                    code = subprocess.run(cmd).returncode
                    runs = json.loads(out.read_text()) if out.exists() else []
                expected = 1 if master.startswith("C master") else args.repeat
                if code != 0:
                    print(
                        f"process {proc} ({master}) exited with {code} after {len(runs)} of "
                        f"{expected} instances",
                        flush=True,
                    )
                    figures.setdefault("failed_processes", []).append(
                        {
                            "process": proc,
                            "master": master,
                            "returncode": code,
                            "instances_done": len(runs),
                        }
                    )
                for run in runs:
                    at = np.interp(ref_t, args.step * np.arange(n + 1), run.pop("p_hyd"))
                    inst = {
                        "process": proc,
                        "master": master,
                        **{k: run.pop(k) for k in list(run) if not k.endswith("_ns")},
                        "steps": n,
                        "wall": _distribution(run["wall_ns"]),
                        "thread_cpu": _distribution(run["thread_ns"]),
                        "process_cpu": _distribution(run["process_ns"]),
                        "do_step_thread_cpu": _distribution(run["do_step_thread_ns"]),
                        "wall_per_simulated_s": sum(run["wall_ns"]) / 1e9 / args.duration,
                        "p_hyd_error_of_max": float(np.max(np.abs(at - ref_p)) / np.max(ref_p)),
                    }
                    figures["instances"].append(inst)
                    _print(inst, args.step)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    write_results(args.name, args, machine, figures)


def _print(inst, step):
    def dist(name):
        d = inst[name]
        return f"{d['median_us']:.0f} / {d['p99_us']:.0f} / {d['max_us']:.0f}"

    ref = inst["reference_us"]
    print(
        f"process {inst['process']} ({inst['master']}, synchronous dispatch: "
        f"{inst['synchronous_dispatch']}) instance {inst['instance']}, load "
        f"{inst['load_before']:.1f}-{inst['load_after']:.1f}: instantiate+initialize "
        f"{inst['instantiate_s']:.2f} s; {inst['steps']} steps of {step:g} s, per step "
        f"(setReal + doStep + getReal) median / p99 / max: thread CPU {dist('thread_cpu')} us, "
        f"process CPU {dist('process_cpu')} us, wall {dist('wall')} us; doStep alone thread CPU "
        f"{dist('do_step_thread_cpu')} us; reference workload {ref[0]:.0f} / {ref[1]:.0f} us "
        f"before / after; {inst['wall_per_simulated_s']:.3f} s wall per "
        f"simulated s; p_hyd within {inst['p_hyd_error_of_max']:.2e} of the maximum pressure "
        "of simulate",
        flush=True,
    )


if __name__ == "__main__":
    main()
