"""`jaxacc export-fmu`: an FMI 2.0 co-simulation FMU, run in fmpy (a real FMI master) and
compared with `jaxacc.simulate` on the same input."""

import ctypes
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import CONFIGS, DATA, fmpy_run, pythonfmu_linux_wrapper

import jaxacc
from jaxacc.apps.cli import main
from jaxacc.apps.fmu import cpu_dispatch_is_synchronous

fmpy = pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

CONFIG = DATA / "fmu_pressure_sine_100mm.toml"
STEP = 1e-3  # communication step [s]
DURATION = 2.0  # simulated [s], one period of the 0.5 Hz input


@pytest.fixture(scope="module")
def fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmu") / "acc.fmu"
    assert main(["export-fmu", str(CONFIG), "--out", str(out)]) == 0
    return out


def test_model_description(fmu):
    md = fmpy.read_model_description(str(fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    causality = {v.name: v.causality for v in md.modelVariables}
    assert causality == {
        "p_line": "input",
        "T_amb": "input",
        **{n: "output" for n in ("p_hyd", "q", "x", "v", "p_gas", "T_gas", "F_friction")},
    }
    start = {v.name: v.start for v in md.modelVariables if v.causality == "input"}
    assert float(start["p_line"]) == 6.0e6 and float(start["T_amb"]) == 293.15


def test_fmu_in_fmpy_matches_simulate(fmu, simulate_jit):
    """fmpy drives the FMU with the config's p_line(t) sampled at each communication point (held
    over the step) and a constant T_amb; simulate integrates the continuous signal at rtol 1e-6
    with adaptive steps. The FMU's p_hyd and p_gas (fixed 1 ms Kvaerno3 steps) stay within 2e-3
    of the maximum pressure of simulate's, from t = 0 on. Prints the cost per step (not
    asserted: the machine may be loaded; experiments/bench_fmu.py measures it)."""
    cfg = jaxacc.load_config(CONFIG)
    t = np.arange(0.0, DURATION + STEP / 2, STEP)
    start = time.process_time()
    res = fmpy_run(fmu, cfg, DURATION, STEP, ["p_hyd", "p_gas", "x", "q", "T_gas"])
    cpu = time.process_time() - start  # instantiation (a compile, or a cache load) included
    print(f"fmpy run: {1e3 * cpu / (len(t) - 1):.3f} ms of CPU per 1 ms step, all included")
    assert res["time"][0] == 0.0 and abs(res["time"][-1] - DURATION) < 1e-9
    sol = simulate_jit(cfg.model, cfg.params, cfg.settings)  # saved every 10 ms
    assert int(sol.status) == 0
    every = int(round(1.0 / (cfg.settings.sample_rate * STEP)))
    fmu_at = {k: res[k][::every] for k in ("p_hyd", "p_gas", "x", "T_gas")}
    assert len(fmu_at["p_hyd"]) == len(sol.ts)
    p_max = float(np.max(sol.states["p_hyd"]))
    for name, ref in (("p_hyd", sol.states["p_hyd"]), ("p_gas", sol.outputs["p_gas"])):
        err = np.max(np.abs(fmu_at[name] - np.asarray(ref)))
        print(f"{name}: max |FMU - simulate| = {err:.4g} Pa = {err / p_max:.3g} of max p_hyd")
        assert err < 2e-3 * p_max, (name, err, p_max)
    np.testing.assert_allclose(
        fmu_at["x"], sol.states["x"], atol=2e-3 * float(np.ptp(sol.states["x"])) + 1e-6
    )
    np.testing.assert_allclose(fmu_at["T_gas"], sol.states["T_gas"], atol=0.05)
    # The run is not trivial: the pressure swings by over 1 MPa and flow goes both ways.
    assert np.ptp(res["p_hyd"]) > 1e6 and res["q"].max() > 0 > res["q"].min()


# A master that does not use JAX itself: a fresh Python with fmpy, 200 steps of 1 ms with the
# line pressure changing every step; prints the median process CPU per step [s] and whether
# JAX runs the FMU's programs in the calling thread.
FRESH_MASTER = """
import math, sys, time
import fmpy
from fmpy.fmi2 import FMU2Slave
fmu = sys.argv[1]
md = fmpy.read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(fmu),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fresh")
slave.instantiate()
slave.setupExperiment(startTime=0.0)
slave.enterInitializationMode()
slave.exitInitializationMode()
cpu = []
for k in range(200):
    c = time.process_time()
    slave.setReal([vr["p_line"]], [6e6 + 1e6 * math.sin(math.pi * k * 1e-3)])
    slave.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    p = slave.getReal([vr["p_hyd"]])[0]
    cpu.append(time.process_time() - c)
from jaxacc.apps.fmu import cpu_dispatch_is_synchronous
print(sorted(cpu)[100], cpu_dispatch_is_synchronous(), p)
"""


def test_fmu_in_a_fresh_master_runs_in_the_callers_thread(fmu):
    """In a master whose first use of JAX is the FMU, the FMU's slave switches JAX's async CPU
    dispatch off before JAX's CPU client starts (`fmu_slave.configure_process`): the probe finds
    the calling thread doing the programs' work (async dispatch would about double the process
    CPU per step), and the median process CPU per step (setReal + doStep + getReal) stays under
    0.5 ms (measured about 0.1 ms, docs/system.md; a loose bound for a loaded machine, which the
    previous FMU's adaptive solve per step, 2.7 ms, exceeds)."""
    res = subprocess.run(
        [sys.executable, "-c", FRESH_MASTER, str(fmu)], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr[-3000:]
    median, synchronous, p_hyd = res.stdout.split()[-3:]
    print(f"fresh master: {1e6 * float(median):.0f} us of process CPU per step (median)")
    assert synchronous == "True"
    assert float(median) < 5e-4
    assert 4e6 < float(p_hyd) < 8e6  # it simulated: p_hyd near the line pressure


def test_linux_binary_returns_from_the_exit_hook_at_once(fmu):
    """The FMU's Linux wrapper is pythonfmu's own but for one byte: `finalizePythonInterpreter`,
    the ELF destructor's call that releases pythonfmu's freed state a second time when the host
    exits (a heap corruption that aborted the fresh master above at exit in 16 of 45 runs),
    returns after its `endbr64` landing pad (`jaxacc.apps.fmu_binary`)."""
    import zipfile

    from jaxacc.apps.fmu_binary import ENDBR64, RET, exit_hook_offset

    md = fmpy.read_model_description(str(fmu))
    with zipfile.ZipFile(fmu) as z:
        shipped = z.read(f"binaries/linux64/{md.coSimulation.modelIdentifier}.so")
    original = pythonfmu_linux_wrapper()
    at = exit_hook_offset(shipped)
    assert at is not None and at == exit_hook_offset(original)
    assert shipped[at : at + 5] == ENDBR64 + RET and original[at : at + 5] != ENDBR64 + RET
    assert len(shipped) == len(original)
    assert sum(a != b for a, b in zip(shipped, original, strict=True)) == 1


def test_dispatch_probe_finds_async_dispatch(fmu):
    """This process started JAX's CPU client with JAX's default async dispatch (exporting the
    FMU, the fixture, computes with JAX; nothing before switched it off): the calling thread
    spends almost no CPU in the call of a program of several ms."""
    assert not cpu_dispatch_is_synchronous()


def _thread_states():
    """The number of Python thread states of this interpreter (CPython's C API)."""
    api = ctypes.pythonapi
    api.PyInterpreterState_Get.restype = ctypes.c_void_p
    api.PyInterpreterState_ThreadHead.restype = ctypes.c_void_p
    api.PyInterpreterState_ThreadHead.argtypes = [ctypes.c_void_p]
    api.PyThreadState_Next.restype = ctypes.c_void_p
    api.PyThreadState_Next.argtypes = [ctypes.c_void_p]
    n, ts = 0, api.PyInterpreterState_ThreadHead(api.PyInterpreterState_Get())
    while ts:
        n, ts = n + 1, api.PyThreadState_Next(ts)
    return n


def _in_a_native_thread(fn):
    """Run `fn` in a thread that Python did not start (pthread_create, as a C master's thread),
    entered as pythonfmu's wrapper enters Python: ctypes' callback, inside PyGILState_Ensure ...
    PyGILState_Release, which creates a thread state there and deletes it at the end."""
    libc = ctypes.CDLL(None)
    start = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_void_p)(lambda _: fn())
    thread = ctypes.c_ulong()
    assert libc.pthread_create(ctypes.byref(thread), None, start, None) == 0
    assert libc.pthread_join(thread, None) == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pthread_create via libc")
def test_slave_keeps_a_foreign_threads_python_state():
    """`fmu_slave.keep_thread_state` keeps the Python thread state of a thread that Python did
    not start beyond the call that created it (pythonfmu's wrapper would otherwise create and
    delete one at every FMI call from a C master: 1.7-3x the CPU per step, docs/system.md);
    without it the call's thread state is gone when the call returns."""
    from jaxacc.apps import fmu_slave

    before = _thread_states()
    _in_a_native_thread(lambda: None)
    assert _thread_states() == before  # created and deleted with the call
    _in_a_native_thread(fmu_slave.keep_thread_state)
    assert _thread_states() == before + 1  # kept after the call returned


def test_flow_input_fmu_takes_q(tmp_path):
    """A flow-input config gives an FMU whose port input is q (no q output then)."""
    out = tmp_path / "flow.fmu"
    assert main(["export-fmu", str(CONFIGS / "piston_060mm.toml"), "--out", str(out)]) == 0
    md = fmpy.read_model_description(str(out))
    inputs = sorted(v.name for v in md.modelVariables if v.causality == "input")
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert inputs == ["T_amb", "q"] and "q" not in outputs and "p_hyd" in outputs


def test_export_fmu_bad_input_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(CONFIG.read_text().replace("piston_mass = 2.0", "piston_mass = -2.0"))
    assert main(["export-fmu", str(bad), "--out", str(tmp_path / "x.fmu")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "geometry.piston_mass" in err
    assert not (tmp_path / "x.fmu").exists()
    assert main(["export-fmu", str(CONFIG), "--out", str(tmp_path / "x.zip")]) == 2
    assert "--out" in capsys.readouterr().err and not (tmp_path / "x.zip").exists()


def test_stepper_reports_a_stop_impact_and_recovers(config_100mm):
    """The FMU's step at the fluid-end stop: a flow of -3 L/s drives the piston of
    configs/piston_100mm.toml into x = 0, where the fluid cavitates. The steps that cannot be
    taken are reported as failed (state kept), no step reported as taken leaves the piston
    inside the stop, and the steps go on once +3 L/s flows in. (Rodas4 as the FMU's solver
    failed this: it returned such a step as taken, with x -0.24 mm, and failed every step
    after it, also under inflow; `jaxacc.apps.fmu.FMU_SOLVER`.)"""
    from jaxacc.apps.fmu import Stepper

    stepper = Stepper(config_100mm)
    stroke = float(config_100mm.params.geometry.stroke)
    taken = []
    for q, n in ((-3e-3, 300), (3e-3, 150)):
        stepper.u = q
        for _ in range(n):
            ok = stepper.step(stepper.time, STEP)
            taken.append(ok)
            if ok:
                assert stepper.outputs()["x"] >= -1e-6 * stroke, (len(taken), stepper.outputs())
    assert not all(taken[:300])  # the impact is reported
    assert all(taken[-100:])  # and the inflow moves the piston off the stop again


def test_stepper_refuses_negative_and_overlong_steps(config_100mm):
    """A negative step size, and one of more internal steps than the compiled program's int32
    count holds, fail (False, state kept) rather than integrate backwards or overflow; the
    native FMU returns fmi2Error for both (tests/test_fmu_native.py)."""
    from jaxacc.apps.fmu import MAX_SUBSTEPS, Stepper

    stepper = Stepper(config_100mm)
    before = stepper.outputs()
    assert not stepper.step(0.0, -STEP)
    assert not stepper.step(0.0, (MAX_SUBSTEPS + 1) * stepper.internal_step)
    assert not stepper.step(0.0, float("inf")) and not stepper.step(0.0, float("nan"))
    assert stepper.outputs() == before and stepper.time == 0.0
    assert stepper.step(0.0, STEP)
