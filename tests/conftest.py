"""Shared test set-up: float64, the persistent compilation cache, configs and compiled solves.

Compiled functions are session fixtures so that each shape of solve compiles once per run.
"""

import os
from pathlib import Path

os.environ.setdefault("JAXACC_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".jax-cache"))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import pytest  # noqa: E402

import jaxacc  # noqa: E402  (switches float64 on)

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SHARED = ROOT.parent / "shared"
REFERENCE_CASES = SHARED / "reference" / "cases"


@pytest.fixture(scope="session")
def simulate_jit():
    """`jaxacc.simulate` under one `eqx.filter_jit` shared by every test."""
    return eqx.filter_jit(jaxacc.simulate)


@pytest.fixture(scope="session")
def config_100mm():
    return jaxacc.load_config(CONFIGS / "piston_100mm.toml")


def short(cfg, duration, sample_rate=None, **settings):
    """A copy of `cfg.settings` with a shorter horizon (and any other solver settings)."""
    s = cfg.settings
    kw = dict(duration=duration, sample_rate=sample_rate or s.sample_rate, solver=s.solver,
              rtol=s.rtol, atol=s.atol, max_steps=s.max_steps)
    kw.update(settings)
    return jaxacc.Settings(**kw)
