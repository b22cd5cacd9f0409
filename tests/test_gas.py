"""Nitrogen equations of state (`jaxacc.physics.gas`) against CoolProp 8.0 (Span et al. 2000) and
the closed forms of docs/model.md.

Bounds asserted (measured maxima in brackets, 250-400 K unless said):
- BWR pressure at CoolProp's density: |rel| < 0.3 % up to 10 MPa [0.25 %], < 0.6 % up to
  20 MPa [0.57 %], < 2.5 % up to 40 MPa [2.28 % at 250 K / 40 MPa]; the table of
  `reference/nitrogen.md` to its printed digits.
- c_v0 (eq. 3) within 0.2 % of CoolProp's ideal-gas c_v over 200-500 K [0.153 % at 500 K].
- real-gas c_v within 1 % of CoolProp up to 20 MPa at 275-300 K [0.82 % at 300 K / 20 MPa], and
  within 2 % over 250-400 K [1.55 % at 400 K / 20 MPa; 1.17 % at 325 K, 1.05 % at 250 K /
  10 MPa]: a 1 % bound up to 20 MPa holds near room temperature only.
"""

import CoolProp.CoolProp as CP
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from jaxacc.physics import gas
from jaxacc.physics.gas import BWR, IdealGas, R, bwr_pressure, cv_ideal, specific_volume

jax.config.update("jax_enable_x64", True)

PRESSURES = np.array([1.0, 2.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0]) * 1e6  # [Pa]
TEMPERATURES = np.array([250.0, 275.0, 300.0, 325.0, 350.0, 375.0, 400.0])  # [K]

# BWR constants straight from nitrogen.md's SI table (independent of the code's conversion).
SI_TABLE = dict(
    A0=136.01,
    B0=1.4543e-3,
    C0=1.0404e6,
    a=0.115546,
    b=2.96663e-6,
    c=3356.75,
    alpha=5.7864e-9,
    gamma=6.75393e-6,
)


def _rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


@pytest.fixture(scope="module")
def grid():
    """(T, p, nu) on the grid with CoolProp's density and c_v there."""
    T, p = (a.ravel() for a in np.meshgrid(TEMPERATURES, PRESSURES, indexing="ij"))
    rho = np.array([CP.PropsSI("D", "T", t, "P", q, "Nitrogen") for t, q in zip(T, p, strict=True)])
    cv = np.array(
        [CP.PropsSI("CVMASS", "T", t, "D", d, "Nitrogen") for t, d in zip(T, rho, strict=True)]
    )
    return dict(T=T, p=p, nu=1.0 / rho, cv=cv)


def test_si_constants_match_reference_table():
    """The code derives the SI constants from the molar table; they round to nitrogen.md's."""
    assert abs(R / 296.81 - 1.0) < 2e-5
    for k, v in SI_TABLE.items():
        assert abs(gas.BWR_SI[k] / v - 1.0) < 5e-5, k


def test_bwr_pressure_against_coolprop(grid):
    rel = _rel(bwr_pressure(grid["T"], grid["nu"]), grid["p"])
    print(
        f"\nBWR vs CoolProp: max |rel| {rel.max():.4%} (<=10 MPa "
        f"{rel[grid['p'] <= 10e6].max():.4%}, <=20 MPa {rel[grid['p'] <= 20e6].max():.4%})"
    )
    assert rel[grid["p"] <= 10e6].max() < 3e-3
    assert rel[grid["p"] <= 20e6].max() < 6e-3
    assert rel.max() < 2.5e-2


@pytest.mark.parametrize(
    "T, p, p_bwr",
    [
        (300.0, 5e6, 4.9929e6),
        (300.0, 20e6, 19.9413e6),
        (300.0, 40e6, 39.4265e6),
        (350.0, 30e6, 29.9057e6),
        (250.0, 20e6, 19.8871e6),
    ],
)
def test_bwr_reproduces_reference_table(T, p, p_bwr):
    """nitrogen.md: BWR pressure at CoolProp's density, to the 5 digits printed there."""
    rho = CP.PropsSI("D", "T", T, "P", p, "Nitrogen")
    assert abs(float(bwr_pressure(T, 1.0 / rho)) - p_bwr) < 1.0e-4 * p_bwr


def test_cv_ideal_against_coolprop():
    T = np.linspace(200.0, 500.0, 31)
    ref = np.array([CP.PropsSI("CVMASS", "T", t, "P", 1.0, "Nitrogen") for t in T])
    rel = _rel(cv_ideal(jnp.asarray(T)), ref)
    print(f"\nc_v0 vs CoolProp ideal gas: max |rel| {rel.max():.4%}")
    assert rel.max() < 2e-3


def test_real_cv_against_coolprop(grid):
    low = grid["p"] <= 20e6
    cv = jax.vmap(BWR(real_cv=True).cv)(jnp.asarray(grid["T"][low]), jnp.asarray(grid["nu"][low]))
    rel = _rel(cv, grid["cv"][low])
    mid = (grid["T"][low] >= 275.0) & (grid["T"][low] <= 300.0)
    print(
        f"\nreal c_v vs CoolProp <= 20 MPa: 275-300 K {rel[mid].max():.3%}, "
        f"250-400 K {rel.max():.3%}"
    )
    assert rel[mid].max() < 1e-2
    assert rel.max() < 2e-2
    # The paper's c_v0 alone is further off at high pressure than the real-gas form.
    cv0 = np.asarray(cv_ideal(jnp.asarray(grid["T"][low])))
    assert np.mean(_rel(cv0, grid["cv"][low])) > np.mean(rel)


def _closed_forms(T, nu):
    """docs/model.md closed forms of T (dp/dT)_nu and of the c_v departure."""
    k = gas.BWR_SI  # the constants under test are the same; the formulas are independent
    g = k["gamma"] / nu**2
    e = np.exp(-g)
    t_dpdt = (
        R * T / nu
        + (k["B0"] * R * T + 2.0 * k["C0"] / T**2) / nu**2
        + k["b"] * R * T / nu**3
        - 2.0 * k["c"] * (1.0 + g) * e / (nu**3 * T**2)
    )
    dcv = 6.0 * k["C0"] / (T**3 * nu) - 3.0 * k["c"] / (k["gamma"] * T**3) * (2.0 - (2.0 + g) * e)
    return t_dpdt, dcv


def test_dp_dT_autodiff_equals_closed_form(grid):
    T, nu = grid["T"], grid["nu"]
    ours = np.asarray(jax.vmap(BWR().dp_dT)(jnp.asarray(T), jnp.asarray(nu))) * T
    t_dpdt, _ = _closed_forms(T, nu)
    assert _rel(ours, t_dpdt).max() < 1e-13


def test_cv_departure_equals_closed_form(grid):
    T, nu = jnp.asarray(grid["T"]), jnp.asarray(grid["nu"])
    dep = np.asarray(jax.vmap(BWR(real_cv=True).cv)(T, nu) - cv_ideal(T))
    _, dcv = _closed_forms(grid["T"], grid["nu"])
    assert np.max(np.abs(dep - dcv)) < 1e-10 * np.max(np.abs(dcv))
    # and the paper's choice leaves it out
    assert np.array_equal(np.asarray(jax.vmap(BWR().cv)(T, nu)), np.asarray(cv_ideal(T)))


def test_residual_helmholtz_gives_pressure(grid):
    """p = R T / nu - d a_res / d nu, and a_res = int_nu^inf (p - R T / nu') dnu' (quadrature)."""
    T, nu = jnp.asarray(grid["T"]), jnp.asarray(grid["nu"])
    da = jax.vmap(jax.grad(gas.bwr_residual_helmholtz, argnums=1))(T, nu)
    assert _rel(R * T / nu - da, bwr_pressure(T, nu)).max() < 1e-12
    for t, v in [(250.0, float(nu[-1])), (300.0, 0.02), (400.0, 0.003)]:
        quad, _ = integrate.quad(
            lambda s, t=t: float(bwr_pressure(t, s)) - R * t / s,
            v,
            np.inf,
            epsabs=1e-12,
            epsrel=1e-11,
            limit=200,
        )
        assert abs(float(gas.bwr_residual_helmholtz(t, v)) - quad) < 1e-8 * abs(quad) + 1e-9


@pytest.mark.parametrize("eos", [BWR(), IdealGas()], ids=["bwr", "ideal"])
@pytest.mark.parametrize("T, p", [(250.0, 1e6), (293.15, 5e6), (350.0, 20e6), (400.0, 40e6)])
def test_specific_volume_hits_target(eos, T, p):
    nu = specific_volume(eos, T, p)
    assert abs(float(eos.pressure(T, nu)) / p - 1.0) < 1e-12


def test_precharge_mass_gradient_matches_finite_differences():
    """d(gas mass)/d(precharge pressure) through the implicit root find vs central differences."""
    V = 2.0e-3

    def mass(p0):
        g = gas.Gas(
            precharge_pressure=p0,
            precharge_temperature=jnp.asarray(293.15),
            thermal_time_constant=jnp.asarray(10.0),
            mass=jnp.asarray(jnp.nan),
        )
        return gas.gas_mass(BWR(), g, V, False)

    for p0 in (1e6, 5e6, 20e6):
        h = 1e-4 * p0
        fd = (float(mass(p0 + h)) - float(mass(p0 - h))) / (2 * h)
        ad = float(jax.grad(mass)(jnp.asarray(p0)))
        assert abs(ad / fd - 1.0) < 1e-7
        # the mass itself: BWR pressure at V / m is the precharge pressure
        assert abs(float(bwr_pressure(293.15, V / mass(p0))) / p0 - 1.0) < 1e-12
