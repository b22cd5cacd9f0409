"""Accumulator geometry, piston dynamics and end stops, paper eqs. (4)-(5).

Sign convention (docs/model.md): x = 0 at the fluid-side end (gas volume largest), x = L at
full stroke (gas volume = gas dead volume).
"""

import equinox as eqx
import jax
import jax.numpy as jnp

G = 9.80665  # standard gravity [m/s^2]


class Geometry(eqx.Module):
    """`[geometry]` parameters [m, m^3, kg, rad]; area and stroke are derived, so a diameter
    sweep changes both."""

    piston_diameter: jax.Array
    gas_volume: jax.Array
    gas_dead_volume: jax.Array
    fluid_dead_volume: jax.Array
    piston_mass: jax.Array
    inclination: jax.Array

    @property
    def area(self):
        """A = pi D^2 / 4 [m^2]."""
        return jnp.pi * self.piston_diameter**2 / 4.0

    @property
    def stroke(self):
        """L = (V_g0 - V_dead) / A [m]."""
        return (self.gas_volume - self.gas_dead_volume) / self.area

    def gas_volume_at(self, x):
        """V_gas = V_g0 - A x [m^3]."""
        return self.gas_volume - self.area * x

    def fluid_volume_at(self, x):
        """V_hyd = V_f0 + A x [m^3]."""
        return self.fluid_dead_volume + self.area * x

    @property
    def weight_pressure(self):
        """m_p g sin(theta) / A [Pa]: the pressure step the piston's weight adds across it."""
        return self.piston_mass * G * jnp.sin(self.inclination) / self.area


class EndStops(eqx.Module):
    """`[stops]`: a Hunt-Crossley contact at both ends of the stroke.

    With penetration delta (= -x below 0, x - L beyond L) and penetration rate delta_dot,
    F = k delta (1 + beta delta_dot), clipped at zero so the stop only pushes. The force is
    continuous at contact (it starts from zero), dissipative through beta, and vanishes inside
    [0, L]. `stiffness` k [N/m], `damping` beta [s/m] (Hunt & Crossley 1975; beta ~ 1.5 (1 - e)
    / v_impact for a coefficient of restitution e).
    """

    stiffness: jax.Array
    damping: jax.Array

    def force(self, x, v, stroke):
        """End-stop force on the piston [N], positive towards +x."""
        low = jnp.maximum(-x, 0.0)  # penetration below x = 0, rate -v
        high = jnp.maximum(x - stroke, 0.0)  # penetration beyond x = L, rate +v
        f_low = jnp.maximum(self.stiffness * low * (1.0 - self.damping * v), 0.0)
        f_high = jnp.maximum(self.stiffness * high * (1.0 + self.damping * v), 0.0)
        return f_low - f_high

    def elastic_energy(self, x, stroke):
        """Energy stored in the stop spring, k delta^2 / 2 [J]."""
        low = jnp.maximum(-x, 0.0)
        high = jnp.maximum(x - stroke, 0.0)
        return 0.5 * self.stiffness * (low**2 + high**2)


def acceleration(geometry: Geometry, p_hyd, p_gas, friction, stop):
    """Eqs. (4)-(5) with the end stops and the weight along the axis [m/s^2]."""
    m = geometry.piston_mass
    net = (p_hyd - p_gas) * geometry.area - friction + stop
    return net / m - G * jnp.sin(geometry.inclination)
