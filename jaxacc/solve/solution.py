"""What a simulation returns and how it is asked for: the status codes (`Status`, one enumeration
with a message per code, in the manner of `diffrax.RESULTS`), the horizon and solver settings
(`Settings`) and the saved trajectory (`Solution`)."""

import enum
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


class Status(enum.IntEnum):
    """Status code of a simulation (per member of a batch), each with its message.

    In the manner of `diffrax.RESULTS`: one enumeration, a message per code (`Status(c).message`),
    compared and stored as plain integers (`jnp.where(..., Status.OK, ...)`, CSV `status`
    columns). The codes before the first step (`PRECHARGE`, `INITIAL_STATE`, `FIRST_NEWTON`)
    name what failed when the solver never took a step, instead of the diffrax result that
    follows from it. `INVALID` marks a batch member that breaks a config rule and was not
    simulated (its message is the rule's, see `io.schema.member_errors`). docs/errors.md lists them.
    """

    message: str  # what the code means, for people (set per member by __new__)

    def __new__(cls, value, message):
        obj = int.__new__(cls, value)
        obj._value_ = value
        obj.message = message
        return obj

    OK = 0, "ok"
    STEP_LIMIT = 1, "step limit reached (simulation.max_steps)"
    NEWTON = 2, "Newton divergence in the implicit solver"
    CAVITATION = 3, "cavitation: p_hyd fell below zero"
    NONFINITE = 4, "non-finite state"
    FAILURE = 5, "solver failure"
    INVALID = 6, "invalid parameters (breaks a config rule; not simulated)"
    PRECHARGE = 7, "precharge solve failed: no gas mass for this precharge pressure and temperature"
    INITIAL_STATE = (
        8,
        (
            "invalid initial state: position outside the stroke, or a non-finite or non-positive "
            "pressure at t = 0"
        ),
    )
    FIRST_NEWTON = 9, "first Newton solve failed: the solver could not take a first step"


# Derived view for callers that index by integer code (`STATUS[3]`); `Status` is the source.
STATUS = {int(s): s.message for s in Status}


class Settings(eqx.Module):
    """`[simulation]`: horizon, saving and solver, all static (they shape the compiled code)."""

    duration: float = eqx.field(static=True)
    sample_rate: float = eqx.field(static=True)
    solver: str = eqx.field(static=True, default="Kvaerno5")
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-9)
    max_steps: int = eqx.field(static=True, default=200_000)
    dense_output: str = eqx.field(static=True, default="projected")  # see `jaxacc.solve.dense`

    @property
    def n_samples(self) -> int:
        """Number of saved samples: every 1/sample_rate from 0, and a last one at `duration`."""
        whole, extra = _intervals(self.duration, self.sample_rate)
        return whole + 1 + extra

    @property
    def ends_on_grid(self) -> bool:
        """Whether `duration` is a whole number of sample intervals (no shorter last one)."""
        return _intervals(self.duration, self.sample_rate)[1] == 0

    @property
    def ts(self) -> jax.Array:
        """Save times [s]: k / sample_rate from 0, the last one at `duration`.

        When `duration` is not a whole number of sample intervals, the samples at k / sample_rate
        are followed by one at `duration` itself (a shorter last interval): the run covers the
        horizon that was asked for, never less (docs/errors.md, "Horizon").
        """
        return jnp.asarray(self.sample_times)

    @property
    def sample_times(self) -> np.ndarray:
        """`ts` as a numpy array (static: known before tracing)."""
        whole, extra = _intervals(self.duration, self.sample_rate)
        ts = np.arange(whole + 1) / self.sample_rate
        return np.append(ts, self.duration) if extra else ts


def _intervals(duration, sample_rate):
    """`(whole, extra)`: the number of whole sample intervals in `duration`, and 1 when a
    shorter interval is left over (0 when duration x sample_rate is whole to 1e-9)."""
    k = duration * sample_rate
    n = round(k)
    if abs(k - n) <= 1e-9 * max(1.0, k):
        return int(n), 0
    return int(math.floor(k)), 1


class Solution(eqx.Module):
    """A simulation result: saved states and outputs (physical units), solver statistics and a
    status code (see `Status`). `series(name)` reads any named series."""

    ts: jax.Array
    states: dict[str, jax.Array]
    outputs: dict[str, jax.Array]
    status: jax.Array
    steps: jax.Array
    rejected_steps: jax.Array

    @property
    def names(self) -> tuple[str, ...]:
        """Every series name `series` accepts: "t", the states, then the outputs."""
        return ("t", *self.states, *self.outputs)

    def series(self, name: str) -> jax.Array:
        """The saved series `name`: "t", a state (`x`, `p_hyd`, ...) or an output (`p_gas`,
        `q`, ...), in physical units, shape `[n_t]` (`[..., n_t]` for a batch)."""
        if name == "t":
            return self.ts
        if name in self.states:
            return self.states[name]
        if name in self.outputs:
            return self.outputs[name]
        raise KeyError(
            f"{name!r} is not a series of this solution (known: {', '.join(self.names)})"
        )
