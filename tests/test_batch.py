"""The batched engine: batched results equal one-by-one `simulate`; layout and key checks.

Chunk-size and device-count invariance of the engine are shown end to end, on the files, in
test_montecarlo.py (same engine, same compiled block).
"""

import dataclasses

import jax
import numpy as np
import pytest
from helpers import short

import jaxacc
from jaxacc.physics import parameters
from jaxacc.solve import metrics as M
from jaxacc.studies import sampling
from jaxacc.studies.batch import TRACKED, Batch, cartesian

N = 6


@pytest.fixture(scope="session")
def mc_config(config_100mm):
    """The 100 mm config over 3 s at 20 Hz (shared with test_montecarlo: same compiled block)."""
    settings = short(config_100mm, 3.0, 20.0, max_steps=2000)
    return dataclasses.replace(config_100mm, settings=settings)


def _engine(cfg, keys):
    """Blocks of 4, chunks of 8, the tracked trajectories (one compiled block for the file)."""
    return Batch(cfg.model, cfg.params, cfg.settings, keys, block=4, chunk=8, trajectories=TRACKED)


@pytest.fixture(scope="module")
def batched(mc_config):
    keys, rows = sampling.sample(mc_config.params, mc_config.uncertainty, N, seed=1)
    return keys, rows, _engine(mc_config, keys).run(rows)


def test_batched_equals_one_by_one(mc_config, batched, simulate_jit):
    keys, rows, res = batched
    assert res["status"].shape == (N,) and res["traj"]["p_hyd"].shape == (N, 61)
    for i in range(N):
        p = parameters.set_many(mc_config.params, dict(zip(keys, rows[i], strict=True)))
        sol = simulate_jit(mc_config.model, p, mc_config.settings)
        assert int(sol.status) == int(res["status"][i]) == 0
        ref = M.design_metrics(mc_config.model, p, sol)
        for name in M.NAMES:
            # members of one vmap share its loops: agreement to the solver tolerance (rtol 1e-6),
            # not bit for bit; energies are differences of integrals, hence the absolute part
            np.testing.assert_allclose(
                res["metrics"][name][i],
                float(ref[name]),
                rtol=2e-5,
                atol=1e-3 if name != "cycle_efficiency" else 1e-9,
                err_msg=name,
            )
        for name in TRACKED:
            one = sol.series(name)
            np.testing.assert_allclose(res["traj"][name][i], np.asarray(one), rtol=2e-5)


def test_draws_reach_the_simulation(batched):
    """Rows really change the runs: p_gas_min (at x0, from the precharge) follows the sampled
    precharge (gas mass from the BWR precharge solve, isothermal start, fixed x0)."""
    keys, rows, res = batched
    j = keys.index("gas.precharge_pressure")
    order = np.argsort(rows[:, j])
    assert np.all(np.diff(res["metrics"]["p_gas_min"][order]) > 0)


def test_bad_key_is_a_config_error(mc_config):
    with pytest.raises(jaxacc.ConfigError, match="friction.colomb"):
        Batch(mc_config.model, mc_config.params, mc_config.settings, ("friction.colomb",))


def test_cartesian_order_and_padding(mc_config):
    keys, rows = cartesian({"a.b": [1.0, 2.0], "c.d": [10.0, 20.0, 30.0]})
    assert keys == ("a.b", "c.d") and rows.shape == (6, 2)
    assert rows[:3, 0].tolist() == [1.0] * 3 and rows[:3, 1].tolist() == [10.0, 20.0, 30.0]
    eng = Batch(
        mc_config.model,
        mc_config.params,
        mc_config.settings,
        ("friction.coulomb",),
        block=4,
        chunk=5,
    )
    assert eng.chunk == 8 and eng.devices == jax.local_devices()
    padded = eng.padded(np.arange(5.0))
    assert padded[:, 0].tolist() == [0, 1, 2, 3, 4, 4, 4, 4]


def test_a_short_chunk_pads_itself_and_matches_the_run(mc_config, batched):
    """`run_chunk` takes the rows of one chunk as they are: the last, short one (rows 4:6 of 6,
    half a block) comes back with exactly its rows, the same bits as in the whole run."""
    keys, rows, res = batched
    eng = _engine(mc_config, keys)
    part = eng.run_chunk(rows[4:6])
    assert part["status"].shape == (2,) and part["traj"]["p_hyd"].shape == (2, 61)
    for name in M.NAMES:
        np.testing.assert_array_equal(part["metrics"][name], res["metrics"][name][4:6])
    np.testing.assert_array_equal(part["traj"]["p_gas"], res["traj"]["p_gas"][4:6])
    with pytest.raises(ValueError, match="1 to 8 rows"):
        eng.run_chunk(rows[:0])
