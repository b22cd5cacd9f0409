"""The accumulator as a component of a hydraulic circuit: a port in the user's own ODE.

`jaxacc.simulate` drives the accumulator with a prescribed signal. In a circuit the line pressure
at the accumulator's port is itself a state of the circuit (a pressure node fed by a pump, drawn
by a valve), so the accumulator must be a function the user's vector field calls: given the
accumulator's states, the port pressure and the ambient temperature, the state rates and the flow
that enters the accumulator (which the user's node balance subtracts). `Component` is that
function. It calls `Accumulator.evaluate_port`, the very function behind `simulate`'s vector field
(`Accumulator.evaluate` only evaluates the config's input signal first), so there is one copy of
the physics: gas (paper eqs. 1-3), piston (4-5), LuGre friction (6-10), fluid (11) and the orifice
between port and accumulator (12-15).

It is pure and differentiable (JAX): build it inside the function you differentiate when the
parameters you differentiate with respect to enter `derived` (gas mass from the precharge, state
scales), as in the example of `Component`.
"""

from dataclasses import replace
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ..errors import ConfigError
from ..physics.accumulator import Accumulator, Derived, balanced_start
from ..physics.inputs import QUANTITIES
from ..physics.parameters import Parameters


def _no_orifice(path):
    where = f"{path}: " if path else ""
    raise ConfigError(
        f"{where}[orifice]: required for a component with a pressure port (the restriction "
        "between the line and the accumulator's fluid volume)"
    )


class PortResult(NamedTuple):
    """What `Component.__call__` returns.

    rates:   dy/dt of the accumulator's states [physical units per s], in `state_names` order.
    q:       flow into the accumulator through its port [m^3/s] (negative: it discharges).
    outputs: the algebraic outputs by name (`p_gas`, `q`, `p_line`, `F_friction`, `V_gas`,
             `F_stop`, `T_amb`), as in `Solution.outputs`.
    """

    rates: jax.Array
    q: jax.Array
    outputs: dict


class Component(eqx.Module):
    """The accumulator with a port, for use inside a user-written diffrax ODE.

    `Component(model, params)` computes the derived quantities once (gas mass from the precharge,
    state scales); `component(y, p_line, T_amb)` is then a pure function of the accumulator's
    physical states `y` (order `state_names`), the port (line) pressure before the orifice
    `p_line` [Pa] and the ambient temperature `T_amb` [K]. With `quantity="flow"` the second
    argument is the flow into the accumulator [m^3/s] instead (the orifice bypassed, as a flow
    input of `simulate`).

    States span metres to megapascals: solve for `y / component.scales` (as `simulate` does) so
    that one rtol/atol fits all of them.

    Example: the accumulator on a line node of volume V_l fed by a constant flow Q_p, with a
    diffrax implicit solver (the stiff piston-on-oil mode needs one)::

        import diffrax
        import jax
        import jax.numpy as jnp
        import jaxacc
        from .solver import implicit_solver

        cfg = jaxacc.load_config("configs/piston_100mm.toml")
        acc = jaxacc.Component.from_config(cfg, energy=False, balanced=True)
        B, V_l, Q_p, T_amb = 1.5e9, 1e-3, 2e-4, 293.15
        n = len(acc.state_names)

        def rhs(t, y, acc):  # y = (accumulator states / scales, p_line / 1e7)
            p_line = y[n] * 1e7
            out = acc(y[:n] * acc.scales, p_line, T_amb)
            dp_line = B / V_l * (Q_p - out.q)
            return jnp.append(out.rates / acc.scales, dp_line / 1e7)

        p0 = 6e6
        y0 = jnp.append(acc.initial_state(p0, T_amb) / acc.scales, p0 / 1e7)
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs), implicit_solver("Kvaerno5", 1e-6), 0.0, 2.0, None, y0,
            args=acc, saveat=diffrax.SaveAt(ts=jnp.linspace(0.0, 2.0, 201)),
            stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-9),
            max_steps=100_000,
        )
        p_gas = jax.vmap(lambda y: acc(y[:n] * acc.scales, y[n] * 1e7, T_amb).outputs["p_gas"])(
            sol.ys
        )

    Gradients: `jax.grad` of a loss of `sol` with respect to a parameter works when the
    component is built from the traced parameters inside the loss, e.g.
    `acc = jaxacc.Component(cfg.model, jaxacc.parameters.set(cfg.params, "gas.precharge_pressure",
    p0))`. In a process with single-kernel loops (`jaxacc.configure_process`), give that
    diffeqsolve `adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps)`, as
    `jaxacc.solve.default_adjoint` does: with diffrax's default checkpoints the backward pass
    recomputes steps in another code generator's rounding (reverse-mode gradients off by up to
    ~1e-3 relative, measured on the fit loss). For reverse mode through an adaptive solve, pass
    `jaxacc.solve.ReverseSafe(implicit_solver(...))` as the solver: a rejected step whose Newton
    iteration diverged then has zero derivative instead of a NaN (docs/system.md).
    """

    model: Accumulator
    params: Parameters
    derived: Derived
    quantity: str = eqx.field(static=True)

    def __init__(self, model: Accumulator, params: Parameters, quantity: str = "pressure"):
        if quantity not in QUANTITIES:
            raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
        if quantity == "pressure" and params.orifice is None:
            _no_orifice(None)
        self.model = model
        self.params = params
        self.derived = model.derived(params)
        self.quantity = quantity

    @classmethod
    def from_config(
        cls, cfg, quantity: str = "pressure", energy: bool = True, balanced: bool = False
    ) -> "Component":
        """The component of a loaded config (`jaxacc.load_config`). Its `[input]` is not used:
        the port takes its place. `energy=False` drops the energy-bookkeeping integrals from the
        states (a circuit usually does its own bookkeeping). `balanced=True` ignores the config's
        `initial.position`, so that `initial_state` puts the piston where the gas balances the
        port pressure (docs/model.md's default). A pressure port needs the config's `[orifice]`
        (the restriction between the line and the accumulator's fluid volume)."""
        if quantity == "pressure" and cfg.params.orifice is None:
            _no_orifice(cfg.path)
        model, params = replace(cfg.model, energy=energy), cfg.params
        if balanced:
            model, params = balanced_start(model, params)
        return cls(model, params, quantity)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the accumulator's states, the order of `y` and of `PortResult.rates`."""
        return self.model.state_names

    @property
    def scales(self) -> jax.Array:
        """Typical size of each state (`Accumulator.derived`): solve for `y / scales`."""
        return self.derived.scales

    def initial_state(self, port0: ArrayLike, T_amb: ArrayLike) -> jax.Array:
        """Physical initial state for the port value at t = 0 (`p_line` [Pa], or the flow for
        `quantity="flow"`) and the ambient temperature [K]: piston at rest where the gas balances
        the line pressure (unless the config gives `initial.position`), docs/model.md."""
        port0, T_amb = jnp.asarray(port0, float), jnp.asarray(T_amb, float)
        return self.model.initial_state_port(self.params, self.derived, port0, T_amb, self.quantity)

    def __call__(self, y: jax.Array, port: ArrayLike, T_amb: ArrayLike) -> PortResult:
        """Rates, port flow and outputs at the physical state `y` for the port value `port`
        (line pressure [Pa], or flow [m^3/s] for `quantity="flow"`) and ambient temperature
        `T_amb` [K]."""
        rates, outputs = self.model.evaluate_port(
            y, port, T_amb, self.params, self.derived, self.quantity
        )
        rates = jnp.stack([jnp.asarray(rates[n], float) for n in self.state_names])
        q = jnp.asarray(outputs["q"], float)
        outputs = {k: jnp.asarray(v, float) for k, v in outputs.items()}
        return PortResult(rates=rates, q=q, outputs=outputs)
