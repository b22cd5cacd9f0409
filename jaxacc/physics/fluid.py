"""Hydraulic fluid volume with constant bulk modulus, paper eq. (11)."""

import equinox as eqx
import jax


class Fluid(eqx.Module):
    """`[fluid]` parameters: bulk modulus B [Pa], density rho [kg/m^3], kinematic viscosity
    [m^2/s] (the last two are used by the orifice)."""

    bulk_modulus: jax.Array
    density: jax.Array
    kinematic_viscosity: jax.Array

    def pressure_rate(self, q, dV_dt, volume):
        """Eq. (11): dp_hyd/dt = (B / V_hyd) (q - dV_hyd/dt) [Pa/s]."""
        return self.bulk_modulus / volume * (q - dV_dt)
