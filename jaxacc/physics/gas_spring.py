"""A gas spring: the gas side of the accumulator driven by a prescribed piston position.

`[input] kind = "position"` (docs/model.md): x(t) comes from a table (`inputs.Position`), so
the piston, friction, fluid and orifice (eqs. 4-15) drop out and only the gas is solved, with
the same physics as `Accumulator`: the equation of state (eq. 2, `gas.AbstractEquationOfState`),
the energy balance with the thermal time constant (eqs. 1 and 3, `gas.temperature_rate`) and,
when their tables are present, the wall node and the leakage extensions.

    V_gas = V_g0 - A x(t),   dV_gas/dt = -A dx/dt   (from the same linear interpolant)

State vector (physical units): T_gas [K], then T_wall [K] with [wall], gas_mass [kg] with
[leakage]. Outputs: x, v, p_gas, V_gas, T_amb.

The gas charge is either the precharge (as for the accumulator, `gas.gas_mass`) or
`initial.gas_pressure` at `V_gas(0)` and the initial temperature (`initial.gas_temperature`,
else the ambient temperature at t = 0): the mass whose EOS pressure there equals it.
"""

import equinox as eqx
import jax.numpy as jnp

from .accumulator import Derived
from .gas import (
    AbstractEquationOfState,
    gas_mass,
    heat_to_wall,
    specific_volume,
    specific_volume_rate,
    temperature_rate,
)
from .parameters import Parameters


def _flags(p: Parameters):
    """The static flags of `GasSpring` that follow from which parameters are None."""
    return dict(
        wall=p.wall is not None,
        leakage=p.leakage is not None,
        mass_given=p.gas.mass is not None,
        pressure_given=p.initial.gas_pressure is not None,
        gas_temperature_given=p.initial.gas_temperature is not None,
    )


class GasSpring(eqx.Module):
    """dy/dt = f(t, y; params) of the gas alone, on scaled states (as `Accumulator`)."""

    eos: AbstractEquationOfState
    wall: bool = eqx.field(static=True, default=False)
    leakage: bool = eqx.field(static=True, default=False)
    mass_given: bool = eqx.field(static=True, default=False)
    pressure_given: bool = eqx.field(static=True, default=False)
    gas_temperature_given: bool = eqx.field(static=True, default=False)

    # What the solver and the writers ask of a model, answered for a gas spring: no energy
    # integrals, no piston state (its position is the input), no stiff pair to project.
    @property
    def energy(self):
        return False

    @property
    def position_given(self):
        return False

    @property
    def fast_states(self):
        return ()

    @property
    def n_quadratures(self):
        return 0

    @property
    def state_names(self):
        names = ("T_gas",)
        if self.wall:
            names += ("T_wall",)
        if self.leakage:
            names += ("gas_mass",)
        return names

    def index(self, name):
        return self.state_names.index(name)

    @classmethod
    def for_parameters(cls, eos, p: Parameters):
        """The model whose flags match `p` (as `Accumulator.for_parameters`)."""
        return cls(eos=eos, **_flags(p))

    def _check(self, p: Parameters):
        flags = _flags(p)
        if any(getattr(self, k) != v for k, v in flags.items()):
            raise ValueError(
                f"model flags disagree with the parameters ({flags}): build the "
                "model with GasSpring.for_parameters(eos, params)"
            )

    # --- set-up -----------------------------------------------------------------------------
    def initial_temperature(self, p: Parameters):
        """T_gas(0) [K]: `initial.gas_temperature`, else the ambient temperature at t = 0."""
        if self.gas_temperature_given:
            return p.initial.gas_temperature
        return p.input.ambient_temperature(0.0, p.ambient)

    def derived(self, p: Parameters) -> Derived:
        self._check(p)
        g = p.geometry
        if self.pressure_given:
            T0 = self.initial_temperature(p)
            nu0 = specific_volume(self.eos, T0, p.initial.gas_pressure)
            mass = g.gas_volume_at(p.input(0.0)) / nu0
        else:
            mass = gas_mass(self.eos, p.gas, g.gas_volume, self.mass_given)
        t_ref = p.ambient.temperature
        ref = dict(T_gas=t_ref, T_wall=t_ref, gas_mass=mass)
        return Derived(gas_mass=mass, scales=jnp.stack([ref[n] for n in self.state_names]))

    def initial_state(self, p: Parameters, d: Derived):
        """Physical initial state: T_gas(0), the wall at the ambient temperature, the charge."""
        t_amb = p.input.ambient_temperature(0.0, p.ambient)
        y = dict(T_gas=self.initial_temperature(p), T_wall=t_amb, gas_mass=d.gas_mass)
        return jnp.stack([jnp.asarray(y[n], float) for n in self.state_names])

    # --- the model --------------------------------------------------------------------------
    def evaluate(self, t, y, p: Parameters, d: Derived):
        """Rates of the states and the outputs at time t (eqs. 1-3 with V_gas(t) prescribed).

        `y` is physical. Returns `(rates, outputs)`, both dicts keyed by name.
        """
        s = dict(zip(self.state_names, y, strict=True))
        g = p.geometry
        t_amb = p.input.ambient_temperature(t, p.ambient)
        x, v = p.input(t), p.input.velocity(t)
        T = s["T_gas"]
        T_wall = s["T_wall"] if self.wall else t_amb
        m = s["gas_mass"] if self.leakage else d.gas_mass

        V_gas = g.gas_volume_at(x)
        nu = V_gas / m
        p_gas = self.eos.pressure(T, nu)
        dm = p.leakage.mass_rate(p_gas) if self.leakage else 0.0
        dnu = specific_volume_rate(V_gas, -g.area * v, m, dm)
        rates = dict(
            T_gas=temperature_rate(self.eos, T, nu, dnu, T_wall, p.gas.thermal_time_constant)
        )
        if self.wall:
            heat = heat_to_wall(self.eos, m, T, nu, T_wall, p.gas.thermal_time_constant)
            rates["T_wall"] = p.wall.temperature_rate(heat, t_amb, T_wall)
        if self.leakage:
            rates["gas_mass"] = dm
        outputs = dict(x=x, v=v, p_gas=p_gas, V_gas=V_gas, T_amb=t_amb)
        return rates, outputs

    def __call__(self, t, y_scaled, args):
        p, d = args
        rates, _ = self.evaluate(t, y_scaled * d.scales, p, d)
        return jnp.stack([jnp.asarray(rates[n], float) for n in self.state_names]) / d.scales


def is_gas_spring(model) -> bool:
    """Whether `model` is a `GasSpring` (a position input) rather than an `Accumulator`."""
    return isinstance(model, GasSpring)
