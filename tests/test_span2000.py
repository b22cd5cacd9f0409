"""Span et al. (2000) nitrogen EOS (`jaxacc.physics.span2000`) against CoolProp 8.0, the same
equation."""

import ast
import importlib.util
import json
import pathlib

import CoolProp.CoolProp as CP
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacc.physics import span2000
from jaxacc.physics.span2000 import Span2000

# First statement: float64 before any array exists (the imports above create none).
jax.config.update("jax_enable_x64", True)

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRESSURES = np.array([1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]) * 1e6  # [Pa]
TEMPERATURES = np.array([200.0, 225.0, 250.0, 275.0, 300.0, 350.0, 400.0, 450.0, 500.0])  # [K]


@pytest.fixture(scope="module")
def grid():
    """Flattened (T, p, nu) grid with CoolProp's c_v and (dp/dT)_rho at each state."""
    T, p = (a.ravel() for a in np.meshgrid(TEMPERATURES, PRESSURES, indexing="ij"))
    rho = np.array([CP.PropsSI("D", "T", t, "P", q, "Nitrogen") for t, q in zip(T, p, strict=True)])
    at = list(zip(T, rho, strict=True))
    cv = np.array([CP.PropsSI("CVMASS", "T", t, "D", d, "Nitrogen") for t, d in at])
    dpdT = np.array([CP.PropsSI("d(P)/d(T)|Dmass", "T", t, "D", d, "Nitrogen") for t, d in at])
    return {"T": T, "p": p, "nu": 1.0 / rho, "cv": cv, "dpdT": dpdT}


@pytest.fixture(scope="module")
def evaluated(grid):
    """p, c_v and dp/dT of Span2000 on the whole grid, one jitted vmapped call."""
    eos = Span2000()

    @jax.jit
    @jax.vmap
    def props(T, nu):
        return eos.pressure(T, nu), eos.cv(T, nu), eos.dp_dT(T, nu)

    p, cv, dpdT = props(jnp.asarray(grid["T"]), jnp.asarray(grid["nu"]))
    return {"p": np.asarray(p), "cv": np.asarray(cv), "dpdT": np.asarray(dpdT)}


def _max_rel(a, b):
    return float(np.max(np.abs(a / b - 1.0)))


def test_pressure_matches_coolprop(grid, evaluated):
    assert _max_rel(evaluated["p"], grid["p"]) < 1e-6


def test_cv_matches_coolprop(grid, evaluated):
    assert _max_rel(evaluated["cv"], grid["cv"]) < 1e-5


def test_dp_dT_matches_coolprop(grid, evaluated):
    assert _max_rel(evaluated["dpdT"], grid["dpdT"]) < 1e-5


def test_critical_point_of_the_equation_is_the_papers():
    """With the paper's reducing state and coefficients together, the equation's own pressure at
    (T_c, rho_c) is the paper's critical pressure 3.3958 MPa (given to 5 digits), and the
    critical isotherm has a horizontal inflection there: dp/drho and d2p/drho2 vanish, relative
    to the ideal-gas slope R T_c and its scale R T_c / rho_c. A wrong constant or coefficient
    moves both (rho_c off by 1e-3 makes dp/drho ~1e-6 R T_c, d2p/drho2 ~1e-3 R T_c/rho_c)."""
    eos = Span2000()

    def p_of_rho(rho):
        return eos.pressure(span2000.T_C, 1.0 / rho)

    rho_c = span2000.RHO_C
    assert float(p_of_rho(rho_c)) == pytest.approx(span2000.P_C, rel=2e-5)
    slope = float(jax.grad(p_of_rho)(rho_c)) / (span2000.R * span2000.T_C)
    curvature = float(jax.grad(jax.grad(p_of_rho))(rho_c)) / (span2000.R * span2000.T_C / rho_c)
    assert abs(slope) < 1e-6 and abs(curvature) < 1e-4


def test_constants_agree_with_coolprop_to_the_accuracy_of_the_comparison():
    """CoolProp carries the same equation; its constants agree with the paper's to what a state
    point comparison means (~1e-6), whichever CoolProp version is installed (8.0 stored rho_c =
    11.183901 mol/dm^3, 8.1 stores the paper's 11.1839)."""
    molar_mass = CP.PropsSI("molar_mass", "Nitrogen")
    R_cp = CP.PropsSI("gas_constant", "Nitrogen") / molar_mass
    assert span2000.R == pytest.approx(R_cp, rel=1e-9)
    assert span2000.T_C == pytest.approx(CP.PropsSI("T_reducing", "Nitrogen"), rel=1e-9)
    rho_c = CP.PropsSI("rhomolar_reducing", "Nitrogen") * molar_mass
    assert span2000.RHO_C == pytest.approx(rho_c, rel=1e-6)


def test_jit_vmap_and_broadcasting_agree_with_scalar_calls(grid):
    eos = Span2000()
    T, nu = grid["T"][::10], grid["nu"][::10]

    def both(t, v):
        return jnp.stack([eos.pressure(t, v), eos.cv(t, v)], axis=-1)

    scalar_jit = jax.jit(both)
    scalar = np.array([np.asarray(scalar_jit(t, v)) for t, v in zip(T, nu, strict=True)])
    eager = np.asarray(both(T[0], nu[0]))  # no jit at all
    broadcast = np.asarray(jax.jit(both)(T, nu))  # array arguments, elementwise
    vmapped = np.asarray(jax.jit(jax.vmap(both))(T, nu))
    np.testing.assert_allclose(eager, scalar[0], rtol=1e-13)
    np.testing.assert_allclose(broadcast, scalar, rtol=1e-13)
    np.testing.assert_allclose(vmapped, scalar, rtol=1e-13)


def test_higher_derivatives_are_finite_and_symmetric():
    """What the implicit solver does: jacfwd of a function that calls jax.grad of pressure."""
    eos = Span2000()

    @jax.jit
    def derivatives(T, nu):
        d2 = jax.jacfwd(eos.dp_dT, argnums=(0, 1))(T, nu)
        d3 = jax.jacfwd(jax.jacfwd(eos.dp_dT, argnums=0), argnums=1)(T, nu)
        d3_swapped = jax.jacfwd(jax.jacfwd(eos.dp_dT, argnums=1), argnums=0)(T, nu)
        dcv = jax.jacfwd(jax.grad(eos.cv, argnums=0), argnums=1)(T, nu)
        return jnp.stack([*d2, d3, d3_swapped, dcv])

    # ~300 K at 1 MPa and 40 MPa, and 200 K at 60 MPa
    for T, nu in [(300.0, 1.0 / 11.2), (300.0, 1.0 / 360.0), (200.0, 1.0 / 560.0)]:
        d = np.asarray(derivatives(T, nu))
        assert np.all(np.isfinite(d))
        assert d[2] == pytest.approx(d[3], rel=1e-10)


def test_module_never_imports_coolprop():
    tree = ast.parse((ROOT / "jaxacc" / "physics" / "span2000.py").read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not any("CoolProp" in (name or "") for name in names)


def test_json_coefficients_are_reproduced_by_extraction_script():
    """The stored term lists are what the extraction script takes from the installed CoolProp
    (any version that carries Span et al. 2000): the coefficients, molar mass and gas constant,
    not the provenance fields (CoolProp's version) or its reducing density (see the module)."""
    spec = importlib.util.spec_from_file_location(
        "extract_span2000", ROOT / "experiments" / "extract_span2000.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    stored = json.loads((ROOT / "jaxacc" / "data" / "nitrogen_span2000.json").read_text())
    fresh = module.extract()
    for key in ("alpha0", "alphar", "molar_mass", "gas_constant", "T_c"):
        assert fresh[key] == stored[key], key
    assert stored["molar_mass"] == span2000.M and stored["gas_constant"] == span2000.R_MOLAR
    assert fresh["rhomolar_c"] == pytest.approx(span2000.RHOMOLAR_C, rel=1e-6)
