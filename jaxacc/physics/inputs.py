"""Input signals of the accumulator: a flow into the port or a line pressure before the orifice,
and the ambient temperature (paper section 3.5, docs/model.md); or a prescribed piston position
(`Position`, a gas spring: docs/model.md, `jaxacc.physics.gas_spring`).

A signal's `quantity` ("flow" [m^3/s] or "pressure" [Pa]) is static: it decides whether the
orifice is in the loop. Steps are right-continuous and report their instant as a jump time so
that the solver stops and restarts there.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

QUANTITIES = ("flow", "pressure", "position")


class Ambient(eqx.Module):
    """`[ambient]`: ambient temperature [K] (overridden by a `T_amb` column of a CSV input)."""

    temperature: jax.Array


class AbstractInput(eqx.Module):
    """u(t): flow or line pressure, and the ambient temperature T_amb(t)."""

    quantity: eqx.AbstractVar[str]

    @abc.abstractmethod
    def __call__(self, t):
        """The input value at time t [s]."""

    def jump_times(self):
        """Instants where the input jumps (the solver restarts there), or None."""
        return None

    def ambient_temperature(self, t, ambient: Ambient):
        """T_amb(t) [K]: the `[ambient]` value unless the input carries its own."""
        return ambient.temperature

    @property
    def length(self) -> int | None:
        """Samples of a tabulated signal, None for a formula."""
        return None

    def padded(self, length: int) -> "AbstractInput":
        """The same signal with its table `length` samples long (`length` >= `self.length`),
        so that runs of different lengths stack into one array (`fitting.loss`); a formula
        is returned as it is."""
        return self

    def __check_init__(self):
        if self.quantity not in QUANTITIES:
            raise ValueError(f"quantity must be one of {QUANTITIES}")


class Sine(AbstractInput):
    """u(t) = offset + amplitude sin(2 pi frequency t) (`flow_sine`, `pressure_sine`)."""

    amplitude: jax.Array
    frequency: jax.Array
    offset: jax.Array
    quantity: str = eqx.field(static=True)

    def __call__(self, t):
        return self.offset + self.amplitude * jnp.sin(2.0 * jnp.pi * self.frequency * t)


class Step(AbstractInput):
    """u(t) = initial for t < time, final from t = time on (`flow_step`, `pressure_step`)."""

    initial: jax.Array
    final: jax.Array
    time: jax.Array
    quantity: str = eqx.field(static=True)

    def __call__(self, t):
        return jnp.where(t >= self.time, self.final, self.initial)

    def jump_times(self):
        return jnp.reshape(self.time, (1,))


class Table(AbstractInput):
    """A tabulated signal (`csv`), linear between samples, held constant outside them; an
    optional `T_amb` column gives the ambient temperature the same way."""

    t: jax.Array
    value: jax.Array
    ambient: jax.Array | None
    quantity: str = eqx.field(static=True)

    def __call__(self, t):
        return jnp.interp(t, self.t, self.value)

    @property
    def length(self):
        return self.t.shape[-1]

    def padded(self, length):
        return _padded(self, ("t", "value", "ambient"), length)

    def ambient_temperature(self, t, ambient: Ambient):
        if self.ambient is None:
            return ambient.temperature
        return jnp.interp(t, self.t, self.ambient)


class Position(AbstractInput):
    """A prescribed piston position x(t) [m] (`[input] kind = "position"`, docs/model.md): linear
    between samples, held constant outside them; its velocity dx/dt [m/s] is the slope of the
    same interpolant (right-continuous at the samples, zero outside the table). An optional
    `T_amb` column gives the ambient temperature as for `Table`."""

    t: jax.Array
    x: jax.Array
    ambient: jax.Array | None
    quantity: str = eqx.field(static=True, default="position")

    def __call__(self, t):
        return jnp.interp(t, self.t, self.x)

    @property
    def length(self):
        return self.t.shape[-1]

    def padded(self, length):
        return _padded(self, ("t", "x", "ambient"), length)

    def velocity(self, t):
        """dx/dt of the linear interpolant at t [m/s]."""
        i = jnp.clip(jnp.searchsorted(self.t, t, side="right") - 1, 0, self.t.shape[-1] - 2)
        slope = (self.x[i + 1] - self.x[i]) / (self.t[i + 1] - self.t[i])
        return jnp.where((t >= self.t[0]) & (t < self.t[-1]), slope, 0.0)

    def ambient_temperature(self, t, ambient: Ambient):
        if self.ambient is None:
            return ambient.temperature
        return jnp.interp(t, self.t, self.ambient)


def _padded(signal, fields, length):
    """`signal` (a table: times `fields[0]`, values the others, None allowed) with `length`
    samples: the added ones 1 s apart after the last time, each value held at its last one.
    Linear between samples and held outside them, the signal (and its slope) is the same at
    every time; the added samples lie after the run, which ends at the last measured time."""
    extra = length - signal.t.shape[-1]
    if extra < 0:
        raise ValueError(f"cannot pad a table of {signal.t.shape[-1]} samples to {length}")
    if extra == 0:
        return signal
    t = jnp.asarray(signal.t)
    later = t[-1] + jnp.arange(1, extra + 1, dtype=t.dtype)
    values = {fields[0]: jnp.concatenate([t, later])}
    for name in fields[1:]:
        v = getattr(signal, name)
        if v is not None:
            v = jnp.asarray(v)
            values[name] = jnp.concatenate([v, jnp.full(extra, v[-1], v.dtype)])
    return eqx.tree_at(
        lambda s: [getattr(s, k) for k in values], signal, [values[k] for k in values]
    )
