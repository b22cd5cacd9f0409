"""LuGre seal friction (Olsson 1996), paper eqs. (6)-(10).

The bristle deflection z is a state; its rate and the friction force are pure functions of the
relative velocity v [m/s] and z [m]. At a constant sliding velocity the steady state is the
Stribeck curve `stribeck_force`.
"""

import equinox as eqx
import jax
import jax.numpy as jnp


class LuGre(eqx.Module):
    """`[friction]` parameters: F_C, F_S [N], F_v [N s/m], sigma0 [N/m], sigma1 [N s/m],
    v_d, v_S [m/s]."""

    coulomb: jax.Array
    static: jax.Array
    viscous: jax.Array
    stiffness: jax.Array
    damping: jax.Array
    damping_velocity: jax.Array
    stribeck_velocity: jax.Array

    def g(self, v):
        """Eq. (10): g(v) = (F_C + (F_S - F_C) exp(-(v/v_S)^2)) / sigma0 [m]."""
        s = jnp.exp(-((v / self.stribeck_velocity) ** 2))
        return (self.coulomb + (self.static - self.coulomb) * s) / self.stiffness

    def bristle_rate(self, v, z):
        """Eq. (9): dz/dt = v - |v| z / g(v) [m/s]."""
        return v - jnp.abs(v) * z / self.g(v)

    def force(self, v, z):
        """Eqs. (6)-(7): F = sigma0 z + sigma1 exp(-(v/v_d)^2) dz/dt + F_v v [N], opposing v."""
        sigma1 = self.damping * jnp.exp(-((v / self.damping_velocity) ** 2))
        return self.stiffness * z + sigma1 * self.bristle_rate(v, z) + self.viscous * v

    def stribeck_force(self, v):
        """Steady-state friction at constant velocity (dz/dt = 0): sign(v) sigma0 g(v) + F_v v."""
        return jnp.sign(v) * self.stiffness * self.g(v) + self.viscous * v
