"""jaxacc.solve.linalg against numpy's LAPACK solve, and the single-kernel solver loops it
enables."""

import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import short

import jaxacc
from jaxacc import setup
from jaxacc.solve import linalg


def _matrices():
    rng = np.random.default_rng(0)
    yield "random", rng.normal(size=(5, 5))
    yield (
        "needs pivoting (zero leading entry)",
        np.array([[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 4.0]]),
    )
    # a Newton matrix I - gamma h J of a stiff pair: entries spanning 10 orders of magnitude
    j = np.diag([-1.0, -1e4, -1e8, -1.0, -1e10]) + rng.normal(size=(5, 5)) * 1e3
    yield "stiff Newton matrix", np.eye(5) - 0.2 * 1e-2 * j
    yield "7 x 7", rng.normal(size=(7, 7))


@pytest.mark.parametrize("name, a", list(_matrices()), ids=[n for n, _ in _matrices()])
def test_solves_match_lapack(name, a):
    b = np.random.default_rng(1).normal(size=len(a))
    lu, perm = jax.jit(linalg.lu_factor)(jnp.asarray(a))
    np.testing.assert_array_equal(np.sort(np.asarray(perm)), np.arange(len(a)))
    for trans, m in ((False, a), (True, a.T)):
        x = np.asarray(linalg.lu_solve(lu, perm, jnp.asarray(b), trans=trans))
        ref = np.linalg.solve(m, b)
        # backward error: the residual relative to |m| |x|, at round-off
        res = np.abs(m @ x - b).max() / (np.abs(m).max() * np.abs(x).max())
        assert res < 1e-14, (name, trans, res)
        assert np.allclose(x, ref, rtol=1e-8 * np.linalg.cond(m), atol=0), (name, trans)


def test_vmapped_solve_vectorises():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(64, 5, 5)), rng.normal(size=(64, 5))
    x = jax.jit(jax.vmap(linalg.solve))(jnp.asarray(a), jnp.asarray(b))
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b[..., None])[..., 0], rtol=1e-9)


def test_solver_loops_compile_to_single_kernels(config_100mm):
    """conftest calls `configure_process`: a loop around `linalg.solve` compiles into one
    kernel (XLA's small-loop hoisting), and the simulation has no LAPACK custom call left
    that would keep its loops from it (only equinox's error callback, outside the loop)."""
    assert setup.SMALL_LOOP_OPTION in os.environ.get("XLA_FLAGS", "")
    a = jnp.eye(5) + 0.1 * jnp.arange(25.0).reshape(5, 5) / 25

    def loop(b):
        return jax.lax.fori_loop(0, 10, lambda i, x: linalg.solve(a, x + 1.0), b)

    assert "xla_cpu_small_call" in jax.jit(loop).lower(jnp.ones(5)).compile().as_text()
    text = (
        jax.jit(
            lambda p: jax.tree.leaves(
                jaxacc.simulate(config_100mm.model, p, short(config_100mm, 0.5))
            )
        )
        .lower(config_100mm.params)
        .as_text()
    )
    targets = set(re.findall(r"custom_call @([\w.]+)", text))
    targets |= set(re.findall(r'call_target_name = "([^"]+)"', text))
    assert not any("lapack" in t or "getrf" in t for t in targets), targets
