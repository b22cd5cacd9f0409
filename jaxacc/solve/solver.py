"""One simulation: the diffrax call, saving, status and energy bookkeeping.

`simulate` is a pure function of `(model, params, settings)`: jit it, vmap it (see `batch`),
differentiate it (see `fitting`). It never raises on a failed solve; the result carries a status
code instead (`Status`), so one bad member of a batch does not hide the others.
"""

import enum
import inspect
import math

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ..physics.accumulator import Accumulator
from ..physics.parameters import Parameters
from ..setup import require_float64
from . import dense, linalg


class Status(enum.IntEnum):
    """Status code of a simulation (per member of a batch), each with its message.

    In the manner of `diffrax.RESULTS`: one enumeration, a message per code (`Status(c).message`),
    compared and stored as plain integers (`jnp.where(..., Status.OK, ...)`, CSV `status`
    columns). The codes before the first step (`PRECHARGE`, `INITIAL_STATE`, `FIRST_NEWTON`)
    name what failed when the solver never took a step, instead of the diffrax result that
    follows from it. `INVALID` marks a batch member that breaks a config rule and was not
    simulated (its message is the rule's, see `config.member_errors`). docs/errors.md lists them.
    """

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
    def n_samples(self):
        """Number of saved samples: every 1/sample_rate from 0, and a last one at `duration`."""
        whole, extra = _intervals(self.duration, self.sample_rate)
        return whole + 1 + extra

    @property
    def ts(self):
        """Save times [s]: k / sample_rate from 0, the last one at `duration`.

        When `duration` is not a whole number of sample intervals, the samples at k / sample_rate
        are followed by one at `duration` itself (a shorter last interval): the run covers the
        horizon that was asked for, never less (docs/errors.md, "Horizon").
        """
        return jnp.asarray(self.sample_times)

    @property
    def sample_times(self):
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
    states: dict
    outputs: dict
    status: jax.Array
    steps: jax.Array
    rejected_steps: jax.Array

    @property
    def names(self):
        """Every series name `series` accepts: "t", the states, then the outputs."""
        return ("t", *self.states, *self.outputs)

    def series(self, name):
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


class QuadratureLU(lx.AbstractLinearSolver):
    """LU solve of a Newton system whose trailing `n_quadratures` unknowns are pure integrals.

    The stage equation of diffrax's implicit Runge-Kutta solvers is r(f) = f - F(y + c f) with
    Jacobian I - c dF/dy. When no rate depends on the last m states (the energy bookkeeping
    integrals, `Accumulator.n_quadratures`), the last m columns of that Jacobian are those of
    the identity, so with b the first n = N - m unknowns and e the rest

        [[A_bb, 0], [A_eb, I]] [x_b; x_e] = [r_b; r_e]:  x_b = A_bb^-1 r_b, x_e = r_e - A_eb x_b.

    Only n Jacobian columns are formed (n JVPs instead of N) and only an n x n matrix is factored;
    the solution equals the full LU's up to round-off. The transpose (used by reverse-mode
    differentiation through the Newton iterations) is the block upper-triangular system.
    `n_quadratures = 0` is a plain LU solve. The factorisation is `jaxacc.solve.linalg`'s (elementwise
    operations, no LAPACK call, products as sums instead of dots), so that XLA:CPU can compile
    the solver's loops into one kernel (`setup.enable_small_loop_kernels`).
    """

    n_quadratures: int = eqx.field(static=True)

    def init(self, operator, options):
        del options
        n_all = operator.in_size()
        n = n_all - self.n_quadratures
        basis = jnp.eye(n_all, dtype=operator.in_structure().dtype)[:n]
        cols = jax.vmap(operator.mv)(basis).T  # first n columns, shape (N, n)
        return linalg.lu_factor(cols[:n]), cols[n:], eqxi.Static(False)

    def compute(self, state, vector, options):
        del options
        (lu, perm), a_eb, transpose = state
        n = a_eb.shape[1]
        r_b, r_e = vector[:n], vector[n:]
        if transpose.value:
            x_b = linalg.lu_solve(lu, perm, r_b - jnp.sum(a_eb * r_e[:, None], 0), trans=True)
            x = jnp.concatenate([x_b, r_e])
        else:
            x_b = linalg.lu_solve(lu, perm, r_b)
            x = jnp.concatenate([x_b, r_e - jnp.sum(a_eb * x_b, 1)])
        return x, lx.RESULTS.successful, {}

    def transpose(self, state, options):
        lu, a_eb, transpose = state
        return (lu, a_eb, eqxi.Static(not transpose.value)), {}

    def conj(self, state, options):
        return state, {}  # real systems only

    def assume_full_rank(self):
        return True


# Default root finder of the implicit stages, in one place (`implicit_solver`,
# docs/performance.md). "chord" took the same steps to the same accuracy as "newton" on the
# 100 mm flow sine in 1/1.2 of the time (experiments/work_precision.py), but it reaches the step
# limit on the 6 -> 13 MPa valve opening of the 80 mm rig case (`fitting.cases.CASES["80mm_4"]`),
# which "newton" solves in 22 s: Newton stays the default until Chord is robust on every case.
ROOT_FINDER = "newton"


def implicit_solver(name, rtol=1e-6, n_quadratures=0, root_finder=None):
    """The diffrax implicit solver `name`, with a Newton-type root finder that converges here.

    `root_finder`: "newton" (Jacobian and LU at every iteration) or "chord" (one Jacobian and LU
    per step, at the first implicit stage as diffrax's ESDIRKs arrange it, reused over all the
    stages' iterations). Both use the same tolerance 0.1 sqrt(rtol) on the scaled states:
    the error left after the last iterate is then far below the step's error tolerance, whereas
    a tolerance as tight as the controller's (diffrax's default) cannot be met in floating point
    here and turns every step into a rejection (measured: 20 000 steps instead of 750). diffrax's
    default VeryChord stalls on this stiff model (a ~2 kHz piston-on-oil mode and friction
    switching at every reversal).
    The trailing `n_quadratures` states are solved as quadratures (`QuadratureLU`).
    """
    root_finder = ROOT_FINDER if root_finder is None else root_finder
    cls = getattr(diffrax, name, None)
    usable = (
        isinstance(cls, type)
        and issubclass(cls, diffrax.AbstractImplicitSolver)
        and not inspect.isabstract(cls)
        and cls.term_structure is diffrax.AbstractTerm  # one ODE term (not IMEX: KenCarp, Sil3)
    )
    if not usable:
        names = sorted(n for n in dir(diffrax) if n.startswith(("Kvaerno", "ImplicitEuler")))
        raise ValueError(
            f"{name!r} is not a usable implicit diffrax solver (e.g. {', '.join(names)})"
        )
    if root_finder not in ("newton", "chord"):
        raise ValueError(f"unknown root finder {root_finder!r} (newton, chord)")
    tol = 0.1 * rtol**0.5
    linear = QuadratureLU(n_quadratures)
    finder = optx.Newton if root_finder == "newton" else optx.Chord
    return cls(root_finder=finder(rtol=tol, atol=tol, linear_solver=linear))


def _status(result, states, steps, before):
    """Map diffrax's result, the saved states and the pre-step code `before` to a `Status`."""
    R = diffrax.RESULTS
    S = Status
    p_hyd = states["p_hyd"]
    finite = jnp.all(jnp.isfinite(p_hyd))
    cavitated = jnp.any(jnp.where(jnp.isfinite(p_hyd), p_hyd, 1.0) < 0.0)
    conditions = [
        before != S.OK,
        (steps == 0) & (result != R.successful) & (result != R.event_occurred),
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
    i = model.index("p_hyd")
    return diffrax.Event(lambda t, y, args, **kwargs: y[i] < 0.0)


def default_adjoint(settings: Settings):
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


def simulate(model: Accumulator, params: Parameters, settings: Settings, adjoint=None) -> Solution:
    """Solve the accumulator ODE over `settings.duration` and save at `settings.ts`.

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
    controller = diffrax.PIDController(rtol=settings.rtol, atol=settings.atol)
    if jumps is not None:
        controller = diffrax.ClipStepSizeController(controller, jump_ts=jumps)
    solver = implicit_solver(settings.solver, settings.rtol, model.n_quadratures)
    projected = settings.dense_output == "projected"
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: jnp.where(go, model(t, y, args), 0.0)),
        dense.dense_solver(solver, settings.dense_output),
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
        adjoint=default_adjoint(settings) if adjoint is None else adjoint,
    )
    ys = sol.ys
    if projected:  # the stiff pair solved from the interpolant's slope (`jaxacc.solve.dense`)
        fast = [model.index(n) for n in model.fast_states]
        ys = dense.project(
            model, fast, settings.sample_times, ys[0], ys[1], (params, derived), jumps
        )
    ys = jnp.where(go, ys * derived.scales, jnp.nan)
    states = {n: ys[:, i] for i, n in enumerate(model.state_names)}
    _, outputs = jax.vmap(lambda t, y: model.evaluate(t, y, params, derived))(ts, ys)
    outputs = {k: jnp.broadcast_to(v, ts.shape) for k, v in outputs.items()}
    return Solution(
        ts=ts,
        states=states,
        outputs=outputs,
        status=_status(sol.result, states, sol.stats["num_accepted_steps"], before),
        steps=jnp.where(go, sol.stats["num_accepted_steps"], 0),  # no step of the model
        rejected_steps=jnp.where(go, sol.stats["num_rejected_steps"], 0),
    )


def energy_balance(model: Accumulator, params: Parameters, sol: Solution):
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
