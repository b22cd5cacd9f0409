"""LuGre friction (`jaxacc.physics.friction`) against its steady state and against a mass on the
seal.

The steady state at a constant sliding velocity comes from integrating the bristle ODE with
scipy; the pre-sliding test integrates m dv/dt = F(t) - F_mu(v, z) with scipy's Radau, the force
ramped slowly up to a constant F. Along a
monotonic quasi-static loading from z = 0, dz/dx = 1 - z / g(0), so under a constant force
F < F_S the piston comes to rest at x = -g(0) ln(1 - F / F_S) (of order F / sigma0: 1.39 F/sigma0
at F = F_S / 2); above F_S it slides away to the velocity where the Stribeck curve equals F.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, optimize

from jaxacc.physics.friction import LuGre

jax.config.update("jax_enable_x64", True)

# The 100 mm config's seal (configs/piston_100mm.toml) and its piston mass [kg].
FC, FS, FV, S0, S1, VD, VS = 150.0, 200.0, 400.0, 1.0e6, 1410.0, 5.0e-3, 5.0e-3
MASS = 2.0
# The force is ramped up over RAMP seconds: a step of force would ring the bristle spring
# (sqrt(sigma0/m) = 707 rad/s) with velocities of F / sqrt(sigma0 m) ~ 0.1 m/s >> v_S, where the
# Stribeck peak is gone, so a force above F_C breaks away dynamically (measured: a 0.8 F_S step
# slides 13 mm in 0.5 s). Between F_C and F_S the ramp must also keep the creep velocity
# dx/dt = g(0) dF/dt / (F_S - F) below v_S (measured: a 0.2 s ramp to 0.8 F_S slides 20 mm).
RAMP = 2.0  # [s]


@pytest.fixture(scope="module")
def lugre():
    return LuGre(*(jnp.asarray(v) for v in (FC, FS, FV, S0, S1, VD, VS)))


def stribeck(v):
    """F_C + (F_S - F_C) exp(-(v/v_S)^2) + F_v v for v > 0, odd in v (closed form)."""
    v = np.asarray(v, float)
    return np.sign(v) * (FC + (FS - FC) * np.exp(-((v / VS) ** 2))) + FV * v


V_SLIDE = np.array([1e-4, 1e-3, 3e-3, 5e-3, 1e-2, 5e-2, 0.3])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_steady_sliding_gives_stribeck_curve(lugre, sign):
    rate = jax.jit(lambda v, z: lugre.bristle_rate(v, z))
    for v in sign * V_SLIDE:
        # integrate dz/dt at fixed v from z = 0 for 40 relaxation lengths g(v) / |v|
        t_end = 40.0 * (FC / S0) / abs(v)
        sol = integrate.solve_ivp(
            lambda t, z, v=v: [float(rate(v, z[0]))],
            (0.0, t_end),
            [0.0],
            method="LSODA",
            rtol=1e-11,
            atol=1e-14,
        )
        z = sol.y[0, -1]
        force = float(lugre.force(v, z))
        assert abs(force - stribeck(v)) < 1e-7 * abs(stribeck(v)), v
    # the module's own steady-state curve agrees too
    vs = sign * V_SLIDE
    np.testing.assert_allclose(
        np.asarray(lugre.stribeck_force(jnp.asarray(vs))), stribeck(vs), rtol=1e-13
    )


def test_friction_is_odd(lugre):
    v = jnp.asarray(np.concatenate([V_SLIDE, [0.0]]))
    z = jnp.asarray(np.linspace(-1.5e-4, 1.5e-4, v.size))
    np.testing.assert_allclose(
        np.asarray(lugre.force(-v, -z)), -np.asarray(lugre.force(v, z)), rtol=0, atol=1e-12
    )


def _push(lugre, force, t_end, ramp=RAMP):
    """A mass on the LuGre seal, from rest, under a force ramped to `force` over `ramp` seconds
    and then held: (x, v, z) over time (scipy Radau)."""

    @jax.jit
    def rhs(t, y):
        x, v, z = y
        f = force * jnp.minimum(t / ramp, 1.0)
        return jnp.stack([v, (f - lugre.force(v, z)) / MASS, lugre.bristle_rate(v, z)])

    jac = jax.jit(jax.jacfwd(rhs, argnums=1))
    sol = integrate.solve_ivp(
        lambda t, y: np.asarray(rhs(t, jnp.asarray(y))),
        (0.0, t_end),
        [0.0, 0.0, 0.0],
        method="Radau",
        rtol=1e-8,
        atol=1e-11,
        jac=lambda t, y: np.asarray(jac(t, jnp.asarray(y))),
    )
    assert sol.success
    return sol


@pytest.mark.parametrize("fraction", [0.5, 0.8])
def test_force_below_breakaway_only_creeps(lugre, fraction):
    force = fraction * FS
    sol = _push(lugre, force, 3.0)
    x, v = sol.y[0], sol.y[1]
    x_rest = -(FS / S0) * np.log(1.0 - fraction)
    print(
        f"\nF = {fraction} F_S: x_max {x.max():.3e} m, x_end {x[-1]:.3e} m, "
        f"closed form {x_rest:.3e} m, F/sigma0 {force / S0:.3e} m"
    )
    assert x.max() < 1.1 * x_rest  # of order F/sigma0 (x_rest = 1.39 F/sigma0 at F_S/2)
    assert abs(x[-1] / x_rest - 1.0) < 0.05
    assert abs(v[-1]) < 1e-6  # at rest


def test_force_above_breakaway_slides(lugre):
    force = 1.2 * FS
    sol = _push(lugre, force, 3.0)
    v_ss = optimize.brentq(lambda v: stribeck(v) - force, 1e-6, 10.0)
    assert sol.y[0, -1] > 100.0 * force / S0
    assert abs(sol.y[1, -1] / v_ss - 1.0) < 1e-3
