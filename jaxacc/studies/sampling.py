"""Draws from the `[uncertainty]` table (docs/config-reference.md) for Monte Carlo.

Each entry names a dotted key and a distribution around the config's (nominal) value:

- `normal`, `std` [unit of the key]: value = nominal + std z, z ~ N(0, 1).
- `lognormal`, `sigma` [-]: value = nominal exp(sigma z), so the nominal value is the median
  and sigma the standard deviation of the log; stays positive.
- `uniform`, `low`, `high` [unit of the key]: absolute bounds, value ~ U(low, high).

Sample `i` of seed `s` uses the key `fold_in(PRNGKey(s), i)`, split once per uncertain key in
table order, so a draw depends only on (seed, sample index): not on the number of samples, the
chunk size or the device count. Draws are computed in fixed blocks of `BLOCK` indices so that
even the floating-point evaluation is the same whatever `n` is.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ..io.schema import bound_errors
from ..physics import parameters

BLOCK = 1024


def _draw(spec, nominal, key):
    dist = spec["dist"]
    if dist == "normal":
        return nominal + spec["std"] * jax.random.normal(key)
    if dist == "lognormal":
        return nominal * jnp.exp(spec["sigma"] * jax.random.normal(key))
    return jax.random.uniform(key, minval=spec["low"], maxval=spec["high"])


def sample(params, uncertainty, n, seed=0):
    """`(keys, rows[n, K])`: `n` draws of the uncertain keys (order of the table)."""
    keys = tuple(uncertainty)
    nominal = [float(parameters.get(params, k)) for k in keys]
    root = jax.random.PRNGKey(seed)

    def one(i):
        sub = jax.random.split(jax.random.fold_in(root, i), len(keys))
        return jnp.stack([_draw(uncertainty[k], nominal[j], sub[j]) for j, k in enumerate(keys)])

    f = jax.jit(jax.vmap(one))
    n_pad = -(-n // BLOCK) * BLOCK
    rows = [np.asarray(f(jnp.arange(lo, lo + BLOCK))) for lo in range(0, n_pad, BLOCK)]
    rows = np.concatenate(rows) if rows else np.zeros((0, len(keys)))
    return keys, rows[:n].reshape(n, len(keys))


def invalid(keys, rows):
    """Per row, "invalid draw: <why>" for the first value that breaks its key's schema bound
    (e.g. a negative friction force drawn from a normal distribution), or "" when all are within
    bounds (`io.schema.bound_errors`). Rules between keys need the whole parameter set: see
    `io.schema.member_errors`, which `batch.Batch.invalid` applies to every member."""
    out = bound_errors(keys, rows)
    return np.where(out != "", np.array(["invalid draw: "], object) + out, out)
