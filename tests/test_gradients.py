"""Reverse-mode gradients through an adaptive implicit solve stay finite when a rejected step's
Newton iteration diverged (`jaxacc.solve.ReverseSafe`).

The cause (found in experiments/hydraulic_system.py, where `jax.grad` of the design objective
was NaN at 3 % of the points with a finite objective): diffrax discards a rejected step with
`jnp.where(keep_step, y1, y0)`; reverse mode hands that step a zero cotangent and multiplies it
by the step's linearisation, which holds NaN where the Newton iterate went to NaN: 0 * NaN.

The checks compare with a closed form (dy/dt = -sqrt(y): y(T) = (sqrt(y0) - T/2)^2) and, for
the system example's objective, with central finite differences of the forward solve."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import CONFIGS, load_experiment

import jaxacc
from jaxacc.solve import ReverseSafe, implicit_solver

T = 1.5  # [s], y reaches 0 at T = 2 sqrt(y0) = 2 s


def _final(y0, safe, adjoint):
    """y(T) of dy/dt = -sqrt(y) from y0, Kvaerno3 with a first step of T: its Newton iterate
    goes below 0, where sqrt is NaN, and the controller rejects the step."""
    solver = implicit_solver("Kvaerno3", 1e-8)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: -jnp.sqrt(y)),
        ReverseSafe(solver) if safe else solver,
        0.0,
        T,
        T,
        y0,
        stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-10),
        max_steps=1000,
        saveat=diffrax.SaveAt(t1=True),
        throw=False,
        adjoint=adjoint,
    )
    ok = sol.result == diffrax.RESULTS.successful
    return sol.ys[-1][0], (ok, sol.stats["num_rejected_steps"])


@pytest.fixture(scope="module")
def gradients():
    y0 = jnp.array([1.0])
    out = {}
    for safe in (False, True):
        reverse = diffrax.RecursiveCheckpointAdjoint(checkpoints=1000)
        vg = jax.jit(jax.value_and_grad(_final, has_aux=True), static_argnums=(1, 2))
        (y, (ok, rejected)), g = vg(y0, safe, reverse)
        out[safe] = float(y), bool(ok), int(rejected), float(g[0])
    forward = jax.jit(jax.jacfwd(lambda y0: _final(y0, True, diffrax.ForwardMode())[0]))
    return out, float(forward(y0)[0])


def test_diverged_rejected_step_leaves_the_gradient_finite(gradients):
    exact_y, exact_g = (1.0 - T / 2) ** 2, 1.0 - T / 2  # dy(T)/dy0 = (sqrt(y0) - T/2)/sqrt(y0)
    (y, ok, rejected, grad), forward = gradients[0][True], gradients[1]
    assert ok and rejected >= 1  # the case has the rejected step it is about
    assert abs(y - exact_y) < 1e-6
    assert abs(grad - exact_g) < 1e-6, grad
    assert abs(forward - exact_g) < 1e-6, forward


def test_without_reverse_safe_the_same_solve_has_a_nan_gradient(gradients):
    """The reproduction: same steps and value, the plain solver's gradient is NaN."""
    y, ok, rejected, grad = gradients[0][False]
    assert (y, ok, rejected) == gradients[0][True][:3]
    assert np.isnan(grad)


@pytest.mark.slow
def test_system_example_gradient_at_a_former_nan_point():
    """experiments/hydraulic_system.py's objective at a point where `jax.grad` was NaN before
    `ReverseSafe` (1.5 L, precharge 2.268 MPa; same compiled program as its `optimise`): finite
    and within 1 % of central differences of the forward objective (step 1e-4 in log
    precharge; the adaptive steps make finer differences noisy). Measured: -99.18 vs -99.10."""
    hs = load_experiment("hydraulic_system")
    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    circuit = hs.Circuit()
    ts = hs.design_ts(circuit)
    args = (cfg.model, cfg.params, circuit, ts, jnp.asarray(1.5e-3), jnp.asarray(1e3))
    theta = jnp.array([float.fromhex("0x1.a3541b989066ap-1")])
    (j, aux), g = eqx.filter_jit(jax.value_and_grad(hs.objective, has_aux=True))(theta, *args)
    assert bool(aux[3] == diffrax.RESULTS.successful) and np.isfinite(float(j))
    f = eqx.filter_jit(lambda th: hs.objective(th, *args)[0])
    h = 1e-4
    fd = (float(f(theta + h)) - float(f(theta - h))) / (2 * h)
    assert np.isfinite(float(g[0]))
    assert abs(float(g[0]) - fd) < 0.01 * abs(fd), (float(g[0]), fd)
