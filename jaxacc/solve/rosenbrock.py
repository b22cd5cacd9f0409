"""Rodas4: a linearly implicit (Rosenbrock) method for the accumulator's small stiff system.

An ESDIRK (Kvaerno) solves a nonlinear equation at each of its implicit stages by Newton's
method: per step 4-6 stages x 2-3 iterations, each with a Jacobian, an LU and an evaluation of
the model. A Rosenbrock method linearises once per step instead: one Jacobian (exact, by JAX's
forward-mode AD), one LU of W = I/(h gamma) - J, and per stage one evaluation and one triangular
solve, with no iteration and no convergence test. That is the usual choice for small stiff
systems (Hairer & Wanner, Solving Ordinary Differential Equations II, 2nd ed., 1996, section
IV.7) and, here, several times less arithmetic per step.

Method: RODAS (Hairer & Wanner, ibid., Table 7.1 and their code RODAS; the coefficients below
are those of that code, method 1): 6 stages, order 4 with an embedded order-3 solution, L-stable
and stiffly accurate (the last two stages end at t1), so a step much longer than the ~0.5 ms
piston-on-oil period damps that mode instead of resolving it. Stages, with u_i the increments:

    (I/(h gamma) - J) u_i = f(t0 + c_i h, y0 + sum_j a_ij u_j) + sum_j (C_ij / h) u_j + d_i h f_t
    y1 = y0 + a_51 u1 + ... + a_54 u4 + u5 + u6,   error estimate u6.

f_t is the derivative of the rates in time at (t0, y0) (the inputs: flow or pressure laws),
by a JVP in t. The trailing `n_quadratures` states (energy bookkeeping, `Accumulator`) enter no
rate, so their Jacobian columns are zero: only the first n columns are formed and only an
n x n matrix is factored (`jaxacc.solve.linalg`, no LAPACK call), as `QuadratureLU` does for the
Newton systems of the ESDIRKs.

Dense output: the cubic Hermite polynomial through the values and slopes at both step ends
(`dense_info["k"] = [h f(y0), h f(y1)]`), the same interface as diffrax's ESDIRKs, so that
`jaxacc.solve.dense.ThreePointHermite` and the projected samples serve this solver unchanged.
"""

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from . import linalg

# RODAS, method 1 (Hairer & Wanner's code; Table 7.1 of the book)
GAMMA = 0.25
C = (0.0, 0.386, 0.21, 0.63, 1.0, 1.0)
D = (0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0)
A = (
    (),
    (1.544,),
    (0.9466785280815826, 0.2557011698983284),
    (3.314825187068521, 2.896124015972201, 0.9986419139977817),
    (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895),
)
CC = (
    (),
    (-5.6688,),
    (-2.430093356833875, -0.2063599157091915),
    (-0.1073529058151375, -9.594562251023355, -20.47028614809616),
    (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.7089089320616),
    (
        8.083246795921522,
        -7.981132988064893,
        -31.52159432874371,
        16.31930543123136,
        -6.058818238834054,
    ),
)


def _square(rows):
    """Lower-triangular `rows` (row i: the coefficients of u_1 .. u_i) as a 6 x 6 table."""
    return tuple(tuple(r) + (0.0,) * (6 - len(r)) for r in rows)


# stage i is evaluated at y0 + sum_j STAGE_A[i][j] u_j; stage 6 starts from stage 5's point
# plus u_5 (A's row 5, then 1)
STAGE_A = _square((*A, (*A[4], 1.0)))
STAGE_C = _square(CC)

# the continuous extension (Hairer & Wanner's code RODAS, method 1): y(theta) = (1 - theta) y0
# + theta (y1 + (1 - theta) (K1 + theta K2)), K1 = sum_j H1_j u_j, K2 = sum_j H2_j u_j
H1 = (
    10.12623508344586,
    -7.487995877610167,
    -34.80091861555747,
    -7.992771707568823,
    1.025137723295662,
)
H2 = (
    -0.6762803392801253,
    6.087714651680015,
    16.43084320892478,
    24.76722511418386,
    -6.594389125716872,
)


class RodasInterpolation(diffrax.AbstractLocalInterpolation):
    """RODAS's own dense output on one step (third order, built from the stage increments)."""

    t0: jax.Array
    t1: jax.Array
    y0: jax.Array
    y1: jax.Array
    k1: jax.Array
    k2: jax.Array

    @classmethod
    def from_k(cls, *, t0, t1, y0, y1, k):
        """From `dense_info`: k = [h f(y0), K1, K2, h f(y1)] (see `Rodas4.step`)."""
        return cls(t0=t0, t1=t1, y0=y0, y1=y1, k1=k[1], k2=k[2])

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return self.evaluate(t1) - self.evaluate(t0)
        s = (t0 - self.t0) / (self.t1 - self.t0)
        return (1 - s) * self.y0 + s * (self.y1 + (1 - s) * (self.k1 + s * self.k2))


class Rodas4(diffrax.AbstractAdaptiveSolver):
    """RODAS (order 4(3), L-stable, stiffly accurate) for an ODE `dy/dt = f(t, y)` whose last
    `n_quadratures` states enter no rate. See the module docstring."""

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = RodasInterpolation.from_k
    n_quadratures: int = eqx.field(static=True, default=0)

    def order(self, terms):
        del terms
        return 4

    def init(self, terms, t0, t1, y0, args):
        del terms, t0, t1, y0, args
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        t0 = jnp.asarray(t0, dtype=y0.dtype)
        h = jnp.asarray(t1, dtype=y0.dtype) - t0

        def rate(t, y):
            return terms.vf(t, y, args)

        n_all = y0.shape[0]
        n = n_all - self.n_quadratures
        f0, tangent = jax.linearize(lambda y: rate(t0, y), y0)
        jac = jax.vmap(tangent)(jnp.eye(n_all, dtype=y0.dtype)[:n]).T  # first n columns
        f_t = jax.jvp(lambda t: rate(t, y0), (t0,), (jnp.ones_like(t0),))[1]
        scale = h * GAMMA
        lu, perm = linalg.lu_factor(jnp.eye(n, dtype=y0.dtype) / scale - jac[:n])
        j_eb = jac[n:]

        def solve(r):  # (I / (h gamma) - J) u = r, J's last columns zero
            u_b = linalg.lu_solve(lu, perm, r[:n])
            u_e = scale * (r[n:] + jnp.sum(j_eb * u_b, axis=1))
            return jnp.concatenate([u_b, u_e])

        # Stage 1 from f0; stages 2-6 in a loop, so that the model is compiled once for all of
        # them (unrolled, XLA compiled it five times more: tracing and compile time).
        A_, CC_, C_, D_ = (jnp.asarray(c, dtype=y0.dtype) for c in (STAGE_A, STAGE_C, C, D))
        rows = jnp.arange(6)[:, None]
        u0 = solve(f0 + D_[0] * h * f_t)
        u = jnp.where(rows == 0, u0[None], jnp.zeros((6, n_all), y0.dtype))

        def stage(i, u):
            f = rate(t0 + C_[i] * h, y0 + jnp.sum(A_[i][:, None] * u, axis=0))
            r = f + jnp.sum(CC_[i][:, None] * u, axis=0) / h + D_[i] * h * f_t
            return jnp.where(rows == i, solve(r)[None], u)

        u = jax.lax.fori_loop(1, 6, stage, u)
        y1, error = y0 + jnp.sum(A_[5][:, None] * u, axis=0) + u[5], u[5]
        # A step too long for the linearisation (e.g. just after an input jump) can overflow:
        # keep y0 and report an infinite error, so that the controller shrinks the step. (With a
        # non-finite y1 the controller's error scale, atol + rtol |y1|, would be non-finite too
        # and so would the next step size: measured, a NaN step after a pressure jump.)
        finite = jnp.all(jnp.isfinite(y1)) & jnp.all(jnp.isfinite(error))
        y1 = jnp.where(finite, y1, y0)
        error = jnp.where(finite, error, jnp.inf)
        f1 = rate(t0 + h, y1)
        H_ = jnp.asarray((H1, H2), dtype=y0.dtype)  # u6 does not enter
        k1, k2 = (jnp.sum(H_[m][:, None] * u[:5], axis=0) for m in range(2))
        dense_info = dict(y0=y0, y1=y1, k=jnp.stack([h * f0, k1, k2, h * f1]))
        # a non-finite step says so (`fixed_steps` then reports a failed step, and
        # `implicit.ReverseSafe` gives it a zero derivative); diffrax rejects it whatever the code
        R = diffrax.RESULTS
        result = R.where(finite, R.successful, R.nonlinear_divergence)
        return y1, error, dense_info, None, result

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)
