"""Design metrics of one simulation, as plain scalars (what `sweep` and `montecarlo` tabulate).

`design_metrics(model, params, sol)` is pure and jittable, so it runs inside the vmapped batch
call (see `batch`) and only these scalars, not the trajectories, leave the device. Definitions
(SI units; "cycle" means one period of a sine input, and the whole run for any other input):

- `p_gas_max`, `p_gas_min`, `p_hyd_max`, `p_hyd_min` [Pa], `T_gas_max`, `T_gas_min` [K]:
  extremes over the saved samples.
- `x_max`, `x_min` [m]; `stroke_used` [m]: `x_max - x_min`; `stroke_fraction` [-]: that over
  the stroke L (docs/model.md).
- `energy_stored` [J]: the port work between the instants of the cycle's pressure extremes,
  `|E_in(t at p_hyd max) - E_in(t at p_hyd min)|`, i.e. the hydraulic energy the accumulator
  takes up while charging from its lowest to its highest pressure (for a flow input `E_in` is
  the integral of `p_hyd q`; with an orifice it is `p_line q`, so orifice losses count as input).
- `heat_loss_per_cycle` [J]: heat from the gas to the wall (`Q_out`, paper eq. 1's
  `(T_wall - T)/tau` term times `m c_v`) over the *last full cycle* of the run, [t_end - 1/f,
  t_end] (`last_cycle`): the start-up, in which the gas first settles from its initial
  temperature, is not averaged in. Over a run shorter than one period, the run's heat scaled
  to a period; for a non-sine input, the whole run.
- `friction_loss_per_cycle` [J]: seal friction work `∫ F_mu v dt` (eqs. 6-10) over the last
  full cycle, likewise.
- `cycle_efficiency` [-]: energy given back through the port over energy taken in, both over
  the whole run: with the signed port work `E_in` and its total variation `M = Σ|ΔE_in|`
  between saved samples, taken in = (M + E_in)/2 and given back = (M - E_in)/2. For a run over
  whole sine periods this is the round-trip efficiency (1 for a lossless accumulator).
- `energy_in`, `heat_out`, `friction_work`, `orifice_work`, `energy_balance_residual` [J]: as
  in `summary.json` (`solve.energy_balance`), over the whole run.

These need the energy-bookkeeping states (`Accumulator.energy`, on by default).

A gas spring (a position input, `GasSpring`) has no hydraulic side, piston dynamics or
friction: its metrics (`GAS_SPRING_NAMES`) are the gas's alone, and none of the above that needs
p_hyd, the port, friction or the stroke is reported for it; nor is x (the input). `p_gas_*`,
`T_gas_*` and `heat_loss_per_cycle` as above (a position table is not a sine: the whole run),
and, from the gas spring's bookkeeping (`GasSpring.energy`, switched on by `with_bookkeeping`):

- `cycle_efficiency` [-]: work the gas gives back to the piston over the work the piston does
  on it, over the whole run (as above with the piston work W_gas in place of the port work): 1
  for an adiabatic or isothermal spring, below 1 by the heat-exchange hysteresis.
- `work_in`, `heat_out`, `leak_work` [J]: net piston work on the gas, heat from the gas to the
  wall, flow work of leaked gas (`energy.gas_spring_balance`), over the whole run. The
  balance's residual is not a metric here: with the position prescribed, the gas's rates
  satisfy W_gas - Q_out - W_leak - U_gas = 0 identically, so it is round-off, not a measure of
  the integration error as it is for the accumulator.
"""

import dataclasses

import jax.numpy as jnp

from ..physics.gas_spring import is_gas_spring
from ..physics.inputs import Sine
from .energy import energy_balance, gas_spring_balance

DESIGN = (  # the design metrics, plotted by sweep and montecarlo
    "p_gas_max",
    "p_gas_min",
    "p_hyd_max",
    "p_hyd_min",
    "T_gas_max",
    "T_gas_min",
    "stroke_used",
    "stroke_fraction",
    "energy_stored",
    "heat_loss_per_cycle",
    "friction_loss_per_cycle",
    "cycle_efficiency",
)
# every metric tabulated in sweep.csv / samples.csv: the design metrics, then the rest of the
# summary.json quantities (docs/simulate.md), over the whole run
NAMES = DESIGN + (
    "x_max",
    "x_min",
    "energy_in",
    "heat_out",
    "friction_work",
    "orifice_work",
    "energy_balance_residual",
)
UNITS = dict(
    p_gas_max="Pa",
    p_gas_min="Pa",
    p_hyd_max="Pa",
    p_hyd_min="Pa",
    T_gas_max="K",
    T_gas_min="K",
    x_max="m",
    x_min="m",
    stroke_used="m",
    stroke_fraction="-",
    energy_stored="J",
    heat_loss_per_cycle="J",
    friction_loss_per_cycle="J",
    cycle_efficiency="-",
    energy_in="J",
    heat_out="J",
    friction_work="J",
    orifice_work="J",
    energy_balance_residual="J",
)


GAS_SPRING_DESIGN = (
    "p_gas_max",
    "p_gas_min",
    "T_gas_max",
    "T_gas_min",
    "heat_loss_per_cycle",
    "cycle_efficiency",
)
GAS_SPRING_NAMES = GAS_SPRING_DESIGN + ("work_in", "heat_out", "leak_work")
UNITS |= dict(work_in="J", leak_work="J")


def names(model):
    """The metrics tabulated for `model` (`NAMES`, or `GAS_SPRING_NAMES` for a gas spring)."""
    return GAS_SPRING_NAMES if is_gas_spring(model) else NAMES


def design(model):
    """The design metrics plotted for `model` (`DESIGN` or `GAS_SPRING_DESIGN`)."""
    return GAS_SPRING_DESIGN if is_gas_spring(model) else DESIGN


def with_bookkeeping(model):
    """`model` with the energy-bookkeeping integrals these metrics read (a config's
    `Accumulator` has them on already; a `GasSpring` has them off for `simulate` and `fit`)."""
    return model if model.energy else dataclasses.replace(model, energy=True)


def _efficiency(moved, net):
    """Energy given back over energy taken in, from the total variation `moved` and the net
    value `net` of a signed work integral: taken = (moved + net)/2, given = (moved - net)/2."""
    taken = jnp.maximum(0.5 * (moved + net), 0.0)
    given = jnp.maximum(0.5 * (moved - net), 0.0)  # >= 0 up to round-off
    return jnp.where(taken > 0, given / jnp.where(taken > 0, taken, 1.0), 1.0)


def cycles(params, ts):
    """Number of input cycles in the run: duration x frequency for a sine input, else 1."""
    if isinstance(params.input, Sine):
        return (ts[-1] - ts[0]) * params.input.frequency
    return jnp.ones(())


def last_cycle(params, ts, integral):
    """The increase of a running integral (`Q_out`, `W_friction`, sampled at `ts`) over the last
    full input period [t_end - 1/f, t_end], linear between samples; over a run shorter than
    a period, the whole increase divided by the run's cycles; for a non-sine input, the
    whole increase."""
    whole = integral[-1] - integral[0]
    if not isinstance(params.input, Sine):
        return whole
    t0 = ts[-1] - 1.0 / params.input.frequency
    last = integral[-1] - jnp.interp(t0, ts, integral)
    return jnp.where(t0 >= ts[0], last, whole / cycles(params, ts))


def design_metrics(model, params, sol):
    """The metrics of the module docstring, `{name: scalar}` (traced; no Python control flow on
    values)."""
    if is_gas_spring(model):
        return gas_spring_metrics(model, params, sol)
    s = sol.series
    p_hyd, x = s("p_hyd"), s("x")
    e = energy_balance(model, params, sol)
    e_in = s("E_in")
    stroke_used = jnp.max(x) - jnp.min(x)
    return dict(
        p_gas_max=jnp.max(s("p_gas")),
        p_gas_min=jnp.min(s("p_gas")),
        p_hyd_max=jnp.max(p_hyd),
        p_hyd_min=jnp.min(p_hyd),
        T_gas_max=jnp.max(s("T_gas")),
        T_gas_min=jnp.min(s("T_gas")),
        x_max=jnp.max(x),
        x_min=jnp.min(x),
        stroke_used=stroke_used,
        stroke_fraction=stroke_used / params.geometry.stroke,
        energy_stored=jnp.abs(e_in[jnp.argmax(p_hyd)] - e_in[jnp.argmin(p_hyd)]),
        heat_loss_per_cycle=last_cycle(params, sol.ts, s("Q_out")),
        friction_loss_per_cycle=last_cycle(params, sol.ts, s("W_friction")),
        cycle_efficiency=_efficiency(e["energy_moved"], e["energy_in"]),
        **{
            k: e[k]
            for k in (
                "energy_in",
                "heat_out",
                "friction_work",
                "orifice_work",
                "energy_balance_residual",
            )
        },
    )


def gas_spring_metrics(model, params, sol):
    """`design_metrics` of a gas spring: `GAS_SPRING_NAMES` (module docstring)."""
    s = sol.series
    e = gas_spring_balance(model, sol)
    return dict(
        p_gas_max=jnp.max(s("p_gas")),
        p_gas_min=jnp.min(s("p_gas")),
        T_gas_max=jnp.max(s("T_gas")),
        T_gas_min=jnp.min(s("T_gas")),
        heat_loss_per_cycle=last_cycle(params, sol.ts, s("Q_out")),
        cycle_efficiency=_efficiency(e["work_moved"], e["work_in"]),
        **{k: e[k] for k in ("work_in", "heat_out", "leak_work")},
    )
