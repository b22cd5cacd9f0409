"""Identification (`fitting/`): recovery of known parameters from the virtual rig, uncertainty,
gradients against finite differences, bad data, TOML round trip, resume.

Data: the 100 mm config with tau = 2 s as the truth; the rig's 0.5 Hz sinusoidal flow run (2 s)
and a 1 MPa line-pressure step (4 s), 250 Hz, with the rig's sensor model. The fit starts 3-5 %
off the truth. Tolerances (measured errors over seeds 0-2: F_C <= 5.4 %, F_S <= 0.6 %,
F_v <= 8 %, tau <= 0.02 %): F_C, F_S and tau within 6 %, F_v (std ~6 % with 2 s of sliding)
within 12 %. The Gauss-Newton stds understate the scatter on this stick-slip data (the step run's
stick phases make the loss far from quadratic): mean (error/std)^2 was 7.5 over 12 values, so
the check asks only for the std to be right within a factor 4.
"""

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import FREE, START, TRUTH, rig_experiment, rig_problem, short, started

import jaxacc
from fitting import loss, optimize, uncertainty
from fitting.report import dumps_toml, fitted_config
from jaxacc.errors import ConfigError, DataError
from jaxacc.io import measurements as data
from jaxacc.studies import rig


def _problem(truth_cfg, rig_truth, seed, start=START):
    return rig_problem(truth_cfg, rig_truth, seed, start)


@pytest.fixture(scope="session")
def fits(truth_cfg, rig_truth):
    """Fits to three noise draws: (problem, result, std) each."""
    out = []
    for seed in range(3):
        pr = _problem(truth_cfg, rig_truth, seed)
        res = optimize.fit(pr, iterations=12, progress=False)
        _, std, _, _ = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
        out.append((pr, res, std[: len(FREE)]))
    return out


def test_recovers_known_parameters(fits):
    pr, res, std = fits[0]
    assert res["converged"]
    for k in FREE:
        err = res["values"][k] - TRUTH[k]
        tol = 0.12 if k == "friction.viscous" else 0.06
        assert abs(err) < tol * TRUTH[k], (k, res["values"][k])


def test_std_consistent_with_actual_error(fits):
    """Over the noise draws, the normalised errors (error / reported std) have a mean square of
    order one (loose: std right within a factor 4, see the module docstring)."""
    z = np.array(
        [
            [(res["values"][k] - TRUTH[k]) / s for k, s in zip(FREE, std, strict=True)]
            for _, res, std in fits
        ]
    )
    assert 1 / 16 < np.mean(z**2) < 16.0, z


def test_noise_estimate_matches_sensor(fits):
    pr = fits[0][0]
    sensors = rig.Sensors()
    for e in pr.experiments:
        for c in ("p_gas", "p_hyd"):
            assert e.sigma[c] == pytest.approx(sensors.pressure_noise, rel=0.15)


def test_compiled_functions_are_shared_and_hold_no_problem(fits, truth_cfg, rig_truth):
    """A new noise draw reuses the compiled Jacobian of the first (same structure: no new
    program, loaded or compiled), and no cache keeps a `Problem` (nor its data) alive."""
    import gc
    import weakref

    from jaxacc.solve import compiled

    def programs():  # exported programs when the cache folder is on, else filter_jit's cache
        if compiled._folder() is None:
            return loss._jacobian._cached._cache_size()
        return len(compiled._LOADED)

    size = programs()
    assert size > 0  # the fits compiled the Jacobian of this structure
    pr = _problem(truth_cfg, rig_truth, 3)
    (r, status), J = pr.jacobian(pr.u0())
    assert int(status) == 0 and np.all(np.isfinite(np.asarray(J)))
    assert programs() == size
    ref = weakref.ref(pr)
    del pr
    gc.collect()
    assert ref() is None


def test_the_fits_dense_output_is_well_inside_the_noise(fits):
    """At the config's rtol 1e-6 the fit samples the solver's own dense output
    (`loss.fit_settings`), not the projected one of `jaxacc.simulate`. At the fitted point the
    simulated channels of both differ by a small fraction of each channel's noise sigma (measured
    here: at most 1.2 %, x of the sine run; on the bench's rig cases at most 0.68 %), and the
    Gauss-Newton step that the difference would cause moves no fitted value by more than a small
    fraction of its std (measured: under 0.01 std). They do differ: two different programs."""
    pr, res, std = fits[0]
    assert pr._structure.groups[0].settings.dense_output == loss.FIT_DENSE_OUTPUT
    projected = loss.Problem(pr.experiments, FREE, dense_output="projected")
    sims = zip(pr.experiments, pr.simulated(res["u"]), projected.simulated(res["u"]), strict=True)
    for e, a, b in sims:
        worst = {c: float(np.max(np.abs(a[c] - b[c]))) / e.sigma[c] for c in e.channels}
        print(f"\n{e.name}: max |own - projected| / sigma {worst}")
        assert 0.0 < max(worst.values()) < 0.05, worst
    dr = projected.residuals(res["u"])[0] - pr.residuals(res["u"])[0]
    du = np.linalg.lstsq(np.asarray(res["J"]), dr, rcond=None)[0]
    shift = np.abs(du * pr.dx_du(res["u"]))[: len(FREE)] / std
    print(f"fitted values moved by {dict(zip(FREE, shift.round(4), strict=True))} std")
    assert np.all(shift < 0.05), shift


def test_the_fit_keeps_the_projection_where_its_own_dense_output_is_not_shown_accurate(
    truth_cfg,
):
    """Looser than rtol 1e-6 (Kvaerno5's cubic 10-100x less accurate), or where the config sets
    `dense_output` itself, the fit keeps the config's dense output; a Rosenbrock solver's own
    extension serves at any rtol."""
    s = truth_cfg.settings
    assert loss.fit_settings(s).dense_output == "hermite"
    loose = dataclasses.replace(s, rtol=1e-5)
    assert loss.fit_settings(loose).dense_output == "projected"
    assert loss.fit_settings(s, "projected").dense_output == "projected"
    rodas = dataclasses.replace(loose, solver="Rodas5P")
    assert loss.fit_settings(rodas).dense_output == "hermite"


def test_a_failing_solve_is_a_rejected_step_and_a_bug_is_not():
    """The fit loop reads the solver's runtime errors as a failed simulation (loss inf);
    any other exception propagates."""
    import jax

    class Raising:
        def __init__(self, error):
            self.error = error

        def jacobian(self, u):
            raise self.error

        residuals = jacobian

    failing = Raising(jax.errors.JaxRuntimeError("non-finite linear solve"))
    assert optimize._evaluate(failing, np.zeros(2))["loss"] == np.inf
    assert optimize._trial_loss(failing, np.zeros(2)) == np.inf
    with pytest.raises(TypeError):
        optimize._evaluate(Raising(TypeError("a bug")), np.zeros(2))


def test_a_design_candidate_that_raises_is_a_failed_candidate(truth_cfg, rig_truth):
    """`Problem.loss_batch` evaluates one row after the other: a row whose solve raises a
    solver runtime error gets loss inf and status FAILURE, and the rows after it still run."""
    import jax

    from jaxacc.solve import Status

    pr = rig_problem(truth_cfg, rig_truth, seed=0)
    seen = []

    def loss(u):  # a stand-in for the compiled loss: row 1 raises
        seen.append(float(u[0]))
        if u[0] == 1.0:
            raise jax.errors.JaxRuntimeError("non-finite linear solve")
        return float(u[0]) ** 2, 0

    pr.loss = loss
    U = np.arange(3.0)[:, None] * np.ones(pr.n_params)
    losses, status = pr.loss_batch(U)
    assert seen == [0.0, 1.0, 2.0]
    assert losses.tolist() == [0.0, np.inf, 4.0]
    assert status.tolist() == [0, int(Status.FAILURE), 0]


def test_gradients_against_finite_differences(truth_cfg):
    """dloss/du by forward mode (2 J^T r, ForwardMode) and by reverse mode
    (RecursiveCheckpointAdjoint) against central differences of the loss (h = 1e-3 in u).

    At rtol 1e-10 (1 s of the sine run): at the fit's rtol 1e-6 the loss of the discrete,
    adaptively stepped solution is rough on a 1e-5 relative scale of the parameters (measured:
    central differences with h = 1e-5 off by factors), so finite differences only check the
    derivative of the converged solution. Measured agreement: 1e-4 relative (1e-2 for the small
    F_S component). Forward and reverse mode agree to 1e-13 when both programs run their loops
    kernel by kernel. With single-kernel loops (`setup.enable_small_loop_kernels`, on in the
    tests) the two programs are compiled by different code generators, which round
    differently: measured 4e-9 / 1e-9 / 2.7e-8 relative in the first three components with a
    checkpoint per step (`solve.default_adjoint`); with diffrax's default checkpoints, whose
    backward pass recomputes runs of steps in the other rounding, it was up to 2e-3.
    """
    cfg = dataclasses.replace(truth_cfg, settings=short(truth_cfg, 1.0, rtol=1e-10, atol=1e-13))
    pr = _problem(cfg, {"sine": rig.truth(cfg, "sine", 1.0, frequency=0.5)}, 0)
    u = pr.u0()
    (r, _), J = pr.jacobian(u)
    g_fwd = 2.0 * np.asarray(J).T @ np.asarray(r)
    (_, _), g_rev = pr.loss_and_grad(u, mode="reverse")
    scale = np.max(np.abs(g_fwd))
    h = 1e-3
    for i in range(len(u)):
        du = np.zeros_like(u)
        du[i] = h
        lp, lm = float(pr.loss(u + du)[0]), float(pr.loss(u - du)[0])
        fd = (lp - lm) / (2 * h)
        assert g_fwd[i] == pytest.approx(fd, rel=1e-3, abs=1e-6 * scale), i
        assert float(g_rev[i]) == pytest.approx(g_fwd[i], rel=1e-6, abs=1e-9 * scale), i


def test_the_jacobian_by_group_equals_jacfwd_of_all_residuals(truth_cfg, rig_truth):
    """`Problem.jacobian` computes each group's columns only (the free parameters and the
    group's own initial-position offsets) and leaves the others zero: the same as `jax.jacfwd`
    of all the residuals, on the rig's two runs (two groups, one offset each)."""
    import equinox as eqx

    pr = _problem(truth_cfg, rig_truth, 0)
    assert len(pr.groups) == 2 and len(pr.nuisance) == 2
    u = pr.u0() + 0.01
    (r, _), J = pr.jacobian(u)
    full = eqx.filter_jit(lambda s, u, b: loss._value_and_jacfwd(lambda u: s.residuals(u, b), u))
    (r_all, _), J_all = full(*pr._args(u))
    J, J_all = np.asarray(J), np.asarray(J_all)
    np.testing.assert_allclose(r, r_all, rtol=0, atol=1e-12 * np.max(np.abs(r_all)))
    for j in range(pr.n_params):  # two programs: they may round differently
        tol = 1e-9 * np.max(np.abs(J_all[:, j]))
        np.testing.assert_allclose(J[:, j], J_all[:, j], rtol=0, atol=tol, err_msg=str(j))
    rows = len(pr.experiments[pr.groups[0][0]].t) * len(pr.experiments[pr.groups[0][0]].channels)
    n = len(pr.free)
    assert np.all(J[:rows, n + 1] == 0) and np.all(J[rows:, n] == 0)  # the other run's offset
    assert np.any(J[:rows, n] != 0) and np.any(J[rows:, n + 1] != 0)


def test_prepared_group_jacobians_are_the_ones_used(truth_cfg, rig_truth, tmp_path, monkeypatch):
    """`Problem.prepare` leaves one program per group compiling in the background, and
    `Problem.jacobian` then uses them (none left pending, one loaded per group), with the
    Jacobian of the programs the session compiled directly; each group's program is named by
    that group alone (a problem of the same groups in another order names the same files)."""
    from jaxacc.solve import compiled

    pr = _problem(truth_cfg, rig_truth, 0)
    u = pr.u0() + 0.01
    (r0, _), J0 = pr.jacobian(u)  # the session's programs
    monkeypatch.setattr(compiled, "_folder", lambda: tmp_path)  # nothing compiled or loaded
    monkeypatch.setattr(compiled, "_LOADED", {})
    monkeypatch.setattr(compiled, "_PENDING", {})
    pr.prepare(u)
    assert len(compiled._PENDING) == len(pr.groups) == 2
    (r, _), J = pr.jacobian(u)
    assert not compiled._PENDING and len(compiled._LOADED) == 2
    np.testing.assert_array_equal(r, r0)
    np.testing.assert_allclose(J, J0, rtol=0, atol=1e-12 * np.max(np.abs(J0)))
    files = sorted(p.name for p in tmp_path.glob("fit-*.pkl"))
    assert len(files) == 2
    swapped = loss.Problem(pr.experiments[::-1], FREE)
    assert [len(g) for g in swapped.groups] == [len(g) for g in pr.groups][::-1]
    swapped.jacobian(swapped.u0() + 0.01)  # loads the two programs: no new file
    assert sorted(p.name for p in tmp_path.glob("fit-*.pkl")) == files


def _assert_group_is_its_members(both, singles):
    """`both` (one group of the experiments of `singles`, one-experiment problems) gives its
    members' residuals, Jacobian (another member's offset columns zero) and reverse-mode
    gradient (the shared free values' summed), to 1e-6 of the largest entry (~1e-9 of p_hyd):
    the mapped and the single solves are compiled in different programs, which may round
    differently. Returns the u it compared at and the group's residuals there."""
    n = len(both.free)
    u = both.u0() + 0.01 * np.arange(both.n_params)
    # each single's u: the shared free values, then its own initial-position offsets
    offsets = np.cumsum([n, *(len(s.nuisance) for s in singles)])
    us = [np.concatenate([u[:n], u[a:b]]) for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
    (r2, _), J2 = both.jacobian(u)
    parts = [s.jacobian(ui) for s, ui in zip(singles, us, strict=True)]
    r1 = np.concatenate([np.asarray(r) for (r, _), _ in parts])
    assert len(r2) == both.n_residuals == len(r1)
    np.testing.assert_allclose(np.asarray(r2), r1, rtol=0, atol=1e-6 * np.max(np.abs(r1)))
    rows = np.cumsum([0, *(len(r) for (r, _), _ in parts)])
    for i, (_, Ji) in enumerate(parts):
        Ji, block = np.asarray(Ji), np.asarray(J2)[rows[i] : rows[i + 1]]
        cols_i = [*range(n), *range(offsets[i], offsets[i + 1])]
        np.testing.assert_allclose(block[:, cols_i], Ji, rtol=0, atol=1e-6 * np.max(np.abs(Ji)))
        others = np.setdiff1d(np.arange(both.n_params), cols_i)
        assert np.all(block[:, others] == 0)  # another experiment's offset moves nothing here
    (_, _), g2 = both.loss_and_grad(u, mode="reverse")
    g1 = [
        np.asarray(s.loss_and_grad(ui, mode="reverse")[1])
        for s, ui in zip(singles, us, strict=True)
    ]
    want = np.concatenate([sum(g[:n] for g in g1), *(g[n:] for g in g1)])
    assert np.all(np.isfinite(g2))
    np.testing.assert_allclose(np.asarray(g2), want, rtol=1e-6, atol=1e-6 * np.max(np.abs(want)))
    return u, r2


def test_a_group_of_two_experiments_equals_its_members(truth_cfg):
    """Experiments of one shape are stacked and solved one after the other in one program
    (`lax.map`); a group of one is solved as it is (`fitting.loss`). Two noisy draws of the same
    run make one group of two: its residuals and Jacobian equal those of the two one-experiment
    problems, which share the compiled programs of `test_gradients_against_finite_differences`
    (same settings and run). Its reverse-mode gradient is its members' too: under the `vmap`
    the group was solved with before, it was NaN."""
    cfg = dataclasses.replace(truth_cfg, settings=short(truth_cfg, 1.0, rtol=1e-10, atol=1e-13))
    cols = rig.truth(cfg, "sine", 1.0, frequency=0.5)
    exps = [rig_experiment(started(cfg), "sine", cols, seed) for seed in (0, 1)]
    both = loss.Problem(exps, FREE)
    assert len(both.groups) == 1 and len(both.groups[0]) == 2  # the mapped path
    _assert_group_is_its_members(both, [loss.Problem([e], FREE) for e in exps])


def test_runs_of_different_lengths_make_one_group_equal_to_its_members(truth_cfg):
    """Runs of one model on one sample grid but of different lengths (the 1 s sine run and its
    first 0.6 s, two noise draws) are one group (`fitting.loss`: the shorter one padded and
    stopped at its own end, `simulate`'s `horizon`). Its residuals, Jacobian and reverse-mode
    gradient (through the stopped run, its field masked to zero after its end) equal those of
    the two one-run problems; the layout is each run's own samples (`Problem.simulated`,
    `split_residuals`, `n_residuals`). The 1 s single shares its programs with
    `test_gradients_against_finite_differences`."""
    from fitting.diagnostics import split_residuals

    cfg = dataclasses.replace(truth_cfg, settings=short(truth_cfg, 1.0, rtol=1e-10, atol=1e-13))
    cols = rig.truth(cfg, "sine", 1.0, frequency=0.5)
    n = int(np.searchsorted(cols["t"], 0.6 - 1e-9)) + 1  # the samples up to 0.6 s
    part = {k: v[:n] if np.ndim(v) else v for k, v in cols.items()}
    exps = [rig_experiment(started(cfg), "sine", c, seed) for c, seed in ((cols, 0), (part, 1))]
    both = loss.Problem(exps, FREE)
    assert both.groups == [[0, 1]] and len(both.nuisance) == 2
    assert exps[1].settings.duration == pytest.approx(0.6) and len(exps[1].t) == n
    u, r2 = _assert_group_is_its_members(both, [loss.Problem([e], FREE) for e in exps])
    sims = both.simulated(u)
    split = split_residuals(both, r2)
    for e, sim, res in zip(exps, sims, split, strict=True):
        for c in e.channels:
            assert sim[c].shape == res[c].shape == e.t.shape, c
            np.testing.assert_allclose(res[c], (sim[c] - e.data[c]) / e.sigma[c], atol=1e-6)


def test_resume_equals_uninterrupted(truth_cfg, rig_truth, tmp_path):
    pr = _problem(truth_cfg, rig_truth, 1)
    whole = optimize.fit(
        pr, iterations=4, out_dir=tmp_path / "a", checkpoint_every=2, progress=False
    )
    (tmp_path / "b").mkdir()
    optimize.fit(
        pr, iterations=4, out_dir=tmp_path / "b", checkpoint_every=2, progress=False, stop_after=3
    )  # killed after iteration 3: the checkpoint holds iteration 2
    resumed = optimize.fit(
        pr, iterations=4, out_dir=tmp_path / "b", checkpoint_every=2, progress=False, resume=True
    )
    np.testing.assert_array_equal(resumed["u"], whole["u"])
    assert resumed["history"] == whole["history"]
    assert resumed["iterations"] == whole["iterations"]


def test_covariance_warns_on_inseparable_parameters():
    """Two columns of J nearly proportional: the pair is named and J^T J flagged singular."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal(200)
    J = np.column_stack([a, 2 * a + 1e-9 * rng.standard_normal(200), rng.standard_normal(200)])
    _, std, corr, problems = uncertainty.covariance(J, rng.standard_normal(200), np.ones(3))
    with pytest.warns(uncertainty.IdentifiabilityWarning, match="k0 and k1"):
        msgs = uncertainty.check_correlations(["k0", "k1", "k2"], corr, problems)
    assert any("near-singular" in m for m in msgs)


def test_covariance_of_linear_least_squares():
    """For a linear model r = J u - y with unit noise the covariance is (J^T J)^-1 exactly."""
    rng = np.random.default_rng(1)
    J = rng.standard_normal((50, 3))
    cov, std, _, _ = uncertainty.covariance(
        J, np.zeros(50), np.array([1.0, 2.0, 3.0]), scale_by_fit=False
    )
    expect = np.linalg.inv(J.T @ J) * np.outer([1, 2, 3], [1, 2, 3])
    np.testing.assert_allclose(cov, expect, rtol=1e-10)


@pytest.mark.parametrize(
    "text, match",
    [
        ("t,q,p_gas\n0,0,1e6\n0,0,1e6\n", "row 3, column 't'"),
        ("t,q,p_gas\n0,0,1e6\n1,x,1e6\n", "row 3, column 'q'"),
        ("t,q,p_gas\n0,0,1e6\n1,0,nan\n", "row 3, column 'p_gas'"),
        ("t,q,p_gas_bar\n0,0,10\n1,0,10\n", "row 1: unknown column 'p_gas_bar'"),
        ("t,q,T_amb\n0,0,293\n1,0,293\n", "no measured output"),
        ("t,q,p_line,x\n0,0,1e6,0\n1,0,1e6,0\n", "either column 'q' or 'p_line'"),
        ("t,p_gas\n0,1e6\n1,1e6\n", "needs one of the columns q, p_line"),
        ("t,q,p_gas\n0,0,1e6\n1,0,-50\n", "row 3, column 'p_gas'"),
    ],
)
def test_bad_data_refused(tmp_path, text, match):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=match) as e:
        data.read_measurement(path)
    assert "bad.csv" in str(e.value)


def test_position_outside_stroke_refused(tmp_path, config_100mm):
    path = tmp_path / "x.csv"
    path.write_text("t,q,x\n0,0,5.0\n1,0,5.0\n")
    with pytest.raises(DataError, match="row 2, column 'x'"):
        data.load_experiment(config_100mm, path)


def test_experiment_starts_at_measured_position(tmp_path, config_100mm):
    path = tmp_path / "m.csv"
    path.write_text("t,q,x\n1.0,0,0.05\n1.5,0,0.05\n2.0,0,0.05\n")
    e = data.load_experiment(config_100mm, path)
    assert e.model.position_given and float(e.params.initial.position) == 0.05
    assert e.uniform and e.settings.n_samples == 3 and e.settings.duration == 1.0
    np.testing.assert_array_equal(e.t, [0.0, 0.5, 1.0])


def test_unknown_free_key_is_a_config_error(config_100mm, tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("t,q,x\n0,0,0.05\n1,0,0.05\n")
    e = data.load_experiment(config_100mm, path)
    with pytest.raises(ConfigError, match="friction.colomb"):
        loss.Problem([e], ["friction.colomb"])
    from jaxacc.apps.cli import main

    cfg = str(Path(__file__).resolve().parents[1] / "configs" / "piston_100mm.toml")
    assert main(["fit", cfg, "--data", str(path), "--free", "friction.colomb"]) == 2


def test_fitted_toml_round_trip(config_100mm, tmp_path):
    raw = fitted_config(
        config_100mm, {"friction.coulomb": 151.25, "gas.thermal_time_constant": 1.0 / 3.0}
    )
    raw["uncertainty"] = {"friction.coulomb": {"dist": "normal", "std": 15.0}}
    text = dumps_toml(raw)
    assert tomllib.loads(text) == raw
    (tmp_path / "f.toml").write_text(text)
    cfg = jaxacc.load_config(tmp_path / "f.toml")
    assert float(cfg.params.friction.coulomb) == 151.25
    assert float(cfg.params.gas.thermal_time_constant) == 1.0 / 3.0
    assert json.dumps(cfg.uncertainty)
