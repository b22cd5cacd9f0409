"""`jaxacc.solve.dense`: the quintic through three step ends is exact on quintics, and the projected
samples match an independent reference where diffrax's cubic Hermite does not."""

import numpy as np
import pytest
from helpers import REFERENCE_CASES, short

import jaxacc
from jaxacc.solve import dense


@pytest.mark.parametrize("r", [0.1, 1.0, 7.0])
def test_quintic_reproduces_any_quintic(r):
    """Values and slopes of a quintic at s = -r, 0, 1 give back the quintic everywhere; without
    the previous step (terms 4, 5 dropped) the cubic Hermite on [0, 1]."""
    rng = np.random.default_rng(0)
    c = rng.normal(size=(6, 3))  # three states
    poly = lambda s: sum(c[k] * s**k for k in range(6))  # noqa: E731
    slope = lambda s: sum(k * c[k] * s ** (k - 1) for k in range(1, 6))  # noqa: E731
    nodes = (0.0, 0.0, 1.0, 1.0, -r, -r)
    values = (poly(0.0), poly(0.0), poly(1.0), poly(1.0), poly(-r), poly(-r))
    coeffs = dense._newton_coefficients(
        nodes, values, (slope(0.0), None, slope(1.0), None, slope(-r))
    )
    interp = dense.HermiteQuintic(t0=2.0, t1=4.0, coeffs=coeffs, r=r)  # s = (t - 2) / 2
    for s in np.linspace(-0.2, 1.2, 15):
        np.testing.assert_allclose(np.asarray(interp.evaluate(2.0 + 2.0 * s)), poly(s), atol=1e-11)
    cubic = dense.HermiteQuintic(t0=2.0, t1=4.0, coeffs=coeffs.at[4:].set(0.0), r=r)
    for s in (0.0, 1.0):  # a cubic that keeps both end values ...
        np.testing.assert_allclose(np.asarray(cubic.evaluate(2.0 + 2.0 * s)), poly(s), atol=1e-11)
    s, h = 0.3, 1e-6  # ... and the end slopes
    num = (np.asarray(cubic.evaluate(2.0 + 2.0 * h)) - np.asarray(cubic.evaluate(2.0))) / h
    np.testing.assert_allclose(num, slope(0.0), rtol=1e-4, atol=1e-4)


def test_slope_times_stay_inside_the_horizon_and_ordered():
    ts = jaxacc.Settings(duration=3.0, sample_rate=0.7).sample_times  # last interval shorter
    shifted = dense.slope_times(ts)
    assert shifted[0] > ts[0] and shifted[-1] < ts[-1]
    assert np.all(np.diff(shifted) > 0)
    assert np.all(np.abs(shifted - ts) <= 1e-6 * np.diff(ts).min() * (1 + 1e-6))


@pytest.fixture(scope="module")
def loose_sine(simulate_jit):
    """The flow-sine reference case over its first 31.2 s at rtol 1e-5, with each dense output,
    and the independent reference (scipy Radau rtol 1e-10) on the same samples."""
    cfg = jaxacc.load_config(REFERENCE_CASES / "flow_sine_100mm.toml")
    data = np.genfromtxt(REFERENCE_CASES / "flow_sine_100mm.csv", delimiter=",", names=True)
    n = int(round(31.2 * cfg.settings.sample_rate)) + 1
    out = {}
    for kind in dense.DENSE_OUTPUTS:
        st = short(cfg, 31.2, rtol=1e-5, atol=1e-8, dense_output=kind)
        out[kind] = simulate_jit(cfg.model, cfg.params, st)
    return out, {c: data[c][:n] for c in data.dtype.names}


def _sample_error(sol, ref):
    p = np.max(np.abs(np.asarray(sol.states["p_hyd"]) - ref["p_hyd"])) / np.max(ref["p_hyd"])
    x = np.max(np.abs(np.asarray(sol.states["x"]) - ref["x"])) / np.ptp(ref["x"])
    T = np.max(np.abs(np.asarray(sol.states["T_gas"]) - ref["T_gas"])) / np.ptp(ref["T_gas"])
    return p, x, T


def test_projected_samples_are_as_accurate_as_the_steps(loose_sine):
    """At rtol 1e-5 the step ends are accurate to ~1e-6 (docs/performance.md): the projected
    samples stay near that; diffrax's cubic Hermite is >= 10x worse in p_hyd (long steps and
    the stiff pair's slopes, see jaxacc.solve.dense)."""
    sols, ref = loose_sine
    err = {k: _sample_error(s, ref) for k, s in sols.items()}
    print(
        "\nsample error (p_hyd, x, T) at rtol 1e-5:",
        {k: [f"{e:.1e}" for e in v] for k, v in err.items()},
    )
    assert all(int(s.status) == 0 for s in sols.values())
    assert max(err["projected"]) < 5e-6
    assert err["hermite"][0] > 10 * err["projected"][0]
    # same steps: the dense output does not change the solve
    assert int(sols["projected"].steps) == int(sols["hermite"].steps)


def test_unknown_dense_output_is_refused():
    with pytest.raises(ValueError, match="dense output"):
        dense.dense_solver(None, "linear")


def test_sample_at_an_input_jump_keeps_the_step_end(reference_case):
    """The 80 mm pressure step (8 -> 16 MPa at t = 1 s, a sample there): the solver steps to the
    jump, so that sample is a step end and is not projected (its difference quotient would mix
    both sides of the jump: 1.8e-6 relative when it was). Against the independent reference."""
    cfg, sol, ref = reference_case("pressure_step_80mm")
    rel = np.abs(np.asarray(sol.states["p_hyd"]) / ref["p_hyd"] - 1.0)
    at_jump = int(np.argmin(np.abs(ref["t"] - 1.0)))
    print(f"\np_hyd at the jump {rel[at_jump]:.1e}, largest {rel.max():.1e}")
    assert rel[at_jump] < 2e-7
    assert rel.max() < 5e-7


def test_first_sample_is_the_initial_state(loose_sine):
    """t = 0 is not projected: the saved state there is the initial state (piston at rest)."""
    sols, _ = loose_sine
    assert float(sols["projected"].states["v"][0]) == 0.0
