"""Monte Carlo: draws, quantile sketch vs numpy, files, chunk-size / resume / device invariance,
failed samples, local sensitivities vs finite differences."""

import csv
import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, short

import jaxacc
from jaxacc.studies import montecarlo, sampling
from jaxacc.studies.batch import TRACKED, Batch
from jaxacc.studies.montecarlo import BINS, QuantileSketch, spearman

N, SEED, BLOCK = 12, 3, 4
FILES = ("samples.csv", "bands.csv")


@pytest.fixture(scope="session")
def mc_config(config_100mm):
    settings = short(config_100mm, 3.0, 20.0, max_steps=2000)
    return dataclasses.replace(config_100mm, settings=settings)


def _run(cfg, out, **kw):
    kw = dict(seed=SEED, chunk=8, block=BLOCK, progress=False, sensitivity=False, plots=False) | kw
    return montecarlo.run(cfg, N, out=out, **kw)


def _read(out):
    return {f: (Path(out) / f).read_bytes() for f in FILES}


@pytest.fixture(scope="module")
def reference(mc_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("mc_ref")
    res = _run(mc_config, out, sensitivity=True, plots=True)
    return out, res


# --- draws -------------------------------------------------------------------------------------
def test_draw_depends_only_on_seed_and_index(mc_config):
    _, a = sampling.sample(mc_config.params, mc_config.uncertainty, 5, seed=7)
    _, b = sampling.sample(mc_config.params, mc_config.uncertainty, 1500, seed=7)
    _, c = sampling.sample(mc_config.params, mc_config.uncertainty, 5, seed=8)
    assert np.array_equal(a, b[:5]) and not np.array_equal(a, c)


def test_distributions_match_their_definitions(mc_config):
    unc = {
        "friction.coulomb": dict(dist="normal", std=15.0),
        "gas.thermal_time_constant": dict(dist="lognormal", sigma=0.3),
        "geometry.piston_mass": dict(dist="uniform", low=1.8, high=2.2),
    }
    n = 20000
    keys, rows = sampling.sample(mc_config.params, unc, n, seed=0)
    se = 1 / np.sqrt(n)
    c, tau, m = rows.T
    assert abs(c.mean() - 150.0) < 4 * 15 * se and abs(c.std() / 15.0 - 1) < 4 * se * 0.71 * 2
    lt = np.log(tau / 10.0)  # nominal is the median
    assert abs(lt.mean()) < 4 * 0.3 * se and abs(lt.std() / 0.3 - 1) < 4 * se
    assert m.min() >= 1.8 and m.max() < 2.2 and abs(m.mean() - 2.0) < 4 * (0.4 / np.sqrt(12)) * se


# --- quantile sketch ---------------------------------------------------------------------------
def test_sketch_quantiles_against_numpy():
    rng = np.random.default_rng(0)
    n_t, n = 7, 301
    data = {k: rng.normal(size=(n, n_t)) * (1 + np.arange(n_t)) for k in TRACKED}
    data["x"][-5:] *= 10  # far outliers beyond the pilot grid
    sk = QuantileSketch.from_pilot({k: v[:64] for k, v in data.items()})
    for lo in range(0, n, 50):  # chunks of any size: counts just add up
        sk.add({k: v[lo : lo + 50] for k, v in data.items()})
    q = sk.quantiles()
    for v, k in enumerate(TRACKED):
        ref = np.quantile(data[k], montecarlo.QUANTILES, axis=0)
        half_bin = 0.5 * (sk.hi[v] - sk.lo[v]) / BINS
        assert np.all(np.abs(q[:, v] - ref) <= half_bin + 1e-12), k


# --- the command's files -----------------------------------------------------------------------
def test_files_complete_and_finite(reference, mc_config):
    out, res = reference
    assert res["complete"] and res["n_ok"] == N and res["n_failed"] == 0
    for name in ("samples.csv", "bands.csv", "sensitivity.csv", "bands.png", "metrics.png"):
        assert (out / name).is_file(), name
    for name in ("samples.csv", "bands.csv", "sensitivity.csv"):
        assert "nan" not in (out / name).read_text().lower(), name
    bands = np.genfromtxt(out / "bands.csv", delimiter=",", names=True)
    assert len(bands) == mc_config.settings.n_samples and np.all(bands["n_samples"] == N)
    assert np.all(bands["p_gas_q05"] <= bands["p_gas_q50"])
    assert np.all(bands["p_gas_q50"] <= bands["p_gas_q95"])


def test_bands_against_numpy_on_the_trajectories(reference, mc_config):
    """The same rows through the engine, trajectories kept: numpy's quantiles of them agree with
    bands.csv within the sketch's stated bound (half a bin of the pilot grid)."""
    out, _ = reference
    keys, rows = sampling.sample(mc_config.params, mc_config.uncertainty, N, SEED)
    res = Batch(
        mc_config.model,
        mc_config.params,
        mc_config.settings,
        keys,
        block=BLOCK,
        chunk=8,
        trajectories=TRACKED,
    ).run(rows)
    bands = np.genfromtxt(out / "bands.csv", delimiter=",", names=True)
    for k in TRACKED:
        tr = res["traj"][k]
        ref = np.quantile(tr, montecarlo.QUANTILES, axis=0)
        span = tr.max(axis=0) - tr.min(axis=0)  # pilot = all N samples here (N < PILOT)
        bound = span / BINS + 1e-9 * np.abs(ref).max()
        for j, q in enumerate(("q05", "q50", "q95")):
            assert np.all(np.abs(bands[f"{k}_{q}"] - ref[j]) <= bound), (k, q)


def test_chunk_size_does_not_change_the_files(reference, mc_config, tmp_path):
    _run(mc_config, tmp_path, chunk=4)
    assert _read(tmp_path) == _read(reference[0])


def test_resume_after_interruption(reference, mc_config, tmp_path):
    res = _run(mc_config, tmp_path, chunk=4, max_chunks=2)  # "killed" after 8 of 12 samples
    assert not res["complete"] and not (tmp_path / "samples.csv").exists()
    with pytest.raises(jaxacc.ConfigError, match="different run"):
        _run(mc_config, tmp_path, chunk=4, resume=True, seed=SEED + 1)
    _run(mc_config, tmp_path, chunk=4, resume=True)
    assert _read(tmp_path) == _read(reference[0])


def test_two_devices_give_the_same_files(reference, tmp_path):
    script = f"""
from jaxacc.setup import configure_process
configure_process()
import dataclasses, sys, jax
sys.path.insert(0, {str(ROOT / "tests")!r})
from helpers import short
import jaxacc
from jaxacc.studies import montecarlo
assert len(jax.local_devices()) == 2
cfg = jaxacc.load_config({str(ROOT / "configs" / "piston_100mm.toml")!r})
cfg = dataclasses.replace(cfg, settings=short(cfg, 3.0, 20.0, max_steps=2000))
montecarlo.run(cfg, {N}, seed={SEED}, out={str(tmp_path)!r}, chunk=8, block={BLOCK},
               progress=False, sensitivity=False, plots=False)
"""
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=ROOT, timeout=300)
    assert _read(tmp_path) == _read(reference[0])


def test_failed_samples_are_reported_not_hidden(mc_config, tmp_path):
    unc = dict(mc_config.uncertainty)
    unc["friction.coulomb"] = dict(dist="normal", std=300.0)  # many draws below zero
    cfg = dataclasses.replace(mc_config, uncertainty=unc)
    res = _run(cfg, tmp_path)
    with (tmp_path / "samples.csv").open() as f:
        rows = list(csv.DictReader(f))
    bad = [r for r in rows if int(r["status"]) == montecarlo.INVALID]
    assert res["n_failed"] == len(bad) > 0 and res["n_ok"] == N - len(bad)
    for r in bad:
        assert r["cause"].startswith("invalid draw: friction.coulomb")
        assert float(r["friction.coulomb"]) <= 0 and r["p_gas_max"] == ""
    good = [r for r in rows if r["cause"] == "ok"]
    assert len(good) == N - len(bad) and all(float(r["p_gas_max"]) > 0 for r in good)
    text = (tmp_path / "samples.csv").read_text()
    assert "nan" not in text.lower()
    bands = np.genfromtxt(tmp_path / "bands.csv", delimiter=",", names=True)
    assert np.all(bands["n_samples"] == N - len(bad))


def test_sensitivities_against_finite_differences(reference, mc_config):
    """Forward-mode derivatives in sensitivity.csv vs central differences through the engine;
    and the rank correlation sees that p_gas_min is monotone in the precharge."""
    out, _ = reference
    sens = np.genfromtxt(
        out / "sensitivity.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"
    )
    keys = tuple(mc_config.uncertainty)
    j = keys.index("gas.precharge_pressure")
    nominal = np.array([float(jaxacc.parameters.get(mc_config.params, k)) for k in keys])
    h = 1e4  # [Pa], 0.2 % of the precharge
    rows = np.stack([nominal, nominal, nominal, nominal])
    rows[0, j] += h
    rows[1, j] -= h
    res = Batch(
        mc_config.model,
        mc_config.params,
        mc_config.settings,
        keys,
        block=BLOCK,
        chunk=8,
        trajectories=TRACKED,
    ).run(rows)
    for metric in ("p_gas_min", "p_hyd_max", "energy_stored"):
        fd = (res["metrics"][metric][0] - res["metrics"][metric][1]) / (2 * h)
        row = sens[(sens["metric"] == metric) & (sens["key"] == "gas.precharge_pressure")]
        assert float(row["derivative"][0]) == pytest.approx(fd, rel=1e-2), metric
    row = sens[(sens["metric"] == "p_gas_min") & (sens["key"] == "gas.precharge_pressure")]
    assert float(row["spearman"][0]) == pytest.approx(1.0)


def test_the_sensitivities_are_computed_in_the_background(
    reference, mc_config, monkeypatch, tmp_path
):
    """With a cache folder `start_sensitivities` prepares the program (traced here) and hands
    back a Future that a compile thread computes once it is compiled, with the derivatives the
    study wrote (`reference`, the session's cache); without one it prepares nothing and
    returns None (they are computed when written)."""
    import threading

    from jaxacc.solve import compiled
    from jaxacc.studies import sensitivity

    monkeypatch.setattr(compiled, "_folder", lambda: tmp_path)  # nothing compiled or loaded
    monkeypatch.setattr(compiled, "_LOADED", {})
    monkeypatch.setattr(compiled, "_PENDING", {})
    ran_in = []
    direct = sensitivity.local_sensitivities

    def recorded(cfg, k):
        ran_in.append(threading.current_thread().name)
        return direct(cfg, k)

    monkeypatch.setattr(sensitivity, "local_sensitivities", recorded)
    pending = []  # prepared programs when the run is queued (a second compile thread, where
    queue = sensitivity.in_background  # there is one, may start it at once and take it)
    monkeypatch.setattr(
        sensitivity, "in_background", lambda *a: pending.append(len(compiled._PENDING)) or queue(*a)
    )
    keys = tuple(mc_config.uncertainty)
    started = sensitivity.start_sensitivities(mc_config, keys)
    assert started is not None and pending == [1]  # prepared: compiling
    x0, val, jac, status = started.result(timeout=900)
    assert len(ran_in) == 1 and ran_in[0].startswith("jaxacc-compile"), ran_in
    assert status == 0 and len(compiled._LOADED) == 1
    out, _ = reference
    written = np.genfromtxt(
        out / "sensitivity.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"
    )
    for row in written:
        got = jac[str(row["metric"])][keys.index(str(row["key"]))]
        if np.isfinite(row["derivative"]):  # %.10g in the file
            assert got == pytest.approx(float(row["derivative"]), rel=1e-9, abs=1e-300)
    monkeypatch.setattr(compiled, "_folder", lambda: None)
    assert sensitivity.start_sensitivities(mc_config, keys) is None


def test_draws_breaking_a_config_rule_are_invalid_and_not_in_the_bands(mc_config, tmp_path):
    """A bad-input case: a uniform dead volume 1e-4..3e-3 m^3 (gas volume 2e-3) reported 16 of
    16 samples ok. Every draw at or above the gas volume is now invalid with the config's
    message, every other draw is simulated, and the bands count only successful samples."""
    unc = {"geometry.gas_dead_volume": dict(dist="uniform", low=1e-4, high=3e-3)}
    cfg = dataclasses.replace(mc_config, uncertainty=unc)
    res = _run(cfg, tmp_path)
    with (tmp_path / "samples.csv").open() as f:
        rows = list(csv.DictReader(f))
    dead = np.array([float(r["geometry.gas_dead_volume"]) for r in rows])
    invalid = np.array([int(r["status"]) == montecarlo.INVALID for r in rows])
    assert np.array_equal(invalid, dead >= 2.0e-3) and 0 < invalid.sum() < N
    for r in np.array(rows)[invalid]:
        assert r["cause"].startswith("invalid draw: geometry.gas_dead_volume (")
        assert r["cause"].endswith(
            "must be smaller than geometry.gas_volume (0.002): it leaves no stroke"
        )
        assert r["p_hyd_max"] == "" and r["steps"] == "0"
    n_ok = sum(r["cause"] == "ok" for r in rows)
    assert res["n_ok"] == n_ok and res["n_failed"] == N - n_ok
    bands = np.genfromtxt(tmp_path / "bands.csv", delimiter=",", names=True)
    assert np.all(bands["n_samples"] == n_ok)


# --- rank correlations -------------------------------------------------------------------------
def _ranks(v):
    """Average ranks from the definition (1-based; ties share the mean of their places)."""
    return np.array([np.sum(v < x) + (np.sum(v == x) + 1) / 2 for x in v])


def test_spearman_ties_take_their_average_rank():
    # average ranks [1.5, 1.5, 3] and [2, 1, 3]: Pearson sqrt(3)/2 (ordinal ranks gave 0.5)
    assert spearman([1.0, 1.0, 2.0], [2.0, 1.0, 3.0]) == pytest.approx(np.sqrt(3) / 2, rel=1e-14)
    assert spearman([2.0, 1.0, 3.0], [1.0, 1.0, 2.0]) == pytest.approx(np.sqrt(3) / 2, rel=1e-14)
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 4, 40).astype(float), rng.integers(0, 5, 40).astype(float)
    expected = np.corrcoef(_ranks(a), _ranks(b))[0, 1]
    assert spearman(a, b) == pytest.approx(expected, rel=1e-12)
    assert spearman(a, 3.0 * a + 1.0) == pytest.approx(1.0, rel=1e-14)  # monotone, many ties
    assert spearman(a, np.ones(40)) is None and spearman([1.0], [2.0]) is None
    assert spearman([1.0, np.nan, 3.0], [1.0, 2.0, 3.0]) is None  # never a NaN cell


def test_an_undefined_rank_correlation_is_an_empty_cell_with_its_cause(
    mc_config, tmp_path, monkeypatch
):
    """A metric constant over the samples has no rank correlation: the cell stays empty with
    the cause, never a made-up 0."""
    from jaxacc.solve import Status
    from jaxacc.solve import metrics as M
    from jaxacc.studies import sensitivity

    names, keys = M.names(mc_config.model), ["gas.precharge_pressure"]
    fake = (np.array([4.5e6]), {n: 1.0 for n in names}, {n: [2.0] for n in names}, Status.OK)
    monkeypatch.setattr(sensitivity, "local_sensitivities", lambda cfg, k: fake)
    rows = np.linspace(4e6, 5e6, 6)[:, None]
    metrics = np.column_stack([rows[:, 0] * (i + 1) for i in range(len(names))])
    metrics[:, 0] = 7.0  # the first metric constant
    path = sensitivity.write(tmp_path / "sensitivity.csv", mc_config, keys, rows, metrics)
    with open(path, newline="") as f:
        table = {r["metric"]: r for r in csv.DictReader(f)}
    assert table[names[0]]["spearman"] == "" and "undefined" in table[names[0]]["cause"]
    assert float(table[names[1]]["spearman"]) == pytest.approx(1.0) and not table[names[1]]["cause"]
