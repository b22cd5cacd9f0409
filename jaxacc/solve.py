"""One simulation: the diffrax call, saving, status and energy bookkeeping.

`simulate` is a pure function of `(model, params, settings)`: jit it, vmap it (see `batch`),
differentiate it (see `fitting`). It never raises on a failed solve; the result carries a status
code instead (`STATUS`), so one bad member of a batch does not hide the others.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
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


def implicit_solver(name, rtol=1e-6):
    """The diffrax implicit solver `name`, with an exact Newton root finder.

    A full Newton (Jacobian each iteration) converges where diffrax's default VeryChord stalls on
    this stiff model (a ~2 kHz piston-on-oil mode and friction switching at every reversal).
    Its tolerance is 0.1 sqrt(rtol) on the scaled states: Newton converges quadratically, so the
    error left after the last iterate is far below the step's error tolerance, whereas a Newton
    tolerance as tight as the controller's (diffrax's default) cannot be met in floating point
    here and turns every step into a rejection (measured: 20 000 steps instead of 750).
    """
    cls = getattr(diffrax, name, None)
    if not (isinstance(cls, type) and issubclass(cls, diffrax.AbstractImplicitSolver)):
        raise ValueError(f"{name!r} is not an implicit diffrax solver")
    tol = 0.1 * rtol**0.5
    return cls(root_finder=optx.Newton(rtol=tol, atol=tol))


def _status(model, result, states):
    code = jnp.where(
        result == diffrax.RESULTS.successful,
        OK,
        jnp.where(
            result == diffrax.RESULTS.max_steps_reached,
            STEP_LIMIT,
            jnp.where(
                (result == diffrax.RESULTS.nonlinear_divergence)
                | (result == diffrax.RESULTS.nonlinear_max_steps_reached),
                NEWTON,
                FAILURE,
            ),
        ),
    )
    p_hyd = states["p_hyd"]
    finite = jnp.all(jnp.isfinite(p_hyd))
    cavitated = jnp.any(jnp.where(jnp.isfinite(p_hyd), p_hyd, 1.0) < 0.0)
    code = jnp.where((code == OK) & cavitated, CAVITATION, code)
    return jnp.where((code == OK) & ~finite, NONFINITE, code)


def simulate(model: Accumulator, params: Parameters, settings: Settings,
             adjoint=None) -> Solution:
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
        implicit_solver(settings.solver, settings.rtol),
        t0=0.0,
        t1=ts[-1],
        dt0=None,
        y0=y0,
        args=(params, derived),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=settings.max_steps,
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
        status=_status(model, sol.result, states),
        steps=sol.stats["num_accepted_steps"],
        rejected_steps=sol.stats["num_rejected_steps"],
    )


def energy_balance(model: Accumulator, params: Parameters, sol: Solution):
    """Energy bookkeeping at the end of the run [J].

    Residual = E_in - (heat out + friction + orifice + stop damping + leak work)
               - (change of gas internal energy + fluid elastic energy + piston kinetic and
                  potential energy + stop spring energy).
    Zero for an exact solution; its size measures the integration error.
    """
    if not model.energy:
        raise ValueError("energy bookkeeping is off for this model")
    s = sol.states
    ys = jnp.stack([s[n] for n in model.state_names], axis=-1)
    mech = model.stored_energy(ys[-1], params) - model.stored_energy(ys[0], params)
    out = {k: s[k][-1] for k in ("E_in", "Q_out", "W_friction", "W_orifice", "W_stops",
                                  "W_leak", "U_gas", "E_fluid")}
    losses = out["Q_out"] + out["W_friction"] + out["W_orifice"] + out["W_stops"] + out["W_leak"]
    stored = out["U_gas"] + out["E_fluid"] + mech
    residual = out["E_in"] - losses - stored
    moved = jnp.sum(jnp.abs(jnp.diff(s["E_in"])))
    return dict(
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
