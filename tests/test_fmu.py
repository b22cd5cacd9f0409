"""`jaxacc export-fmu`: an FMI 2.0 co-simulation FMU, run in fmpy (a real FMI master) and
compared with `jaxacc.simulate` on the same input."""

import time

import numpy as np
import pytest
from helpers import CONFIGS, DATA

import jaxacc
from jaxacc.apps.cli import main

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
    signal = np.array(
        [(ti, float(cfg.params.input(ti)), 293.15) for ti in t],
        dtype=[("time", float), ("p_line", float), ("T_amb", float)],
    )
    start = time.process_time()
    res = fmpy.simulate_fmu(
        str(fmu),
        stop_time=DURATION,
        step_size=STEP,
        output_interval=STEP,
        input=signal,
        output=["p_hyd", "p_gas", "x", "q", "T_gas"],
    )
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
