"""`jaxacc.solve.rosenbrock.Rodas4`: its order on closed-form problems, its block solve of the
quadrature states, and the accumulator against the independent reference solutions (scipy Radau,
rtol 1e-10) at the tolerances of `test_solve`."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest
from test_solve import CASES

from jaxacc.solve.implicit import fixed_steps, implicit_solver
from jaxacc.solve.rosenbrock import Rodas4


def _prothero_robinson(lam):
    """y' = lam (y - g) + g' with g = sin t (+ a quadrature e' = y^2): y = sin t for y(0) = 0,
    whatever lam, and e = t/2 - sin(2t)/4; lam << 0 makes it stiff. The forcing depends on t,
    so the method's time-derivative term (d_i h f_t) is exercised."""

    def rhs(t, y, args):
        g, dg = jnp.sin(t), jnp.cos(t)
        return jnp.stack([lam * (y[0] - g) + dg, y[0] ** 2])

    return diffrax.ODETerm(rhs)


def _error(lam, n, t1=1.0):
    term = _prothero_robinson(lam)
    y0 = jnp.zeros(2)
    y1, ok, _ = fixed_steps(Rodas4(n_quadratures=1), term, 0.0, t1, y0, None, n)
    exact = np.array([np.sin(t1), t1 / 2 - np.sin(2 * t1) / 4])
    assert bool(ok)
    return np.abs(np.asarray(y1) - exact)


def test_classical_order_four():
    """Non-stiff (lam = -1): halving h divides the error by ~2^4 in the coupled state and in the
    quadrature (solved by substitution, not factored)."""
    e = [_error(-1.0, n) for n in (8, 16, 32)]
    for coarse, fine in zip(e, e[1:], strict=False):
        rates = np.log2(coarse / fine)
        print(f"\nobserved orders: y {rates[0]:.2f}, e {rates[1]:.2f}")
        assert np.all(rates > 3.7) and np.all(rates < 4.6), rates


def test_stiff_limit_is_damped_not_resolved():
    """Stiff (lam = -1e6, h = 0.1: h |lam| = 1e5): L-stable and stiffly accurate, the solution
    stays on g to far better than h^4 would promise for a non-stiff method's error constant."""
    err = _error(-1e6, 10)
    assert err[0] < 1e-7, err


def test_is_named_by_the_config_key_and_needs_no_root_finder():
    solver = implicit_solver("Rodas4", 1e-6, n_quadratures=8)
    assert isinstance(solver, Rodas4) and solver.n_quadratures == 8
    with pytest.raises(ValueError, match="Rodas4"):
        implicit_solver("NoSuchSolver")


@pytest.mark.parametrize("name", CASES)
def test_reproduces_reference_case(simulate_jit, name):
    """The flow sine and the pressure step (an input jump, the orifice) at rtol 1e-5 against
    scipy Radau at rtol 1e-10: the bounds of `test_solve.test_reproduces_reference_case`."""
    import dataclasses

    from helpers import REFERENCE_CASES

    import jaxacc

    cfg = jaxacc.load_config(REFERENCE_CASES / f"{name}.toml")
    s = cfg.settings
    settings = dataclasses.replace(s, solver="Rodas4", rtol=1e-5, atol=1e-5 * s.atol / s.rtol)
    sol = simulate_jit(cfg.model, cfg.params, settings)
    assert int(sol.status) == 0
    data = np.genfromtxt(REFERENCE_CASES / f"{name}.csv", delimiter=",", names=True)
    rel = {c: np.max(np.abs(np.asarray(sol.series(c)) / data[c] - 1.0)) for c in ("p_gas", "p_hyd")}
    dT = np.max(np.abs(np.asarray(sol.states["T_gas"]) - data["T_gas"]))
    dx = np.max(np.abs(np.asarray(sol.states["x"]) - data["x"]))
    print(
        f"\n{name} Rodas4 rtol 1e-5: max rel p_gas {rel['p_gas']:.2e}, p_hyd {rel['p_hyd']:.2e}, "
        f"|dT| {dT:.2e} K, |dx| {dx:.2e} m, steps {int(sol.steps)}+{int(sol.rejected_steps)}"
    )
    assert rel["p_gas"] < 1e-5 and rel["p_hyd"] < 1e-5
    assert dT < 1e-3 and dx < 1e-6 * float(cfg.params.geometry.stroke)
