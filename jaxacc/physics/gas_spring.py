"""A gas spring: the gas side of the accumulator driven by a prescribed piston position.

`[input] kind = "position"` (docs/model.md): x(t) comes from a table (`inputs.Position`), so
the piston, friction, fluid and orifice (eqs. 4-15) drop out and only the gas is solved, with
the same physics as `Accumulator`: the equation of state (eq. 2, `gas.AbstractEquationOfState`),
the energy balance with the thermal time constant (eqs. 1 and 3, `gas.temperature_rate`) and,
when their tables are present, the wall node and the leakage extensions.

    V_gas = V_g0 - A x(t),   dV_gas/dt = -A dx/dt   (from the same linear interpolant)

State vector (physical units): T_gas [K], then T_wall [K] with [wall], gas_mass [kg] with
[leakage], then with `energy` (off by default; `sweep` and `montecarlo` switch it on for their
metrics, `solve.metrics`) the bookkeeping integrals [J]:

    W_gas    work done on the gas by the piston, the integral of -p_gas dV_gas/dt
    Q_out    heat from the gas to the wall (eq. 1's Newton term times m c_v, `gas.heat_to_wall`)
    W_leak   flow work carried out by leaked gas, -p_gas nu dm/dt (as for `Accumulator`)
    U_gas    the integral of m du of the gas left in the spring (`gas.internal_energy_rate`)

so that W_gas - Q_out - W_leak - U_gas is zero for an exact solution (`solve.energy`).
Outputs: x, v, p_gas, V_gas, T_amb.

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
    internal_energy_rate,
    specific_volume,
    specific_volume_rate,
    temperature_rate,
)
from .parameters import Parameters

ENERGY_STATES = ("W_gas", "Q_out", "W_leak", "U_gas")  # the bookkeeping integrals (`energy`)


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
    energy: bool = eqx.field(static=True, default=False)

    # What the solver and the writers ask of a model, answered for a gas spring: no piston
    # state (its position is the input), no stiff pair to project.
    @property
    def position_given(self):
        return False

    @property
    def fast_states(self):
        return ()

    @property
    def n_quadratures(self):
        """The trailing bookkeeping integrals: no rate depends on them."""
        return len(ENERGY_STATES) if self.energy else 0

    @property
    def state_names(self):
        names = ("T_gas",)
        if self.wall:
            names += ("T_wall",)
        if self.leakage:
            names += ("gas_mass",)
        if self.energy:
            names += ENERGY_STATES
        return names

    def index(self, name):
        return self.state_names.index(name)

    @classmethod
    def for_parameters(cls, eos, p: Parameters, energy: bool = False):
        """The model whose flags match `p` (as `Accumulator.for_parameters`)."""
        return cls(eos=eos, energy=energy, **_flags(p))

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
        e_ref = self.eos.pressure(t_ref, g.gas_volume / mass) * g.gas_volume  # [J]
        ref = dict(T_gas=t_ref, T_wall=t_ref, gas_mass=mass)
        scales = jnp.stack([ref.get(n, e_ref) for n in self.state_names])
        return Derived(gas_mass=mass, scales=scales)

    def initial_state(self, p: Parameters, d: Derived):
        """Physical initial state: T_gas(0), the wall at the ambient temperature, the charge."""
        t_amb = p.input.ambient_temperature(0.0, p.ambient)
        y = dict(T_gas=self.initial_temperature(p), T_wall=t_amb, gas_mass=d.gas_mass)
        return jnp.stack([jnp.asarray(y.get(n, 0.0), float) for n in self.state_names])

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
        tau = p.gas.thermal_time_constant
        dT = temperature_rate(self.eos, T, nu, dnu, T_wall, tau)
        rates = dict(T_gas=dT)
        heat = None
        if self.wall or self.energy:
            heat = heat_to_wall(self.eos, m, T, nu, T_wall, tau)
        if self.wall:
            rates["T_wall"] = p.wall.temperature_rate(heat, t_amb, T_wall)
        if self.leakage:
            rates["gas_mass"] = dm
        if self.energy:
            rates.update(
                W_gas=p_gas * g.area * v,
                Q_out=heat,
                W_leak=-p_gas * nu * dm,
                U_gas=internal_energy_rate(self.eos, m, T, nu, p_gas, dT, dnu),
            )
        outputs = dict(x=x, v=v, p_gas=p_gas, V_gas=V_gas, T_amb=t_amb)
        return rates, outputs

    def __call__(self, t, y_scaled, args):
        p, d = args
        rates, _ = self.evaluate(t, y_scaled * d.scales, p, d)
        return jnp.stack([jnp.asarray(rates[n], float) for n in self.state_names]) / d.scales


def is_gas_spring(model) -> bool:
    """Whether `model` is a `GasSpring` (a position input) rather than an `Accumulator`."""
    return isinstance(model, GasSpring)
