"""The fit loop: optax Adam to approach (optional), Levenberg-Marquardt to converge.

Both work in the unconstrained variables u of `fitting.transforms` on the noise-scaled residual
vector of `fitting.loss.Problem`, and both use one compiled function: the residuals and their
Jacobian by forward-mode differentiation through diffrax (`diffrax.ForwardMode`, one tangent
per free parameter, cheaper than reverse mode for a handful of parameters: see
`experiments/bench_fit.py`).

- Adam (`optax.adam`, `adam_steps` iterations, learning rate `adam_lr` in u, i.e. relative
  steps for log-transformed parameters) on the gradient 2 J^T r: robust far from the optimum.
- Levenberg-Marquardt: solve (J^T J + lambda diag J^T J) du = -J^T r, accept the step if the
  loss falls (lambda / 3), else lambda * 4 and retry from the same point. A trial costs one
  forward solve; the Jacobian is computed only at an accepted point. Near the optimum this
  is Gauss-Newton and converges in a few iterations on a least-squares problem, where L-BFGS
  needs many more loss-and-gradient evaluations. An iteration is one accepted step.
  Whether the loss falls, and by how much (`ftol`), is decided on the trials' own program
  (`Problem.residuals`) at both points: the Jacobian's program solves the same runs but is
  compiled apart and rounds differently, and at the adaptive solver's rtol 1e-6 its loss
  differs from the trials' by up to ~0.5 (chi-square units; measured 31251.96 against
  31251.50 at one point of the 125 mm rig case), more than a step near the optimum gains.
  Compared across the two programs, a polish stopped early (loss 31252.09 there, where the
  trials' program found 31251.50 lower) or went on after a step that gained nothing. The
  reported loss, r and J are the Jacobian program's (one consistent set for
  `fitting.uncertainty`).

Checkpoints: every `checkpoint_every` iterations (and at the end) the whole loop state (u,
lambda, Adam state, iteration, loss history) goes to `DIR/checkpoint.json` (floats written
exactly, `repr` round-trips); `resume=True` continues from it, and because the loop is
deterministic the result equals that of an uninterrupted fit.
"""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxacc.errors import DataError
from jaxacc.solve import Status

from .loss import SOLVER_ERRORS

LAMBDA0 = 1e-2  # initial damping: a cautious first step (a failed trial costs a solve)
MAX_TRIES = 12
PREDICTED_TOL = 1e-10  # relative loss decrease below which LM has converged


def _evaluate(problem, u):
    """Residuals and Jacobian at u; a failed simulation gives loss = inf (a rejected step).

    Non-finite values inside the implicit solver's linear solve raise at run time (lineax)
    rather than returning a status, so a raised runtime error (`SOLVER_ERRORS`) also counts as
    a failure.
    """
    try:
        (r, status), J = problem.jacobian(u)
        r, J = np.asarray(r), np.asarray(J)
    except SOLVER_ERRORS as e:
        cause = f"the solver raised {type(e).__name__}"
        return dict(r=None, J=None, loss=np.inf, status=int(Status.FAILURE), cause=cause)
    cause = failure_cause(int(status), r, J)
    return dict(r=r, J=J, loss=np.inf if cause else float(r @ r), status=int(status), cause=cause)


NAN_JACOBIAN = "non-finite Jacobian of a finite solve (a NaN derivative through the solver)"


def failure_cause(status, r, J=None):
    """Why an evaluation cannot be used, or "": the simulation's status, non-finite residuals,
    or a non-finite Jacobian although the solve itself is finite (`NAN_JACOBIAN`). A point with
    a cause is a rejected step, counted by cause in the result's `failures`: the fit never
    moves on a NaN gradient, and never does so silently."""
    if status != Status.OK:
        return Status(status).message
    if not np.all(np.isfinite(r)):
        return "non-finite residuals of a solve reported ok"
    if J is not None and not np.all(np.isfinite(J)):
        return NAN_JACOBIAN
    return ""


def _count_failure(state, evaluation):
    if evaluation.get("cause"):
        failures = state.setdefault("failures", {})
        failures[evaluation["cause"]] = failures.get(evaluation["cause"], 0) + 1


def _trial_loss(problem, u):
    """The loss at a trial point by a forward solve alone (a rejected step costs no Jacobian);
    inf where the simulation fails."""
    try:
        r, status = problem.residuals(u)
        r = np.asarray(r)
    except SOLVER_ERRORS:
        return np.inf
    return float(r @ r) if int(status) == 0 and np.all(np.isfinite(r)) else np.inf


def _save(path, state):
    tmp = Path(path).with_suffix(".tmp")
    tmp.write_text(json.dumps(state))
    tmp.replace(path)


def fit(
    problem,
    iterations=30,
    adam_steps=0,
    adam_lr=0.05,
    out_dir=None,
    resume=False,
    checkpoint_every=2,
    ftol=1e-10,
    xtol=1e-8,
    progress=True,
    stop_after=None,
    u_start=None,
    minima=None,
    joins=None,
):
    """Minimise `problem`'s loss; returns a dict with u, values, loss, iterations, history, and
    the final residuals r and Jacobian J (for `fitting.uncertainty`).

    `problem`: a `fitting.loss.Problem`, or any object with its `u0`, `residuals`, `jacobian`,
    `values` and `free` (`prepare` is used where it exists).
    `u_start`: the starting u (default `problem.u0()`, the config's values). `minima`: the
    distinct minima of a global search (`fitting.multistart`), kept in the checkpoint and
    returned as `result["minima"]`.

    `joins(u, loss)`: called after each accepted Levenberg-Marquardt step; when it is true the
    loop stops there with `result["joined"] = True` and `converged` False (`fitting.multistart`:
    a polish that has reached a minimum another polish found). `stop_after` (iterations)
    interrupts the loop as if killed after a checkpoint (for tests of `resume`).
    """
    ckpt = Path(out_dir) / "checkpoint.json" if out_dir is not None else None
    if ckpt is not None:
        ckpt.parent.mkdir(parents=True, exist_ok=True)
    opt = optax.adam(adam_lr)
    u0 = problem.u0() if u_start is None else np.asarray(u_start, float)
    adam_state = opt.init(jnp.asarray(u0))
    treedef = jax.tree.structure(adam_state)
    state = dict(
        u=[float(x) for x in u0],
        lam=LAMBDA0,
        iteration=0,
        history=[],
        adam=[np.asarray(x).tolist() for x in jax.tree.leaves(adam_state)],
        done=False,
        keys=problem.free.keys,
        minima=minima,
    )
    if resume:
        if ckpt is None or not ckpt.exists():
            raise DataError(f"--resume: no checkpoint at {ckpt}")
        state = json.loads(ckpt.read_text())
        if state.get("keys") != problem.free.keys:
            raise DataError(
                f"{ckpt}: checkpoint is for the free keys {state.get('keys')}, "
                f"not {problem.free.keys}"
            )
    adam_state = jax.tree.unflatten(treedef, [jnp.asarray(x) for x in state["adam"]])
    u = np.asarray(state["u"], float)
    if hasattr(problem, "prepare"):  # `loss.Problem`: trials' residuals compile beside the
        problem.prepare(u, jacobian=False)  # first Jacobian (a stand-in problem may not)
    cur = _evaluate(problem, u)
    if not np.isfinite(cur["loss"]):
        raise DataError(f"the fit cannot start: at the starting point, {cur['cause']}")
    total = adam_steps + iterations
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=state["iteration"], desc="fit", unit="it")
    stopped = 0
    while not state["done"] and state["iteration"] < total:
        accepted = True  # an iteration is one accepted step (or one Adam update)
        if state["iteration"] < adam_steps:
            grad = 2.0 * cur["J"].T @ cur["r"]
            upd, adam_state = opt.update(jnp.asarray(grad), adam_state)
            u_new = u + np.asarray(upd)
            new = _evaluate(problem, u_new)
            _count_failure(state, new)
            if np.isfinite(new["loss"]):
                u, cur = u_new, new
        else:
            new, step = _lm_step(problem, u, cur, state)
            if new is None:
                state["done"] = True  # no step lowers the loss: converged
                accepted = False
            else:
                rel = (cur["trial"] - new["trial"]) / max(cur["trial"], 1e-300)
                u, cur = u + step, new
                if rel < ftol or np.max(np.abs(step)) < xtol:
                    state["done"] = True
                elif joins is not None and joins(u, cur["loss"]):
                    state["done"] = state["joined"] = True
        if accepted:
            state["iteration"] += 1
            state["history"].append(cur["loss"])
        state["u"] = [float(x) for x in u]
        state["adam"] = [np.asarray(x).tolist() for x in jax.tree.leaves(adam_state)]
        if bar is not None and accepted:
            bar.set_postfix(loss=f"{cur['loss']:.6g}")
            bar.update(1)
        stopped += 1
        last = state["done"] or state["iteration"] >= total
        if ckpt is not None and (state["iteration"] % checkpoint_every == 0 or last):
            _save(ckpt, state)
        if stop_after is not None and stopped >= stop_after:
            break
    if bar is not None:
        bar.close()
    return dict(
        u=u,
        values=problem.values(u),
        loss=cur["loss"],
        iterations=state["iteration"],
        history=list(state["history"]),
        converged=bool(state["done"]) and not state.get("joined", False),
        r=cur["r"],
        J=cur["J"],
        minima=state.get("minima"),
        failures=dict(state.get("failures", {})),  # {cause: rejected evaluations}
        joined=bool(state.get("joined", False)),
    )


def _lm_step(problem, u, cur, state):
    """One accepted Levenberg-Marquardt step from u: (evaluation at the new point, step), or
    (None, None) when no step lowers the loss (converged or stuck)."""
    J, r = cur["J"], cur["r"]
    if "trial" not in cur:  # the current point's loss by the trials' program (module docstring)
        cur["trial"] = _trial_loss(problem, u)
    H = J.T @ J
    g = J.T @ r
    diag = np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300))
    for _ in range(MAX_TRIES):
        step = np.linalg.solve(H + state["lam"] * np.diag(diag), -g)
        predicted = -(2.0 * g @ step + step @ H @ step)  # Gauss-Newton model of the decrease
        if predicted < max(PREDICTED_TOL * cur["loss"], 1e-300):
            return None, None  # converged: nothing left to gain at this noise level
        trial = _trial_loss(problem, u + step)
        if trial < cur["trial"]:
            new = _evaluate(problem, u + step)  # the Jacobian only where the step is accepted
            _count_failure(state, new)
            if np.isfinite(new["loss"]):
                new["trial"] = trial
                state["lam"] = max(state["lam"] / 3.0, 1e-12)
                return new, step
        state["lam"] *= 4.0
    return None, None
