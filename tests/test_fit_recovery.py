"""The global identification strategy (`fitting.multistart`) recovers the truth from starts off
by a factor of two, on noisy virtual-rig data.

Cases (`fitting.cases.CASES`, shortened here so that CI stays quick; the full-length runs of the
issue are in `experiments/bench_fit.py`), sensors of the issue (10 kPa on both pressures,
20 um on x, 100 Hz):

- 80 mm, a 0.05 Hz flow sine (20 s) and a 6 -> 13 MPa valve opening (12 s); free F_C, F_S,
  F_v, tau, started at -50 %, +60 %, -50 %, +100 %.
- 125 mm, a 0.05 Hz sine (20 s), a 0.25 Hz sine (8 s) and a 5 -> 16 MPa valve opening (12 s);
  free also v_S and the precharge, started off by up to a factor 2.

In the default suite (`test_global_fit_on_the_short_runs`): the same strategy (4 design points,
one polish) on the 2 s sine and 4 s step of tests/helpers.py (the runs of tests/test_fitting.py,
whose compiled problem it shares), from starts -50 %, +60 %, -50 %, +100 % off: the tolerances of
tests/test_fitting.py (6 %, F_v 12 %).

Targets (slow cases): F_C, F_S, tau within 2 % (5 % with six free keys), the precharge within
0.5 %, v_S within 25 %, and every truth inside 3 reported (Gauss-Newton) std. (The plain
Levenberg-Marquardt loop from the same starts misses: `experiments/bench_fit.py --local`.)
"""

import dataclasses

import numpy as np
import pytest
from helpers import CONFIGS, FREE, TRUTH, rig_problem

import jaxacc
from fitting import cases, loss, multistart, optimize, uncertainty

SHORT = {
    "80mm_4": (("sine", 20.0, 0.05), ("valve", 12.0, 6e6, 13e6)),
    "125mm_6": (("sine", 20.0, 0.05), ("sine", 8.0, 0.25), ("valve", 12.0, 5e6, 16e6)),
}
TOL = {
    "friction.coulomb": (0.02, 0.05),
    "friction.static": (0.02, 0.05),
    "gas.thermal_time_constant": (0.02, 0.05),
    "gas.precharge_pressure": (0.005, 0.005),
    "friction.stribeck_velocity": (0.25, 0.25),
}


def _problem(name, seed=0):
    case = dataclasses.replace(cases.CASES[name], runs=SHORT[name])
    cfg = jaxacc.load_config(CONFIGS / case.config)
    cols = cases.case_columns(cfg, case, seed)
    return case, loss.Problem(cases.experiments(cases.start_config(cfg, case), cols), case.free)


@pytest.fixture(scope="module")
def fitted():  # only the slow tests use it (the 20 s and 12 s runs)
    """`{case: (case, problem, result, std)}`, each fitted once by the global strategy."""
    out = {}
    for name in SHORT:
        case, pr = _problem(name)
        res = multistart.fit_global(pr, starts=16, polish=2, progress=False)
        _, std, _, _ = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
        out[name] = (case, pr, res, std[: len(case.free)])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SHORT))
def test_recovers_truth_from_factor_two(fitted, name):
    case, _, res, std = fitted[name]
    six = len(case.free) >= 6
    for k, s in zip(case.free, std, strict=True):
        truth, value = case.truth[k], res["values"][k]
        err = abs(value / truth - 1.0)
        if k in TOL:
            assert err < TOL[k][six], (k, value, truth)
        assert abs(value - truth) < 3.0 * s, (k, value, truth, s)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SHORT))
def test_minima_listed_best_first(fitted, name):
    case, pr, res, _ = fitted[name]
    minima = res["minima"]
    assert minima and minima[0]["loss"] == pytest.approx(res["loss"], rel=1e-6)
    assert [m["loss"] for m in minima] == sorted(m["loss"] for m in minima)
    assert set(minima[0]["values"]) == set(case.free)
    us = np.array([pr.free.unconstrained(m["values"]) for m in minima])
    assert multistart.distinct(us) == list(range(len(minima)))


@pytest.mark.slow
def test_data_start_reads_friction_and_precharge_off_the_data(fitted):
    """The force-balance start (no solve) is already close: F_C, F_v within 15 %, the
    precharge within 0.2 %, independent of the user's start."""
    case, _, res, _ = fitted["125mm_6"]
    ds = res["strategy"]["data_start"]
    for k in ("friction.coulomb", "friction.viscous"):
        assert ds[k] == pytest.approx(case.truth[k], rel=0.15), k
    assert ds["gas.precharge_pressure"] == pytest.approx(case.truth["gas.precharge_pressure"], 2e-3)


def test_stribeck_fit_recovers_curve():
    """On exact samples of a Stribeck curve with v_S on the search grid, the regression returns
    its parameters (the 1-D search over v_S and the linear least squares)."""
    v = np.concatenate([-np.geomspace(1e-4, 0.05, 300), np.geomspace(1e-4, 0.05, 300)])
    vs = multistart.STRIBECK_GRID[30]
    f = np.sign(v) * (150.0 + 60.0 * np.exp(-((v / vs) ** 2))) + 400.0 * v
    est = multistart.stribeck_fit(v, f, v_min=0.0)
    np.testing.assert_allclose(
        [est[k] for k in multistart.FRICTION], [150.0, 210.0, 400.0, vs], rtol=1e-8
    )


def test_design_spans_a_factor_three_each_way():
    """The Sobol design stays within a factor 3 of the centre for the keys not read off the
    data (1.3 for F_C, read off the data), reaches most of that range, and leaves the nuisance
    offsets alone. (A problem on made-up data: the design needs no solve.)"""
    case = cases.CASES["80mm_4"]
    cfg = cases.start_config(jaxacc.load_config(CONFIGS / case.config), case)
    t = np.arange(50) / 100.0
    rng = np.random.default_rng(0)
    cols = {"t": t, "q": np.zeros_like(t), "x": 0.05 + 1e-5 * rng.standard_normal(50)}
    cols |= {c: 6e6 + 1e4 * rng.standard_normal(50) for c in ("p_gas", "p_hyd")}
    pr = loss.Problem(cases.experiments(cfg, [("flat", cols)]), case.free)
    U = multistart.design(pr, pr.u0(), 16, 3.0, from_data=["friction.coulomb"])
    assert U.shape == (16, pr.n_params)
    ratio = np.array([[v / pr.free.initial[k] for k, v in pr.values(u).items()] for u in U])
    assert np.all(ratio[:, 0] <= 1.3 + 1e-12) and np.all(ratio[:, 0] >= 1 / 1.3 - 1e-12)
    assert np.all(ratio[:, 1:] <= 3.0 + 1e-12) and np.all(ratio[:, 1:] >= 1 / 3.0 - 1e-12)
    assert np.all(ratio[:, 1:].max(axis=0) > 2.0) and np.all(ratio[:, 1:].min(axis=0) < 0.5)
    np.testing.assert_array_equal(U[:, len(pr.free) :], 0.0)


# the factor-two starts of the 80 mm case, on the short runs' truth
FACTOR_TWO = dict(zip(FREE, (75.0, 320.0, 200.0, 4.0), strict=True))


def test_global_fit_on_the_short_runs(truth_cfg, rig_truth):
    """The global strategy in the default suite: from starts off by up to a factor two (where
    a local fit is not asked to succeed), 4 design points and one polish reach the truth within
    the tolerances of the local fit started 3-5 % off (tests/test_fitting.py)."""
    pr = rig_problem(truth_cfg, rig_truth, 0, start=FACTOR_TWO)
    res = multistart.fit_global(pr, starts=4, polish=1, iterations=12, progress=False)
    for k in FREE:
        tol = 0.12 if k == "friction.viscous" else 0.06
        assert res["values"][k] == pytest.approx(TRUTH[k], rel=tol), (k, res["values"][k])
    assert res["minima"][0]["loss"] == pytest.approx(res["loss"], rel=1e-6)


class _Rosenbrock:
    """A stand-in problem for `optimize.fit`: the residuals (10 (u1 - u0^2), 1 - u0), minimum
    at (1, 1), a curved valley that Levenberg-Marquardt follows in many steps."""

    class free:
        keys = ["a", "b"]

    def u0(self):
        return np.array([-1.2, 1.0])

    def values(self, u):
        return dict(zip(self.free.keys, u, strict=True))

    def residuals(self, u):
        return np.array([10.0 * (u[1] - u[0] ** 2), 1.0 - u[0]]), 0

    def jacobian(self, u):
        return self.residuals(u), np.array([[-20.0 * u[0], 10.0], [-1.0, 0.0]])


def test_a_polish_stops_where_it_joins_a_known_minimum():
    """`fit(joins=...)` (what `fit_global` gives its later polishes) stops at the first accepted
    step where `joins` is true, flagged `joined`; a `joins` that never holds changes nothing."""
    pr = _Rosenbrock()
    plain = optimize.fit(pr, iterations=100, progress=False)
    assert plain["converged"] and not plain["joined"]
    assert np.allclose(plain["u"], 1.0, atol=1e-6)
    never = optimize.fit(pr, iterations=100, progress=False, joins=lambda u, loss: False)
    assert np.array_equal(never["u"], plain["u"]) and never["history"] == plain["history"]
    near = lambda u, loss: np.max(np.abs(u - 1.0)) <= multistart.DISTINCT  # noqa: E731
    joined = optimize.fit(pr, iterations=100, progress=False, joins=near)
    assert joined["joined"] and not joined["converged"]
    assert joined["iterations"] < plain["iterations"]
    assert near(joined["u"], joined["loss"]) and not near(pr.u0(), None)
    # the same path as the plain fit, cut at its first step inside
    assert joined["history"] == plain["history"][: joined["iterations"]]


def test_only_a_converged_minimum_is_joined():
    """`multistart.joins_minimum`: within DISTINCT of a converged polish's minimum in every
    fitted coordinate (nuisance coordinates after `k` ignored) and at a loss no lower; never a
    polish that stopped at its iteration limit or itself joined."""
    d = multistart.DISTINCT
    done = dict(u=np.array([0.0, 0.0, 5.0]), loss=10.0, converged=True)
    near = np.array([0.9 * d, -0.9 * d, -5.0])
    assert multistart.joins_minimum([done], near, 10.0, k=2)
    assert not multistart.joins_minimum([done], near, 9.9, k=2)  # lower: a better point
    assert not multistart.joins_minimum([done], np.array([1.1 * d, 0.0, 5.0]), 11.0, k=2)
    for cut in (dict(done, converged=False), dict(done, converged=False, joined=True)):
        assert not multistart.joins_minimum([cut], near, 11.0, k=2)
    assert multistart.joins_minimum([dict(done, converged=False), done], near, 11.0, k=2)
