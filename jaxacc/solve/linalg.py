"""Small dense LU with partial pivoting, written in elementwise JAX operations.

The Newton systems of the implicit stages are 5 x 5 (7 x 7 with every extension). JAX's
`jax.scipy.linalg.lu_factor` lowers to a LAPACK custom call, one call per matrix (~1 us each
under vmap, measured in `experiments/profile_solver.py`), and a custom call keeps XLA:CPU from
compiling the loops around it into one kernel (`setup.enable_small_loop_kernels`). Unrolled
over the static size, the factorisation and the solves below are a few dozen fused
elementwise operations with no custom call, no dot and no scatter: XLA then compiles the
whole solver loop into one kernel, and under vmap the operations vectorise over the batch.

`lu_factor(A) -> (lu, perm)` with `A[perm] = L U` (L unit lower, stored below the diagonal of
`lu`); `lu_solve(lu, perm, b, trans)` solves `A x = b` or `A^T x = b`; `solve(A, b)` both.
`jaxacc.solve.dense.project` uses `solve` for its 2 x 2 systems, one per saved sample: vmapped over
3126 samples, LAPACK's call per matrix made the projection cost a third of the simulation.
"""

import jax.numpy as jnp


def lu_factor(a):
    """LU factorisation with partial pivoting of a square matrix `a` (static size n).

    Returns `(lu, perm)`: `a[perm] == L @ U`, L unit lower triangular (below the diagonal of
    `lu`), U upper triangular (on and above it). Row swaps are arithmetic on one-hot rows, so
    the trace has no dynamic indexing and no scatter."""
    n = a.shape[0]
    rows = jnp.arange(n)
    perm = rows
    for k in range(n - 1):
        p = k + jnp.argmax(jnp.abs(a[k:, k]))
        e_k, e_p = (rows == k).astype(a.dtype), (rows == p).astype(a.dtype)
        row_k, row_p = a[k], jnp.sum(e_p[:, None] * a, axis=0)
        a = a + jnp.outer(e_k - e_p, row_p - row_k)  # swap rows k and p (nothing if p == k)
        perm_p = jnp.sum(jnp.where(rows == p, perm, 0))
        perm = jnp.where(rows == k, perm_p, jnp.where(rows == p, perm[k], perm))
        factors = a[k + 1 :, k] / a[k, k]
        lower = a[k + 1 :, k + 1 :] - jnp.outer(factors, a[k, k + 1 :])
        a = jnp.concatenate(
            [a[: k + 1], jnp.concatenate([a[k + 1 :, :k], factors[:, None], lower], axis=1)]
        )
    return a, perm


def lu_solve(lu, perm, b, trans=False):
    """Solve `A x = b` (or `A^T x = b` with `trans`) from `lu_factor(A)`; `b` a vector."""
    n = lu.shape[0]
    x = [None] * n
    if not trans:
        pb = _permute(b, perm)  # (P b)_i = b[perm_i]
        for i in range(n):  # L y = P b
            x[i] = pb[i] - sum((lu[i, j] * x[j] for j in range(i)), 0.0)
        for i in reversed(range(n)):  # U x = y
            x[i] = (x[i] - sum((lu[i, j] * x[j] for j in range(i + 1, n)), 0.0)) / lu[i, i]
        return jnp.stack(x)
    for i in range(n):  # U^T w = b
        x[i] = (b[i] - sum((lu[j, i] * x[j] for j in range(i)), 0.0)) / lu[i, i]
    for i in reversed(range(n)):  # L^T u = w
        x[i] = x[i] - sum((lu[j, i] * x[j] for j in range(i + 1, n)), 0.0)
    return _permute(jnp.stack(x), perm, inverse=True)  # A^T = U^T L^T P: x = P^T u


def _permute(v, perm, inverse=False):
    """`v[perm]` (or, `inverse`, the `x` with `x[perm] = v`) as a one-hot sum, no gather or
    scatter of a traced index."""
    n = v.shape[0]
    one_hot = perm[:, None] == jnp.arange(n)[None, :]  # [i, j]: perm_i == j
    if inverse:
        return jnp.sum(jnp.where(one_hot, v[:, None], 0.0), axis=0)
    return jnp.sum(jnp.where(one_hot, v[None, :], 0.0), axis=1)


def solve(a, b):
    """`a^-1 b` for a square `a` and a vector `b` (`lu_factor` then `lu_solve`)."""
    return lu_solve(*lu_factor(a), b)
