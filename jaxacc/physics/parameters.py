"""The one parameter pytree shared by simulate, sweep, Monte Carlo and fit.

Every number a user may sweep, sample or fit is a leaf, named by its dotted config key
(`friction.coulomb`); `get` and `set` are the only ways code reaches a leaf by name. A table the
config leaves out (`[wall]`, `[leakage]`, `[orifice]`) or a value it does not give (`gas.mass`,
`initial.position`, ...) is None, as equinox does for an optional bias: it is no leaf and no key.
Choices that change the shape of the computation (gas model, input kind) live in the static
`Accumulator`, whose extension flags follow from the None values (`Accumulator.for_parameters`).
"""

from collections.abc import Mapping
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ..errors import ConfigError
from .fluid import Fluid
from .friction import LuGre
from .gas import Gas
from .inputs import AbstractInput, Ambient
from .orifice import Orifice
from .piston import EndStops, Geometry


class Initial(eqx.Module):
    """`[initial]`: piston position [m] and gas temperature [K], each None unless the config
    gives it (then the defaults of docs/model.md apply, see `Accumulator`); and, for a gas
    spring only (`GasSpring`, docs/model.md), the gas pressure at t = 0 [Pa] that sets the
    charge instead of the precharge."""

    position: jax.Array | None
    gas_temperature: jax.Array | None
    gas_pressure: jax.Array | None = None


class Wall(eqx.Module):
    """`[wall]` (extension): wall heat capacity C_w [J/K], wall-ambient conductance G_a [W/K]."""

    heat_capacity: jax.Array
    ambient_conductance: jax.Array

    def temperature_rate(self, heat, t_amb, T_wall):
        """dT_wall/dt [K/s]: the heat from the gas `heat` [W] plus the conductance to the
        ambient, over the wall's heat capacity."""
        return (heat + self.ambient_conductance * (t_amb - T_wall)) / self.heat_capacity


class Leakage(eqx.Module):
    """`[leakage]` (extension): leak coefficient k [kg/(s Pa)], outside pressure [Pa]."""

    coefficient: jax.Array
    outside_pressure: jax.Array

    def mass_rate(self, p_gas):
        """dm/dt [kg/s] of the gas at pressure `p_gas` [Pa] leaking to the outside pressure."""
        return -self.coefficient * (p_gas - self.outside_pressure)


class Parameters(eqx.Module):
    """All numeric inputs of one simulation, one field per config table."""

    geometry: Geometry
    gas: Gas
    friction: LuGre | None  # None for a position input (a gas spring: no piston dynamics)
    fluid: Fluid | None  # likewise
    orifice: Orifice | None  # None: no [orifice] table (a flow input needs none)
    stops: EndStops | None  # likewise
    ambient: Ambient
    initial: Initial
    input: AbstractInput
    wall: Wall | None  # None: [wall] is off
    leakage: Leakage | None  # None: [leakage] is off


def _split(params, key):
    if key not in keys(params):
        raise ConfigError(
            f"{key!r} is not a numeric parameter of this config (use a dotted key such as "
            "'friction.coulomb')"
        )
    table, name = key.split(".")
    return table, name


def keys(params: Parameters) -> list[str]:
    """Every dotted key of a numeric leaf (scalars only: tabulated inputs are not keys; None
    values and absent tables are not keys)."""
    out = []
    for table in Parameters.__dataclass_fields__:
        block = getattr(params, table)
        if block is None:
            continue
        for name, field in block.__dataclass_fields__.items():
            value = getattr(block, name)
            if field.metadata.get("static", False) or value is None:
                continue
            if jnp.ndim(value) == 0:
                out.append(f"{table}.{name}")
    return out


def get(params: Parameters, key: str) -> Any:
    """The leaf named by a dotted key."""
    table, name = _split(params, key)
    return getattr(getattr(params, table), name)


# `set` shadows the builtin in this module: it mirrors `get`
def set(params: Parameters, key: str, value: ArrayLike) -> Parameters:
    """A copy of `params` with the leaf named by `key` replaced by `value`."""
    table, name = _split(params, key)
    value = jnp.asarray(value, float)
    return eqx.tree_at(lambda p: getattr(getattr(p, table), name), params, value)


def set_many(params: Parameters, values: Mapping[str, ArrayLike]) -> Parameters:
    """Apply `set` for each `{key: value}`."""
    for key, value in values.items():
        params = set(params, key, value)
    return params
