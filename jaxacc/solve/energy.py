"""Energy bookkeeping of a finished run (docs/model.md, energy balance): what went
in, what was dissipated, what is stored, and the residual."""

import jax
import jax.numpy as jnp

from ..physics.accumulator import Accumulator
from ..physics.gas_spring import GasSpring
from ..physics.parameters import Parameters
from .solution import Solution


def gas_spring_balance(model: GasSpring, sol: Solution) -> dict[str, jax.Array]:
    """Energy bookkeeping of a gas spring at the end of the run [J] (`GasSpring.energy`):

    residual = W_gas - heat out - leak work - change of gas internal energy,

    the gas alone (with [wall], `heat_out` is the heat from the gas to the wall). With the
    position prescribed, eq. (1)'s rates make it vanish identically: it is round-off (a check
    of the bookkeeping's rates), not an integration error as for the accumulator."""
    if not model.energy:
        raise ValueError("energy bookkeeping is off for this model")
    s = sol.states
    out = {k: s[k][-1] for k in ("W_gas", "Q_out", "W_leak", "U_gas")}
    return dict(
        work_in=out["W_gas"],
        heat_out=out["Q_out"],
        leak_work=out["W_leak"],
        gas_internal_energy_change=out["U_gas"],
        work_moved=jnp.sum(jnp.abs(jnp.diff(s["W_gas"]))),
        energy_balance_residual=out["W_gas"] - out["Q_out"] - out["W_leak"] - out["U_gas"],
    )


def energy_balance(model: Accumulator, params: Parameters, sol: Solution) -> dict[str, jax.Array]:
    """Energy bookkeeping at the end of the run [J].

    Residual = E_in - (heat out + friction + orifice + stop damping + leak work)
               - (change of gas internal energy + fluid elastic energy + piston kinetic and
                  potential energy + stop spring energy).
    With [wall], "heat out" is the heat from the wall to the ambient plus the heat stored in
    the wall, C_w ΔT_wall, so the balance spans gas, wall and ambient (`heat_out` stays the heat
    from the gas to the wall).
    Zero for an exact solution; its size measures the integration error.
    """
    if not model.energy:
        raise ValueError("energy bookkeeping is off for this model")
    s = sol.states
    ys = jnp.stack([s[n] for n in model.state_names], axis=-1)
    mech = model.stored_energy(ys[-1], params) - model.stored_energy(ys[0], params)
    out = {
        k: s[k][-1]
        for k in (
            "E_in",
            "Q_out",
            "W_friction",
            "W_orifice",
            "W_stops",
            "W_leak",
            "U_gas",
            "E_fluid",
        )
    }
    heat = out["Q_out"]
    wall = {}
    if model.wall:
        # [wall]: the balance spans gas, wall and ambient; Q_out (gas -> wall) is replaced by the
        # heat the wall gives to the ambient plus the heat it stores, C_w (T_wall - T_wall(0)).
        wall = dict(
            wall_heat_out=s["Q_ambient"][-1],
            wall_energy_change=params.wall.heat_capacity * (s["T_wall"][-1] - s["T_wall"][0]),
        )
        heat = wall["wall_heat_out"] + wall["wall_energy_change"]
    losses = heat + out["W_friction"] + out["W_orifice"] + out["W_stops"] + out["W_leak"]
    stored = out["U_gas"] + out["E_fluid"] + mech
    residual = out["E_in"] - losses - stored
    moved = jnp.sum(jnp.abs(jnp.diff(s["E_in"])))
    return dict(
        **wall,
        energy_in=out["E_in"],
        heat_out=out["Q_out"],
        friction_work=out["W_friction"],
        orifice_work=out["W_orifice"],
        stop_work=out["W_stops"],
        leak_work=out["W_leak"],
        gas_internal_energy_change=out["U_gas"],
        fluid_energy_change=out["E_fluid"],
        mechanical_energy_change=mech,
        energy_moved=moved,
        energy_balance_residual=residual,
    )
