"""Shared test set-up: float64, the persistent compilation cache, configs and compiled solves.

Compiled functions are session fixtures so that each shape of solve compiles once per run.
"""

import os
from pathlib import Path

os.environ.setdefault("JAXACC_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".jax-cache"))

# What the `jaxacc` command does at start-up, before equinox is imported (importing jaxacc sets
# nothing): EQX_ON_ERROR=nan, so that compiled solves can enter the persistent compilation cache,
# float64 and the cache itself (see jaxacc/setup.py).
from jaxacc.setup import configure_process

configure_process()

import equinox as eqx  # noqa: E402
import pytest  # noqa: E402
from helpers import CONFIGS, REFERENCE_CASES, RUNS, TRUTH, short  # noqa: E402

import jaxacc  # noqa: E402


@pytest.fixture(scope="session")
def simulate_jit():
    """`jaxacc.simulate` under one `eqx.filter_jit` shared by every test."""
    return eqx.filter_jit(jaxacc.simulate)


@pytest.fixture(scope="session")
def config_100mm():
    return jaxacc.load_config(CONFIGS / "piston_100mm.toml")


@pytest.fixture(scope="session")
def cycle_100mm(simulate_jit, config_100mm):
    """configs/piston_100mm.toml over one period of its input (31.25 s) at its shipped
    tolerance: `(config, settings, solution)`."""
    settings = short(config_100mm, 31.25)
    return config_100mm, settings, simulate_jit(config_100mm.model, config_100mm.params, settings)


@pytest.fixture(scope="session")
def reference_case(simulate_jit):
    """`reference_case(name) -> (config, solution, reference columns)` for the cases in
    tests/data/reference_cases, each solved once per session at the case's own settings."""
    import numpy as np

    solved = {}

    def solve(name):
        if name not in solved:
            cfg = jaxacc.load_config(REFERENCE_CASES / f"{name}.toml")
            sol = simulate_jit(cfg.model, cfg.params, cfg.settings)
            csv = REFERENCE_CASES / f"{name}.csv"
            with csv.open() as f:
                header = f.readline().strip().split(",")
            data = np.genfromtxt(csv, delimiter=",", skip_header=1)  # p_line is 'nan' for flow
            ref = {c: data[:, i] for i, c in enumerate(header)}
            solved[name] = (cfg, sol, ref)
        return solved[name]

    return solve


@pytest.fixture(scope="session")
def truth_cfg(config_100mm):
    """configs/piston_100mm.toml with the identification truth of tests/helpers.py (tau = 2 s)."""
    import dataclasses

    from jaxacc.physics import parameters as P

    return dataclasses.replace(config_100mm, params=P.set_many(config_100mm.params, TRUTH))


@pytest.fixture(scope="session")
def rig_truth(truth_cfg):
    """Noise-free rig runs of `truth_cfg` (`helpers.RUNS`, 0.5 Hz sine, 250 Hz), simulated once
    per session; `helpers.rig_problem` draws the sensor noise."""
    from jaxacc.studies import rig

    return {r: rig.truth(truth_cfg, r, d, frequency=0.5) for r, d in RUNS.items()}


@pytest.fixture
def solved(monkeypatch, cycle_100mm):
    """`jaxacc simulate` with its solver replaced by the solution of `cycle_100mm`; returns a
    list that a test may fill with a callable run before the solution is handed back."""
    from jaxacc.solve import compiled

    _, _, sol = cycle_100mm
    before = []

    def fake(model, params, settings, **kwargs):  # the CLI's `announce`, `meanwhile`: unused
        for f in before:
            f()
        return sol

    monkeypatch.setattr(compiled, "simulate_cached", fake)
    return before
