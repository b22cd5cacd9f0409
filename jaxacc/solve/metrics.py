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
"""

import jax.numpy as jnp

from ..physics.inputs import Sine
from .energy import energy_balance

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
    s = sol.series
    p_hyd, x = s("p_hyd"), s("x")
    e = energy_balance(model, params, sol)
    e_in = s("E_in")
    moved, net = e["energy_moved"], e["energy_in"]
    taken = jnp.maximum(0.5 * (moved + net), 0.0)
    given = jnp.maximum(0.5 * (moved - net), 0.0)  # >= 0 up to round-off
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
        cycle_efficiency=jnp.where(taken > 0, given / jnp.where(taken > 0, taken, 1.0), 1.0),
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
