"""One simulation: the diffrax call, saving, status and energy bookkeeping.

`simulate` is a pure function of `(model, params, settings)`: jit it, vmap it (see `batch`),
differentiate it (see `fitting`). It never raises on a failed solve; the result carries a status
code instead (`STATUS`), so one bad member of a batch does not hide the others.
"""

import inspect

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.scipy as jsp
import lineax as lx
import optimistix as optx

from .accumulator import Accumulator
from .parameters import Parameters

# Status codes of a simulation (per member of a batch).
STATUS = {
    0: "ok",
    1: "step limit reached (simulation.max_steps)",
    2: "Newton divergence in the implicit solver",
    3: "cavitation: p_hyd fell below zero",
    4: "non-finite state",
    5: "solver failure",
}
OK, STEP_LIMIT, NEWTON, CAVITATION, NONFINITE, FAILURE = range(6)


class Settings(eqx.Module):
    """`[simulation]`: horizon, saving and solver, all static (they shape the compiled code)."""

    duration: float = eqx.field(static=True)
    sample_rate: float = eqx.field(static=True)
    solver: str = eqx.field(static=True, default="Kvaerno5")
    rtol: float = eqx.field(static=True, default=1e-6)
    atol: float = eqx.field(static=True, default=1e-9)
    max_steps: int = eqx.field(static=True, default=200_000)

    @property
    def n_samples(self):
        return int(round(self.duration * self.sample_rate)) + 1

    @property
    def ts(self):
        return jnp.arange(self.n_samples) / self.sample_rate


class Solution(eqx.Module):
    """A simulation result: saved states and outputs (physical units), solver statistics and a
    status code (see `STATUS`)."""

    ts: jax.Array
    states: dict
    outputs: dict
    status: jax.Array
    steps: jax.Array
    rejected_steps: jax.Array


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
    """

    n_quadratures: int = eqx.field(static=True)

    def init(self, operator, options):
        del options
        n_all = operator.in_size()
        n = n_all - self.n_quadratures
        basis = jnp.eye(n_all, dtype=operator.in_structure().dtype)[:n]
        cols = jax.vmap(operator.mv)(basis).T  # first n columns, shape (N, n)
        return jsp.linalg.lu_factor(cols[:n]), cols[n:], eqxi.Static(False)

    def compute(self, state, vector, options):
        del options
        lu, a_eb, transpose = state
        n = a_eb.shape[1]
        r_b, r_e = vector[:n], vector[n:]
        if transpose.value:
            x_b = jsp.linalg.lu_solve(lu, r_b - a_eb.T @ r_e, trans=1)
            x = jnp.concatenate([x_b, r_e])
        else:
            x_b = jsp.linalg.lu_solve(lu, r_b)
            x = jnp.concatenate([x_b, r_e - a_eb @ x_b])
        return x, lx.RESULTS.successful, {}

    def transpose(self, state, options):
        lu, a_eb, transpose = state
        return (lu, a_eb, eqxi.Static(not transpose.value)), {}

    def conj(self, state, options):
        return state, {}  # real systems only

    def assume_full_rank(self):
        return True


# Default root finder of the implicit stages, in one place (`implicit_solver`,
# docs/performance.md): "chord" took the same steps to the same accuracy as "newton" in about
# half the time (experiments/work_precision.py).
ROOT_FINDER = "chord"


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
    linear = QuadratureLU(n_quadratures) if n_quadratures else lx.AutoLinearSolver(well_posed=None)
    finder = optx.Newton if root_finder == "newton" else optx.Chord
    return cls(root_finder=finder(rtol=tol, atol=tol, linear_solver=linear))


def _status(result, states):
    """Map diffrax's result and the saved states to a `STATUS` code."""
    R = diffrax.RESULTS
    p_hyd = states["p_hyd"]
    finite = jnp.all(jnp.isfinite(p_hyd))
    cavitated = jnp.any(jnp.where(jnp.isfinite(p_hyd), p_hyd, 1.0) < 0.0)
    conditions = [
        result == R.event_occurred,
        result == R.max_steps_reached,
        (result == R.nonlinear_divergence) | (result == R.nonlinear_max_steps_reached),
        result != R.successful,
        cavitated,
        ~finite,
    ]
    codes = [CAVITATION, STEP_LIMIT, NEWTON, FAILURE, CAVITATION, NONFINITE]
    return jnp.select(conditions, codes, OK)


def _cavitation_event(model):
    """Stop the solve as soon as p_hyd < 0 at the end of a step (cavitation).

    The fluid model (eq. 11) has no meaning below zero pressure, and past it p_hyd falls at
    B q / V_hyd (~1e13 Pa/s for a drained port): the solver would grind to the step limit well
    before the next saved sample. Stopping marks the run as cavitated; the samples after the
    event are reported as not computed (status 3), never returned as if valid.
    """
    i = model.index("p_hyd")
    return diffrax.Event(lambda t, y, args, **kwargs: y[i] < 0.0)


def simulate(model: Accumulator, params: Parameters, settings: Settings, adjoint=None) -> Solution:
    """Solve the accumulator ODE over `settings.duration` and save at `settings.ts`."""
    derived = model.derived(params)
    y0 = model.initial_state(params, derived) / derived.scales
    ts = settings.ts
    jumps = params.input.jump_times()
    controller = diffrax.PIDController(rtol=settings.rtol, atol=settings.atol)
    if jumps is not None:
        controller = diffrax.ClipStepSizeController(controller, jump_ts=jumps)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(model),
        implicit_solver(settings.solver, settings.rtol, model.n_quadratures),
        t0=0.0,
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=(params, derived),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=settings.max_steps,
        event=_cavitation_event(model),
        throw=False,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )
    ys = sol.ys * derived.scales
    states = {n: ys[:, i] for i, n in enumerate(model.state_names)}
    _, outputs = jax.vmap(lambda t, y: model.evaluate(t, y, params, derived))(ts, ys)
    outputs = {k: jnp.broadcast_to(v, ts.shape) for k, v in outputs.items()}
    return Solution(
        ts=ts,
        states=states,
        outputs=outputs,
        status=_status(sol.result, states),
        steps=sol.stats["num_accepted_steps"],
        rejected_steps=sol.stats["num_rejected_steps"],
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
