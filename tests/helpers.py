"""Helpers shared by the tests: paths, shortened settings, edited configs, bad-input tables.

Everything a test reads lies inside the repository (`tests/data/`): a clone has nothing beside it.
"""

from pathlib import Path

import jaxacc

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
DATA = Path(__file__).resolve().parent / "data"
# Configs with solutions by an independent implementation of the specification, at a tight
# tolerance (copied from the project's shared reference folder).
REFERENCE_CASES = DATA / "reference_cases"


def pythonfmu_linux_wrapper():
    """pythonfmu's own Linux wrapper binary as pythonfmu ships it (an exported FMU's
    `binaries/linux64/<model>.so` is a copy, with `jaxacc.apps.fmu_binary`'s one byte changed)."""
    from importlib.resources import files

    wrapper = files("pythonfmu") / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"
    return wrapper.read_bytes()


def c_library(folder, source, name="lib"):
    """The C `source` compiled by `jaxacc.apps.fmu_native.compile_shared` into a shared library
    in `folder`, loaded (ctypes), or the test skipped where there is no C compiler."""
    import ctypes
    import os
    import shutil

    import pytest

    from jaxacc.apps.fmu_native import compile_shared

    if shutil.which(os.environ.get("CC", "cc").split()[0]) is None:
        pytest.skip("no C compiler (cc, or $CC)")
    c_file = Path(folder) / f"{name}.c"
    c_file.write_text(source)
    library = Path(folder) / f"{name}.so"
    compile_shared(c_file, library)
    return ctypes.CDLL(str(library))


def c_call(function, values, n_out):
    """Call a generated `int f(const double *in, double *out)` (`jaxacc.apps.codegen`) on the
    float64 `values`; its `n_out` outputs."""
    import ctypes

    import numpy as np

    x = np.ascontiguousarray(values, dtype=np.float64)
    out = np.zeros(n_out)
    function(x.ctypes.data_as(ctypes.c_void_p), out.ctypes.data_as(ctypes.c_void_p))
    return out


def fmpy_run(fmu, cfg, duration, step, outputs):
    """fmpy's own master on the FMU at `fmu` for `duration` [s] at communication step `step`,
    the config's line pressure sampled at each communication point (held over the step) and a
    constant T_amb of 293.15 K; fmpy's result (named columns)."""
    import fmpy
    import numpy as np

    t = np.arange(0.0, duration + step / 2, step)
    signal = np.array(
        [(ti, float(cfg.params.input(ti)), 293.15) for ti in t],
        dtype=[("time", float), ("p_line", float), ("T_amb", float)],
    )
    return fmpy.simulate_fmu(
        str(fmu),
        stop_time=duration,
        step_size=step,
        output_interval=step,
        input=signal,
        output=list(outputs),
    )


def short(cfg, duration, sample_rate=None, **settings):
    """A copy of `cfg.settings` with a shorter horizon (and any other solver settings)."""
    s = cfg.settings
    kw = dict(
        duration=duration,
        sample_rate=sample_rate or s.sample_rate,
        solver=s.solver,
        rtol=s.rtol,
        atol=s.atol,
        max_steps=s.max_steps,
    )
    kw.update(settings)
    return jaxacc.Settings(**kw)


def config_with(path, **tables):
    """The config at `path` with some of its tables changed, validated by `jaxacc.io.config`.

    `config_with(p, gas={"thermal_time_constant": 1e-3}, input={...})`: each keyword is a table
    whose keys are merged into the file's (a value of None deletes the key); the `input` table is
    replaced whole (its keys depend on its kind).
    """
    import tomllib

    from jaxacc.io.config import from_dict

    path = Path(path)
    raw = tomllib.loads(path.read_text())
    for name, table in tables.items():
        merged = {} if name == "input" else dict(raw.get(name, {}))
        merged.update(table)
        raw[name] = {k: v for k, v in merged.items() if v is not None}
    return from_dict(raw, path.parent, path)


BASE_TEXT = (CONFIGS / "piston_100mm.toml").read_text()

# (replace this line of piston_100mm.toml, by this, error must mention these words)
BAD_CONFIGS = {
    "unknown_key": (
        "piston_mass = 2.0",
        "piston_mass = 2.0\npiston_weight = 3.0",
        ("geometry.piston_weight", "unknown key"),
    ),
    "unknown_table": (
        "[ambient]",
        "[ambiant]\ntemperature = 1.0\n[ambient]",
        ("[ambiant]", "unknown table"),
    ),
    "missing_key": ("piston_mass = 2.0", "", ("geometry.piston_mass", "missing")),
    "wrong_type": ("coulomb = 150.0", 'coulomb = "150 N"', ("friction.coulomb", "number")),
    "negative": (
        "bulk_modulus = 1.5e9",
        "bulk_modulus = -1.5e9",
        ("fluid.bulk_modulus", "must be > 0"),
    ),
    "nan": (
        "thermal_time_constant = 10.0",
        "thermal_time_constant = nan",
        ("gas.thermal_time_constant", "not finite"),
    ),
    "inf": ("density = 870.0", "density = inf", ("fluid.density", "not finite")),
    "no_stroke": (
        "gas_dead_volume = 1.0e-4",
        "gas_dead_volume = 2.0e-3",
        ("geometry.gas_dead_volume", "no stroke"),
    ),
    "bad_choice": ('model = "bwr"', 'model = "vdw"', ("gas.model", "'vdw'")),
    "bad_solver": ('solver = "Kvaerno5"', 'solver = "Tsit5"', ("simulation.solver", "implicit")),
    # nonsense that used to run "ok"
    "rtol_ten": ("rtol = 1.0e-6", "rtol = 10.0", ("simulation.rtol", "must be < 1")),
    "rtol_one": ("rtol = 1.0e-6", "rtol = 1.0", ("simulation.rtol", "must be < 1")),
    "ambient_1e5_K": (
        "\ntemperature = 293.15",
        "\ntemperature = 1.0e5",
        ("ambient.temperature", "must be <= 2000"),
    ),
    "precharge_below_triple_point": (
        "precharge_temperature = 293.15",
        "precharge_temperature = 20.0",
        ("gas.precharge_temperature", "must be >= 63.15"),
    ),
    "precharge_beyond_eos": (
        "precharge_pressure = 5.0e6",
        "precharge_pressure = 3.0e9",
        ("gas.precharge_pressure", "must be <= 2.2e+09"),
    ),
}


def write_config(tmp_path, old, new, name="bad.toml"):
    assert old in BASE_TEXT
    path = tmp_path / name
    path.write_text(BASE_TEXT.replace(old, new, 1))
    return path


CSV_INPUT = (
    'kind = "flow_sine"\namplitude = 1.0e-4\nfrequency = 0.032\noffset = 0.0',
    'kind = "csv"\npath = "input.csv"',
)
BAD_CSVS = {
    "gap": ("t,q\n0.0,0.0\n0.5,\n1.0,1e-4\n", ("row 3", "'q'")),
    "nan": ("t,q\n0.0,0.0\n0.5,nan\n1.0,1e-4\n", ("row 3", "'q'", "not finite")),
    "time_not_increasing": (
        "t,q\n0.0,0.0\n1.0,1e-4\n1.0,2e-4\n2.0,0\n",
        ("row 4", "'t'", "increasing"),
    ),
    "unknown_column": ("t,q_lpm\n0.0,0.0\n1.0,1.0\n", ("row 1", "q_lpm")),
}


# The short identification case of tests/test_fitting.py and tests/test_fit_diagnostics.py:
# configs/piston_100mm.toml with tau = 2 s as the truth, four free keys started a few % off.
FREE = ["friction.coulomb", "friction.static", "friction.viscous", "gas.thermal_time_constant"]
TRUTH = {
    "friction.coulomb": 150.0,
    "friction.static": 200.0,
    "friction.viscous": 400.0,
    "gas.thermal_time_constant": 2.0,
}
START = {
    "friction.coulomb": 145.0,
    "friction.static": 206.0,
    "friction.viscous": 380.0,
    "gas.thermal_time_constant": 2.1,
}
RUNS = {"sine": 2.0, "step": 4.0}  # run: duration [s]


def load_experiment(name):
    """The module of `experiments/<name>.py`, imported as `python experiments/<name>.py` would
    see it: its `from common import ...` gets `experiments/common.py` (registered once as
    `common`, since the tests do not run from `experiments/`)."""
    import importlib.util
    import sys

    def load(module_name):
        path = ROOT / "experiments" / f"{module_name}.py"
        spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    if "common" not in sys.modules:
        sys.modules["common"] = load("common")
    return load(name)


def rig_experiment(cfg, run, cols, seed):
    """The `Experiment` of the rig run `run` (noise-free columns `cols`, `rig.truth`) with its
    sensor noise drawn with `seed`, for the model and start values of `cfg`."""
    from jaxacc.io import measurements as data
    from jaxacc.studies import rig

    c = rig.add_noise(cols, run, seed)
    inp = "q" if "q" in c else "p_line"
    quantity = "flow" if inp == "q" else "pressure"
    m = data.Measurement(
        run, c["t"], quantity, c[inp], None, {k: c[k] for k in data.CHANNELS if k in c}
    )
    return data.experiment(cfg, m)


def started(truth_cfg, start=START):
    """`truth_cfg` with the FREE keys set to `start` (where a fit begins)."""
    import dataclasses

    from jaxacc.physics import parameters as P

    return dataclasses.replace(truth_cfg, params=P.set_many(truth_cfg.params, start))


def rig_problem(truth_cfg, rig_truth, seed, start=START):
    """The `fitting.loss.Problem` of the noisy rig runs `rig_truth` (`{run: noise-free
    columns}`, the conftest fixture) drawn with `seed`, fitted from `start` (the FREE keys)."""
    from fitting import loss

    cfg = started(truth_cfg, start)
    return loss.Problem([rig_experiment(cfg, run, c, seed) for run, c in rig_truth.items()], FREE)
