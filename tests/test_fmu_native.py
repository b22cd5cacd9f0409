"""`jaxacc export-fmu --native`: the FMU's step as generated C (`jaxacc.apps.fmu_native`), run in
fmpy, against the Python FMU's step (`Stepper`, the same program compiled by XLA), against
`jaxacc.simulate`, at the fluid-end stop, and timed per step."""

import ctypes
import math
import time
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Discard, fmi2Error, fmi2LastSuccessfulTime
from fmpy.validation import validate_fmu
from helpers import CONFIGS, DATA, fmpy_run

import jaxacc
from jaxacc.apps.cli import main
from jaxacc.apps.fmu import Stepper

CONFIG = DATA / "fmu_pressure_sine_100mm.toml"
STEP = 1e-3  # communication step [s]
DURATION = 2.0  # simulated [s], one period of the 0.5 Hz input


def _export(config, out):
    assert main(["export-fmu", str(config), "--out", str(out), "--native"]) == 0
    return out


@pytest.fixture(scope="module")
def native_fmu(tmp_path_factory):
    return _export(CONFIG, tmp_path_factory.mktemp("native") / "acc.fmu")


def _slave(fmu, name="native"):
    md = fmpy.read_model_description(str(fmu))
    slave = FMU2Slave(
        guid=md.guid,
        unzipDirectory=fmpy.extract(str(fmu)),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, {v.name: v.valueReference for v in md.modelVariables}


def test_native_fmu_is_a_valid_fmu_without_python(native_fmu):
    """fmpy's validation finds nothing; the archive holds the binary and its C source, no
    Python; the variables are the Python FMU's (tests/test_fmu.py)."""
    assert validate_fmu(str(native_fmu)) == []
    md = fmpy.read_model_description(str(native_fmu))
    assert md.coSimulation.needsExecutionTool is False
    names = zipfile.ZipFile(native_fmu).namelist()
    assert "binaries/linux64/JaxaccAccumulator.so" in names
    assert "sources/JaxaccAccumulator.c" in names and not any(n.endswith(".py") for n in names)
    causality = {v.name: v.causality for v in md.modelVariables}
    assert causality == {
        "p_line": "input",
        "T_amb": "input",
        **{n: "output" for n in ("p_hyd", "q", "x", "v", "p_gas", "T_gas", "F_friction")},
    }


def test_native_step_is_the_python_fmus_step(native_fmu):
    """The native FMU and `Stepper` (the Python FMU's step, compiled by XLA) agree to
    round-off over 500 steps of a changing line pressure: the C is the same program."""
    cfg = jaxacc.load_config(CONFIG)
    stepper = Stepper(cfg)
    slave, vr = _slave(native_fmu)
    names = ["p_hyd", "q", "x", "v", "p_gas", "T_gas", "F_friction"]
    refs = [vr[n] for n in names]
    worst = 0.0
    for k in range(500):
        u = 6e6 + 1e6 * math.sin(math.pi * k * STEP) + 2e5 * (k % 7 == 0)
        stepper.u = u
        slave.setReal([vr["p_line"]], [u])
        assert stepper.step(k * STEP, STEP)
        slave.doStep(currentCommunicationPoint=k * STEP, communicationStepSize=STEP)
        got = np.array(slave.getReal(refs))
        want = np.array(stepper.output_values())
        worst = max(worst, float(np.max(np.abs(got - want) / (np.abs(want) + 1e-12))))
    slave.terminate()
    slave.freeInstance()
    print(f"native vs Stepper: largest relative difference {worst:.2e}")
    assert worst < 1e-9


def test_native_fmu_in_fmpy_matches_simulate(native_fmu, simulate_jit):
    """As the Python FMU's test (tests/test_fmu.py): fmpy's own master with the config's
    p_line(t), p_hyd and p_gas within 2e-3 of the maximum pressure of simulate."""
    cfg = jaxacc.load_config(CONFIG)
    res = fmpy_run(native_fmu, cfg, DURATION, STEP, ["p_hyd", "p_gas", "x"])
    sol = simulate_jit(cfg.model, cfg.params, cfg.settings)
    every = int(round(1.0 / (cfg.settings.sample_rate * STEP)))
    p_max = float(np.max(sol.states["p_hyd"]))
    for name, ref in (("p_hyd", sol.states["p_hyd"]), ("p_gas", sol.outputs["p_gas"])):
        err = np.max(np.abs(res[name][::every] - np.asarray(ref)))
        print(f"{name}: max |native FMU - simulate| = {err / p_max:.3g} of max p_hyd")
        assert err < 2e-3 * p_max, (name, err, p_max)
    assert np.ptp(res["p_hyd"]) > 1e6


def test_native_step_costs_microseconds(native_fmu):
    """fmi2DoStep called straight from ctypes, the input changing every step: the median
    thread CPU per step is well under the 0.1 ms of a 10x-real-time 1 ms co-simulation
    (measured 5.7-7.8 us median, experiments/bench_fmu.py --native; a loose 50 us bound for a
    loaded machine)."""
    slave, vr = _slave(native_fmu, "timed")
    lib = slave.dll
    do_step, set_real = lib.fmi2DoStep, lib.fmi2SetReal
    ref = (ctypes.c_uint * 1)(vr["p_line"])
    value = (ctypes.c_double * 1)()
    times = []
    for k in range(2000):
        value[0] = 6e6 + 1e6 * math.sin(math.pi * k * STEP)
        set_real(slave.component, ref, 1, value)
        c = time.thread_time_ns()
        status = do_step(slave.component, ctypes.c_double(k * STEP), ctypes.c_double(STEP), 1)
        times.append(time.thread_time_ns() - c)
        assert status == 0
    us = np.array(times) / 1e3
    print(f"native doStep: median {np.median(us):.1f} us, p99 {np.percentile(us, 99):.1f} us")
    assert np.median(us) < 50


def test_native_fmu_reports_a_stop_impact_and_recovers(tmp_path):
    """As `Stepper`'s test (tests/test_fmu.py): -3 L/s drives the piston of
    configs/piston_100mm.toml into the fluid-end stop; doStep then returns fmi2Discard (which
    fmpy raises) with the state kept at the last successful time, and the steps go on once
    +3 L/s flows in."""
    fmu = _export(CONFIGS / "piston_100mm.toml", tmp_path / "flow.fmu")
    slave, vr = _slave(fmu)
    assert "q" not in [n for n, r in vr.items() if r >= 2]  # q is the input
    stroke = float(jaxacc.load_config(CONFIGS / "piston_100mm.toml").params.geometry.stroke)
    taken, t = [], 0.0
    for q, n in ((-3e-3, 300), (3e-3, 150)):
        slave.setReal([vr["q"]], [q])
        for _ in range(n):
            try:
                slave.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
                taken.append(True)
                t += STEP
                assert slave.getReal([vr["x"]])[0] >= -1e-6 * stroke
            except FMICallException as e:
                assert e.status == fmi2Discard
                assert slave.getRealStatus(fmi2LastSuccessfulTime) == t
                taken.append(False)
    assert not all(taken[:300]) and all(taken[-100:])


def test_native_step_sizes(native_fmu):
    """A first step of size 0 gives the outputs at the initial state (as `Stepper`: one
    internal step of length 0), and a negative step size is refused with fmi2Error."""
    slave, vr = _slave(native_fmu, "sizes")
    before = slave.getReal([vr["p_hyd"], vr["x"]])
    slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.0)
    assert slave.getReal([vr["p_hyd"], vr["x"]]) == before and before[0] > 1e6
    with pytest.raises(FMICallException) as e:
        slave.doStep(currentCommunicationPoint=0.0, communicationStepSize=-STEP)
    assert e.value.status == fmi2Error


def test_native_export_without_a_compiler_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("CC", "no-such-cc")
    out = tmp_path / "x.fmu"
    assert main(["export-fmu", str(CONFIG), "--out", str(out), "--native"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "C compiler" in err and "no-such-cc" in err
    assert not out.exists()
