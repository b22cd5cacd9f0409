"""One simulation: the diffrax call, saving and status.

`simulate` is a pure function of `(model, params, settings)`: jit it, vmap it (see
`jaxacc.studies.batch`), differentiate it (see `fitting`). It never raises on a failed solve; the
result carries a status code instead (`Status`), so one bad member of a batch does not hide the
others.
"""

import functools

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ..physics.accumulator import Accumulator
from ..physics.gas_spring import GasSpring
from ..physics.parameters import Parameters
from ..setup import require_float64
from . import dense
from .implicit import implicit_solver, traced_once, with_scan_kind
from .solution import Settings, Solution, Status

# Attempts, all rejected, after which a run that never took a step counts as one whose first
# Newton solve fails (each rejection shrinks the step, so after this many the step is ~1e-15 of
# the first one: no step size works); with fewer the step limit itself is the cause
# (`simulation.max_steps = 1`).
STUCK_ATTEMPTS = 50


def _status(result, states, steps, rejected, before):
    """Map diffrax's result, the saved states, the accepted and rejected step counts and the
    pre-step code `before` to a `Status`."""
    R = diffrax.RESULTS
    S = Status
    # A gas spring (`GasSpring`: no fluid, nothing to cavitate) is watched through its T_gas.
    p_hyd = states["p_hyd"] if "p_hyd" in states else states["T_gas"]
    finite = jnp.all(jnp.isfinite(p_hyd))
    cavitated = jnp.any(jnp.where(jnp.isfinite(p_hyd), p_hyd, 1.0) < 0.0)
    conditions = [
        before != S.OK,
        (steps == 0)
        & (result != R.successful)
        & (result != R.event_occurred)
        & ((result != R.max_steps_reached) | (rejected >= STUCK_ATTEMPTS)),
        result == R.event_occurred,
        result == R.max_steps_reached,
        (result == R.nonlinear_divergence) | (result == R.nonlinear_max_steps_reached),
        result != R.successful,
        cavitated,
        ~finite,
    ]
    codes = [before, S.FIRST_NEWTON, S.CAVITATION, S.STEP_LIMIT, S.NEWTON, S.FAILURE]
    codes += [S.CAVITATION, S.NONFINITE]
    return jnp.select(conditions, codes, S.OK)


def _before_first_step(model, params, derived, y0):
    """`Status` of what precedes the first step: the precharge solve (a finite, positive gas
    mass) and the initial state (finite, position within [0, stroke], positive pressures)."""
    S = Status
    mass_ok = jnp.isfinite(derived.gas_mass) & (derived.gas_mass > 0)
    if "x" not in model.state_names:  # a gas spring: the position is the input
        state_ok = jnp.all(jnp.isfinite(y0)) & (y0[model.index("T_gas")] > 0.0)
        return jnp.where(~mass_ok, S.PRECHARGE, jnp.where(state_ok, S.OK, S.INITIAL_STATE))
    x0 = y0[model.index("x")]
    stroke = params.geometry.stroke
    state_ok = (
        jnp.all(jnp.isfinite(y0))
        & (x0 >= 0.0)
        & (x0 <= stroke * (1 + 1e-12))
        & (y0[model.index("p_hyd")] > 0.0)
        & (y0[model.index("T_gas")] > 0.0)
    )
    return jnp.where(~mass_ok, S.PRECHARGE, jnp.where(state_ok, S.OK, S.INITIAL_STATE))


def _cavitation_event(model):
    """Stop the solve as soon as p_hyd < 0 at the end of a step (cavitation).

    The fluid model (eq. 11) has no meaning below zero pressure, and past it p_hyd falls at
    B q / V_hyd (~1e13 Pa/s for a drained port): the solver would grind to the step limit well
    before the next saved sample. Stopping marks the run as cavitated; the samples after the
    event are reported as not computed (status 3), never returned as if valid.
    """
    if "p_hyd" not in model.state_names:  # a gas spring has no fluid
        return None
    i = model.index("p_hyd")
    return diffrax.Event(lambda t, y, args, **kwargs: y[i] < 0.0)


def default_adjoint(settings: Settings) -> diffrax.AbstractAdjoint:
    """Reverse-mode differentiation of `simulate`: `RecursiveCheckpointAdjoint` with a
    checkpoint at every step (`settings.max_steps`), so that the backward pass never recomputes
    a run of steps from an earlier checkpoint. With single-kernel loops
    (`setup.enable_small_loop_kernels`) the forward loop is one kernel and the recomputation is
    not, the two round differently, and a recomputed run of steps drifts from the one that was
    taken (measured on the fit loss at rtol 1e-10: reverse mode off forward mode by up to 2e-3
    relative with diffrax's default checkpoints, 3e-8 with one per step). Cost: memory for one
    state per step (compiled temp memory of a 1 s gradient 1.6 MB -> 51 MB at 200 000 steps);
    no effect on a simulation that is not differentiated in reverse mode."""
    return diffrax.RecursiveCheckpointAdjoint(checkpoints=settings.max_steps)


# The adjoint of a solve that is never differentiated in reverse mode: a simulation, a sweep or
# Monte Carlo member, a fit's loss evaluation or forward-mode Jacobian. `diffrax.ForwardMode` is
# a plain while loop; `simulate`'s default (`default_adjoint`) keeps reverse mode possible and
# pays for it at every compile: a checkpointed loop, and each step evaluated twice for the
# reverse-safe masking (`implicit.reverse_safe_step`). Measured on configs/piston_100mm.toml
# (Kvaerno5, projected dense output, quiet 2-core machine, session 4, when the masking also
# traced each step twice): tracing 6.6 -> 3.6 s, XLA compile 8.0 -> 6.1 s, StableHLO 13 322 ->
# 10 681 lines, the same samples to the last bit and the same run time. Since session 7 both
# trace the step and the model once (`implicit.traced_once`): tracing 2.6-2.7 s for the default,
# 2.4-2.5 s with PRIMAL (experiments/results/bench_trace_s7b.json). Every forward-only program
# of jaxacc passes it.
PRIMAL = diffrax.ForwardMode()


def simulate(
    model: Accumulator | GasSpring,
    params: Parameters,
    settings: Settings,
    adjoint: diffrax.AbstractAdjoint | None = None,
    horizon: jax.Array | None = None,
) -> Solution:
    """Solve the accumulator ODE over `settings.duration` and save at `settings.ts`.

    `adjoint`: how diffrax differentiates the solve; None is `default_adjoint(settings)`
    (reverse mode possible), `PRIMAL` for a program that is not differentiated in reverse mode
    (cheaper to compile, same values).

    `horizon`: a time [s] (a scalar array: traced) up to which the model runs, at most
    `settings.duration`; after it the states stand still, so the samples after it repeat the
    state there. The solver steps to it exactly, as to an input's jump, so the samples up to it
    are those of a run of that length on the same sample grid to the solver's tolerance (not to
    the last bit: round-off changes the step sequence; with the projected dense output the
    sample at the horizon is the step end, not projected). The steps after it (growing on a
    field that is zero) count towards `max_steps`. One traced program then serves runs of
    different lengths (`fitting.loss` stacks a fit's experiments so).

    Needs float64 (`jaxacc.enable_float64()`); raises a RuntimeError naming the fix otherwise.
    """
    require_float64("jaxacc.simulate")
    derived = model.derived(params)
    y0_phys = model.initial_state(params, derived)
    before = _before_first_step(model, params, derived, y0_phys)
    # A member that fails before its first step is solved as dy/dt = 0 from a finite state, so
    # it costs a few steps (not max_steps of rejections) and its status names the cause.
    go = before == Status.OK
    y0 = jnp.where(go, y0_phys / derived.scales, 1.0)
    ts = settings.ts
    jumps = params.input.jump_times()
    if horizon is not None:  # a jump at the horizon (none at the end: the run ends there)
        horizon = jnp.reshape(jnp.asarray(horizon, dtype=float), ())  # a scalar
        stop = jnp.where(horizon < ts[-1], horizon, jnp.inf)[None]
        jumps = stop if jumps is None else jnp.sort(jnp.concatenate([jumps, stop]))
    controller = diffrax.PIDController(rtol=settings.rtol, atol=settings.atol)
    if jumps is not None:
        controller = diffrax.ClipStepSizeController(controller, jump_ts=jumps)
    adjoint = default_adjoint(settings) if adjoint is None else adjoint
    solver = implicit_solver(settings.solver, settings.rtol, model.n_quadratures)
    solver = with_scan_kind(solver, adjoint)  # the step traced once (`implicit.traced_step`)
    # reverse mode: a rejected step's diverged Newton iteration must not make the gradient NaN
    reverse_safe = not isinstance(adjoint, diffrax.ForwardMode)
    projected = settings.dense_output == "projected" and bool(model.fast_states)
    # the vector field traced once for the step's stages, its Newton iterations' JVPs and the
    # projection's Newton steps, with JAX's JVP and batching of that trace cached too
    field = traced_once(model)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(
            lambda t, y, args: jnp.where(
                go if horizon is None else go & (t <= horizon), field(t, y, args), 0.0
            )
        ),
        dense.dense_solver(solver, settings.dense_output, reverse_safe),
        t0=0.0,
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=(params, derived),
        saveat=dense.saveat(settings.sample_times) if projected else diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=settings.max_steps,
        event=_cavitation_event(model),
        throw=False,
        adjoint=adjoint,
    )
    ys = sol.ys
    if projected:  # the stiff pair solved from the interpolant's slope (`jaxacc.solve.dense`)
        fast = [model.index(n) for n in model.fast_states]
        interpolated = ys[0]
        ys = dense.project(
            field, fast, settings.sample_times, ys[0], ys[1], (params, derived), jumps
        )
        if horizon is not None:  # the samples after it keep the state held there
            ys = jnp.where((ts > horizon)[:, None], interpolated, ys)
    ys = jnp.where(go, ys * derived.scales, jnp.nan)
    # the sample at t = 0 is the initial state, also when no step was accepted (max_steps = 1)
    ys = ys.at[0].set(jnp.where(go & (ts[0] == 0.0), y0_phys, ys[0]))
    states = {n: ys[:, i] for i, n in enumerate(model.state_names)}
    _, outputs = jax.vmap(lambda t, y: model.evaluate(t, y, params, derived))(ts, ys)
    outputs = {
        k: jnp.broadcast_to(v, ts.shape)  # pyright: ignore[reportArgumentType] (no None output)
        for k, v in outputs.items()
    }
    return Solution(
        ts=ts,
        states=states,
        outputs=outputs,
        status=_status(
            sol.result,
            states,
            sol.stats["num_accepted_steps"],
            sol.stats["num_rejected_steps"],
            before,
        ),
        steps=jnp.where(go, sol.stats["num_accepted_steps"], 0),  # no step of the model
        rejected_steps=jnp.where(go, sol.stats["num_rejected_steps"], 0),
    )


def shared_simulate(model, settings, reverse=False):
    """`(params, horizon=None) -> simulate(model, params, settings, adjoint, horizon)` (adjoint
    `PRIMAL`, the default `default_adjoint` when `reverse`) as one traced function, the same one
    for every caller with an equal model and settings. The programs of one study that solve the
    same model (a fit's simulations and its Jacobian, a Monte Carlo block and its sensitivities)
    then trace the solver's Python once: JAX's trace cache serves the second program, and its
    forward-mode derivative and batching transform that trace (as `implicit.traced_once` does
    within one solve). XLA inlines the call: the compiled code is the same. The 16 most recent
    functions are kept, each with its traces (one per parameter shape: ~6-10 MB each,
    `implicit.traced_once`), so a long-lived process that solves many shapes of one model holds
    their traces, bounded by JAX's own caches (2048 entries). Measured on the fit of three short
    rig runs (scratch, one process): the residuals' trace after the design's 3.27 -> 0.03 s, the
    Jacobian's 14.3 -> 11.0 s."""
    try:
        return _shared(model, settings, bool(reverse))
    except TypeError:  # an unhashable model (arrays among its static parts): not shared
        return _shared.__wrapped__(model, settings, bool(reverse))


@functools.lru_cache(maxsize=16)  # bounded: each function keeps its traces alive
def _shared(model, settings, reverse):
    adjoint = None if reverse else PRIMAL
    return eqx.filter_jit(
        lambda params, horizon=None: simulate(model, params, settings, adjoint, horizon)
    )
