"""Two-regime orifice of Aman (2011), paper eqs. (12)-(15).

A cubic laminar branch below the transition pressure Delta p_tr and the turbulent square-root
law above it; the coefficients make value and slope continuous at |Delta p| = Delta p_tr
(a2 = 0, so the flow is odd in Delta p).
"""

import equinox as eqx
import jax
import jax.numpy as jnp

from .fluid import Fluid


class Orifice(eqx.Module):
    """`[orifice]` parameters: discharge coefficient C_q [-], area A_o [m^2], transition
    Reynolds number Re [-]."""

    discharge_coefficient: jax.Array
    area: jax.Array
    transition_reynolds: jax.Array

    def flow_coefficient(self, fluid: Fluid):
        """Eq. (13): K = C_q A_o sqrt(2 / rho) [m^3/(s Pa^0.5)]."""
        return self.discharge_coefficient * self.area * jnp.sqrt(2.0 / fluid.density)

    def transition_pressure(self, fluid: Fluid):
        """Eq. (14): Delta p_tr = Re^2 nu_k^2 pi sqrt(rho) / (sqrt(32) C_q K) [Pa]."""
        k = self.flow_coefficient(fluid)
        re, nu = self.transition_reynolds, fluid.kinematic_viscosity
        return (
            re**2
            * nu**2
            * jnp.pi
            * jnp.sqrt(fluid.density)
            / (jnp.sqrt(32.0) * self.discharge_coefficient * k)
        )

    def flow(self, dp, fluid: Fluid):
        """Eqs. (12), (15): volume flow q [m^3/s] for the pressure difference dp [Pa]."""
        k = self.flow_coefficient(fluid)
        dp_tr = self.transition_pressure(fluid)
        a1 = 5.0 * k / (4.0 * jnp.sqrt(dp_tr))
        a3 = -k / (4.0 * dp_tr**2.5)
        laminar = a1 * dp + a3 * dp**3
        # Keep the sqrt argument away from 0 so that its derivative stays finite in the
        # branch jnp.where does not select.
        turbulent = k * jnp.sqrt(jnp.maximum(jnp.abs(dp), dp_tr)) * jnp.sign(dp)
        return jnp.where(jnp.abs(dp) < dp_tr, laminar, turbulent)
