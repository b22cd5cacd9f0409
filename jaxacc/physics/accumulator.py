"""The vector field: the paper's Figure 3 assembled from its subsystems.

`Accumulator` holds every static choice (equation of state, extensions, which initial values the
config gave); the numbers come in as a `Parameters` pytree. States are scaled in one place
(`Accumulator.scales`) so that one rtol/atol means the same for metres, kelvin and pascals.

State vector (physical units), in this order:
    x [m], v [m/s], z [m], T [K], p_hyd [Pa]       base model, docs/model.md
    T_wall [K]                                      with [wall]
    gas_mass [kg]                                   with [leakage]
    E_in, Q_out, W_friction, W_orifice, W_stops, W_leak, U_gas, E_fluid [J]
                                                    energy bookkeeping (integrals), if `energy`
    Q_ambient [J]                                   heat wall -> ambient, if `energy` and [wall]
"""

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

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
from .piston import G, acceleration

BASE_STATES = ("x", "v", "z", "T_gas", "p_hyd")
ENERGY_STATES = (
    "E_in",  # work done on the accumulator through its port (line side with an orifice)
    "Q_out",  # heat from the gas to the wall / ambient
    "W_friction",  # work dissipated by seal friction
    "W_orifice",  # work dissipated in the orifice
    "W_stops",  # work dissipated by the end-stop dampers
    "W_leak",  # flow work carried out by leaked gas
    "U_gas",  # integral of m du of the gas left in the accumulator (its internal-energy
    # change when no gas leaks)
    "E_fluid",  # elastic energy taken up by compressing the fluid
)
WALL_ENERGY_STATES = ("Q_ambient",)  # heat from the wall to the ambient (with [wall])


def _flags(p: Parameters):
    """The static flags of `Accumulator` that follow from which parameters are None."""
    return dict(
        wall=p.wall is not None,
        leakage=p.leakage is not None,
        mass_given=p.gas.mass is not None,
        position_given=p.initial.position is not None,
        gas_temperature_given=p.initial.gas_temperature is not None,
    )


def balanced_start(model: "Accumulator", p: Parameters):
    """`(model, params)` with `initial.position` not given (None), so that the piston starts
    where the gas balances the input at t = 0 (docs/model.md's default for a line pressure):
    the flags follow the parameters (`Accumulator.for_parameters`)."""
    p = eqx.tree_at(lambda q: q.initial.position, p, None, is_leaf=lambda x: x is None)
    return Accumulator.for_parameters(model.eos, p, energy=model.energy), p


class Derived(eqx.Module):
    """Quantities computed once per simulation from the parameters (traced, differentiable)."""

    gas_mass: jax.Array  # initial gas mass [kg]
    scales: jax.Array  # state scales, same layout as the state vector


class Accumulator(eqx.Module):
    """The ODE of the accumulator, dy/dt = f(t, y; params), on scaled states."""

    eos: AbstractEquationOfState
    wall: bool = eqx.field(static=True, default=False)
    leakage: bool = eqx.field(static=True, default=False)
    energy: bool = eqx.field(static=True, default=True)
    mass_given: bool = eqx.field(static=True, default=False)
    position_given: bool = eqx.field(static=True, default=False)
    gas_temperature_given: bool = eqx.field(static=True, default=False)

    @property
    def state_names(self) -> tuple[str, ...]:
        names = BASE_STATES
        if self.wall:
            names += ("T_wall",)
        if self.leakage:
            names += ("gas_mass",)
        if self.energy:
            names += ENERGY_STATES
            if self.wall:
                names += WALL_ENERGY_STATES
        return names

    @property
    def fast_states(self):
        """The stiff pair: piston velocity and fluid pressure (eqs. 4-5 and 11), the ~kHz
        piston-on-oil mode. Their rates amplify state errors (dp_hyd/dt = B/V_hyd (q - A v)),
        so the saved samples solve them from the interpolant's slope
        (`jaxacc.solve.dense.project`)."""
        return ("v", "p_hyd")

    @property
    def n_quadratures(self):
        """How many trailing states are pure integrals (the energy bookkeeping): no rate
        depends on them, so the implicit solver may treat them as quadratures."""
        return sum(n in ENERGY_STATES + WALL_ENERGY_STATES for n in self.state_names)

    def index(self, name: str) -> int:
        return self.state_names.index(name)

    @classmethod
    def for_parameters(
        cls, eos: AbstractEquationOfState, p: Parameters, energy: bool = True
    ) -> "Accumulator":
        """The model whose flags match `p`: an extension is on when its table is present, a
        value is given when it is not None (`config.from_dict`, `jaxacc.io.measurements`)."""
        return cls(eos=eos, energy=energy, **_flags(p))

    def _check(self, p: Parameters):
        """Raise (at trace time) when the flags disagree with the parameters' None values."""
        flags = _flags(p)
        if any(getattr(self, k) != v for k, v in flags.items()):
            raise ValueError(
                f"model flags disagree with the parameters ({flags}): build the "
                "model with Accumulator.for_parameters(eos, params)"
            )

    # --- set-up -----------------------------------------------------------------------------
    def derived(self, p: Parameters) -> Derived:
        self._check(p)
        g = p.geometry
        mass = gas_mass(self.eos, p.gas, g.gas_volume, self.mass_given)
        t_ref = p.ambient.temperature
        p_ref = (
            p.gas.precharge_pressure
            if not self.mass_given
            else (self.eos.pressure(t_ref, g.gas_volume / mass))
        )
        # Any: p_ref is the (Optional-typed) precharge pressure where the mass is not given
        ref: dict[str, Any] = dict(
            x=g.stroke,
            v=p.friction.stribeck_velocity,
            z=p.friction.static / p.friction.stiffness,
            T_gas=t_ref,
            p_hyd=p_ref,
            T_wall=t_ref,
            gas_mass=mass,
        )
        e_ref = p_ref * g.gas_volume
        scales = jnp.stack([ref.get(n, e_ref) for n in self.state_names])
        return Derived(gas_mass=mass, scales=scales)

    def initial_state(self, p: Parameters, d: Derived) -> jax.Array:
        """Physical initial state: piston at rest, z = 0, force balance without friction, for
        the config's input at t = 0 (`initial_state_port`)."""
        u0, t_amb0 = p.input(0.0), p.input.ambient_temperature(0.0, p.ambient)
        return self.initial_state_port(p, d, u0, t_amb0, p.input.quantity)

    def initial_state_port(self, p: Parameters, d: Derived, u0, t_amb, quantity: str):
        """Physical initial state for the port input `u0` (line pressure [Pa] or flow [m^3/s],
        by `quantity`) and ambient temperature `t_amb` [K] at the start (docs/model.md)."""
        g = p.geometry
        T0 = p.initial.gas_temperature if self.gas_temperature_given else t_amb
        if self.position_given:
            x0 = p.initial.position
        elif quantity == "flow":
            x0 = jnp.zeros(())
        else:
            target = jnp.maximum(u0 - g.weight_pressure, 1.0)
            nu = specific_volume(self.eos, T0, target)
            x0 = jnp.clip(g.gas_volume_at(0.0) / g.area - d.gas_mass * nu / g.area, 0.0, g.stroke)
        nu0 = g.gas_volume_at(x0) / d.gas_mass
        p_hyd0 = self.eos.pressure(T0, nu0) + g.weight_pressure
        y = dict(x=x0, v=0.0, z=0.0, T_gas=T0, p_hyd=p_hyd0, T_wall=t_amb, gas_mass=d.gas_mass)
        return jnp.stack([jnp.asarray(y.get(n, 0.0), float) for n in self.state_names])

    # --- the model --------------------------------------------------------------------------
    def evaluate(self, t, y, p: Parameters, d: Derived):
        """Rates of every state and the algebraic outputs at time t, with the config's input
        signal: the port function `evaluate_port` with u(t) and T_amb(t) evaluated here.

        `y` is physical. Returns `(rates, outputs)`, both dicts keyed by name.
        """
        u, t_amb = p.input(t), p.input.ambient_temperature(t, p.ambient)
        return self.evaluate_port(y, u, t_amb, p, d, p.input.quantity)

    def evaluate_port(self, y, u, t_amb, p: Parameters, d: Derived, quantity: str):
        """Rates of every state and the algebraic outputs, from one pass over the subsystems,
        for a given port input: `u` is the line pressure before the orifice [Pa] when
        `quantity` is "pressure", the flow into the accumulator [m^3/s] when it is "flow";
        `t_amb` the ambient temperature [K]. No time dependence of its own: the one vector
        field behind `simulate` (via `evaluate`) and `jaxacc.solve.component` (a port in a circuit).

        `y` is physical. Returns `(rates, outputs)`, both dicts keyed by name.
        """
        s = dict(zip(self.state_names, y, strict=True))
        g = p.geometry
        x, v, z, T, p_hyd = (s[n] for n in BASE_STATES)
        T_wall = s["T_wall"] if self.wall else t_amb
        m = s["gas_mass"] if self.leakage else d.gas_mass

        # Gas (eqs. 1-3)
        V_gas = g.gas_volume_at(x)
        nu = V_gas / m
        p_gas = self.eos.pressure(T, nu)
        dm = p.leakage.mass_rate(p_gas) if self.leakage else 0.0
        dnu = specific_volume_rate(V_gas, -g.area * v, m, dm)
        dT = temperature_rate(self.eos, T, nu, dnu, T_wall, p.gas.thermal_time_constant)

        # Orifice (eqs. 12-15) or flow input
        if quantity == "pressure":
            p_line = u
            q = p.orifice.flow(p_line - p_hyd, p.fluid)  # pyright: ignore[reportArgumentType]
        else:
            p_line = jnp.nan
            q = u

        # Friction (eqs. 6-10), end stops, piston (eqs. 4-5), fluid (eq. 11)
        dz = p.friction.bristle_rate(v, z)
        f_mu = p.friction.force(v, z)
        f_stop = p.stops.force(x, v, g.stroke)
        dv = acceleration(g, p_hyd, p_gas, f_mu, f_stop)
        V_hyd = g.fluid_volume_at(x)
        dp = p.fluid.pressure_rate(q, g.area * v, V_hyd)

        rates = dict(x=v, v=dv, z=dz, T_gas=dT, p_hyd=dp)
        heat = None
        if self.wall or self.energy:
            heat = heat_to_wall(self.eos, m, T, nu, T_wall, p.gas.thermal_time_constant)
        if self.wall:
            rates["T_wall"] = p.wall.temperature_rate(heat, t_amb, T_wall)
        if self.leakage:
            rates["gas_mass"] = dm
        if self.energy:
            dstop_el = jax.grad(p.stops.elastic_energy)(x, g.stroke) * v
            rates.update(
                E_in=(p_line if quantity == "pressure" else p_hyd) * q,
                Q_out=heat,
                W_friction=f_mu * v,
                W_orifice=(p_line - p_hyd) * q if quantity == "pressure" else 0.0,
                W_stops=-f_stop * v - dstop_el,
                W_leak=-p_gas * nu * dm,
                U_gas=internal_energy_rate(self.eos, m, T, nu, p_gas, dT, dnu),
                E_fluid=p_hyd * V_hyd / p.fluid.bulk_modulus * dp,
            )
            if self.wall:
                rates["Q_ambient"] = p.wall.ambient_conductance * (T_wall - t_amb)
        outputs = dict(
            p_gas=p_gas,
            q=q,
            p_line=p_line,
            F_friction=f_mu,
            V_gas=V_gas,
            F_stop=f_stop,
            T_amb=t_amb,
        )
        return rates, outputs

    def stored_energy(self, y, p: Parameters):
        """Mechanical energy stored outside the integrals: piston kinetic and potential energy,
        end-stop springs [J]."""
        s = dict(zip(self.state_names, y, strict=True))
        g = p.geometry
        x, v = s["x"], s["v"]
        return (
            0.5 * g.piston_mass * v**2
            + g.piston_mass * G * jnp.sin(g.inclination) * x
            + p.stops.elastic_energy(x, g.stroke)
        )

    def __call__(self, t, y_scaled, args):
        p, d = args
        rates, _ = self.evaluate(t, y_scaled * d.scales, p, d)
        return jnp.stack([jnp.asarray(rates[n], float) for n in self.state_names]) / d.scales
