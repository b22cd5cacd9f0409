"""The two-regime orifice (`jaxacc.physics.orifice`, paper eqs. 12-15) against the formulas of
docs/model.md,
with K and Delta p_tr recomputed here from eqs. (13)-(14)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacc.physics.fluid import Fluid
from jaxacc.physics.orifice import Orifice

jax.config.update("jax_enable_x64", True)

CQ, AREA, RE = 0.7, 2.0e-5, 100.0  # configs/piston_100mm.toml
RHO, NU_K = 870.0, 4.6e-5
K = CQ * AREA * math.sqrt(2.0 / RHO)  # eq. (13)
DP_TR = RE**2 * NU_K**2 * math.pi * math.sqrt(RHO) / (math.sqrt(32.0) * CQ * K)  # eq. (14)
A1 = 5.0 * K / (4.0 * math.sqrt(DP_TR))
A3 = -K / (4.0 * DP_TR**2.5)


def laminar(dp):
    return A1 * dp + A3 * dp**3


def laminar_slope(dp):
    return A1 + 3.0 * A3 * dp**2


def turbulent(dp):
    return K * math.sqrt(abs(dp)) * math.copysign(1.0, dp)


def turbulent_slope(dp):
    return K / (2.0 * math.sqrt(abs(dp)))


@pytest.fixture(scope="module")
def model():
    fluid = Fluid(jnp.asarray(1.5e9), jnp.asarray(RHO), jnp.asarray(NU_K))
    orifice = Orifice(jnp.asarray(CQ), jnp.asarray(AREA), jnp.asarray(RE))
    flow = jax.jit(jax.vmap(lambda dp: orifice.flow(dp, fluid)))
    slope = jax.jit(jax.vmap(jax.grad(lambda dp: orifice.flow(dp, fluid))))
    return orifice, fluid, flow, slope


def test_constants_match_eqs_13_14(model):
    orifice, fluid, _, _ = model
    assert abs(float(orifice.flow_coefficient(fluid)) / K - 1.0) < 1e-14
    assert abs(float(orifice.transition_pressure(fluid)) / DP_TR - 1.0) < 1e-14


def test_branches_meet_in_value_and_slope():
    """The a1, a3 of docs/model.md make the branch formulas agree at Delta p_tr (both signs)."""
    for dp in (DP_TR, -DP_TR):
        assert abs(laminar(dp) - turbulent(dp)) < 1e-14 * abs(turbulent(dp))
        assert abs(laminar_slope(dp) - turbulent_slope(dp)) < 1e-13 * turbulent_slope(dp)


def test_flow_is_continuous_across_transition(model):
    """The implementation on both sides of Delta p_tr: value and autodiff slope continuous."""
    _, _, flow, slope = model
    dp = jnp.asarray([DP_TR * (1 - 1e-9), DP_TR * (1 + 1e-9)])
    q = np.asarray(flow(dp))
    s = np.asarray(slope(dp))
    assert abs(q[1] - q[0]) < 1e-8 * q[0]
    assert abs(s[1] - s[0]) < 1e-7 * s[0]
    np.testing.assert_allclose(s, turbulent_slope(DP_TR), rtol=1e-7)


def test_flow_matches_branch_formulas(model):
    _, _, flow, _ = model
    dp = np.concatenate([np.linspace(0.0, 0.999, 50), np.geomspace(1.001, 1e6, 50)]) * DP_TR
    ref = np.array([laminar(d) if d < DP_TR else turbulent(d) for d in dp])
    np.testing.assert_allclose(np.asarray(flow(jnp.asarray(dp))), ref, rtol=1e-13, atol=0.0)


def test_flow_is_odd(model):
    _, _, flow, _ = model
    dp = jnp.asarray(np.geomspace(1e-3, 1e6, 60) * DP_TR)
    np.testing.assert_array_equal(np.asarray(flow(-dp)), -np.asarray(flow(dp)))
    assert float(flow(jnp.zeros(1))[0]) == 0.0


def test_turbulent_far_above_transition(model):
    """Far above Delta p_tr (738 Pa here): q = K sqrt(dp), both signs."""
    _, _, flow, _ = model
    dp = np.array([1e6, 5e6, 30e6])
    assert dp.min() > 1e3 * DP_TR
    np.testing.assert_allclose(np.asarray(flow(jnp.asarray(dp))), K * np.sqrt(dp), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(flow(jnp.asarray(-dp))), -K * np.sqrt(dp), rtol=1e-13)
