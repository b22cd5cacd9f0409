"""Sensitivities of the design metrics to the sampled keys (`sensitivity.csv` of `montecarlo`).

Per (metric, key): the nominal value of the key, the local derivative d metric / d key at the
nominal point (forward-mode autodiff through the solver, one `jax.jvp` per key with
`diffrax.ForwardMode`), the elasticity (derivative x key / metric, the % change of the metric
per % change of the key) and Spearman's rank correlation between key and metric over the
successful samples (global: includes nonlinearity and interactions). A cell that cannot be
computed stays empty with its cause in the last column (never NaN, never a made-up 0).
"""

import csv
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from ..physics import parameters
from ..solve import Status, shared_simulate
from ..solve import metrics as M
from ..solve.compiled import QUICK, filter_cached, in_background, prepare


def fmt(v):
    return f"{v:.10g}"


def _value_and_jacobian(model, settings, keys, params, x):
    """(d metrics / d x, (metrics, status)) at the values `x` of `keys`, forward mode: one
    `jax.jvp` per key, mapped (`lax.map`), not `jax.jacfwd`'s `vmap` of it. The program then
    holds one tangent's solve and no batched copy of it: measured on configs/piston_100mm.toml
    (4 keys, scratch, one process each, no cache) trace 3.6-4.6 s against 6.2-7.7 s and XLA
    compile 8.5-9.7 s against 8.6-9.3 s; it runs 0.44 s against 0.14 s (once per study), with
    the same derivatives to the printed digits."""

    model = M.with_bookkeeping(model)

    def f(x):
        p = parameters.set_many(params, dict(zip(keys, x, strict=True)))
        sol = shared_simulate(model, settings)(p)
        return M.design_metrics(model, p, sol), sol.status

    def column(e):  # d metrics / d x along e, with the values (the same in every column)
        (metrics, status), (dm, _) = jax.jvp(f, (x,), (e,))
        return dm, (metrics, status)

    # the metrics are scalars: each one's derivatives come out as a (keys,) vector, as jacfwd's
    jac, values = jax.lax.map(column, jnp.eye(len(keys), dtype=x.dtype))
    return jac, jax.tree.map(lambda a: a[0], values)


def _program(cfg, keys):
    """`(name, fn, *args)` of the sensitivities' program (`filter_cached`, `prepare`)."""
    x0 = jnp.array([parameters.get(cfg.params, k) for k in keys])
    return (
        "sensitivities",
        _value_and_jacobian,
        cfg.model,
        cfg.settings,
        tuple(keys),
        cfg.params,
        x0,
    )


# The program runs once per study, so it is compiled without LLVM's optimisations (`QUICK`),
# and computed in the background: measured on configs/piston_100mm.toml (4 keys, scratch, one
# process each, no cache), XLA's compile 6.1-7.7 s wall (6.6-8.3 s CPU) against 8.1-10.0 s
# (10.6-13.1 s CPU), the run 0.85-1.03 s against 0.47-0.51 s; the derivatives the same to
# 1.3e-7 relative, but for the energy-balance residual's (a round-off quantity itself, 1.4e-2)
HOW = dict(what="the sensitivities", options=QUICK)


def start_sensitivities(cfg, keys, announce=None):
    """Start `local_sensitivities(cfg, keys)`: its program traced now, compiled and then run
    in the background (`jaxacc.solve.compiled.prepare`, `in_background`), while a Monte Carlo
    study solves its samples and draws its plots; its batch reuses their trace of the solve.
    Returns a Future of the result; None without a cache folder (nothing is prepared then:
    `local_sensitivities` traces and compiles in the caller's thread when called).
    `announce(message)`: before a trace from scratch."""
    if not prepare(*_program(cfg, keys), announce=announce, **HOW):
        return None
    return in_background(local_sensitivities, cfg, keys)


def local_sensitivities(cfg, keys):
    """`(x0, metrics, jacobian, status)` at the nominal point `x0` of `keys`: `{metric: value}`,
    `{metric: [d metric / d key for key in keys]}` by forward-mode autodiff through the solver
    (one `jax.jvp` per key, `diffrax.ForwardMode`), and the nominal solve's status code."""
    program = _program(cfg, keys)
    *_, x0 = program
    jac, (val, status) = filter_cached(*program, **HOW)
    return (
        np.asarray(x0),
        {k: np.asarray(v) for k, v in val.items()},
        {k: np.asarray(v) for k, v in jac.items()},
        int(status),
    )


NO_RANK_CORRELATION = (
    "rank correlation undefined: under 2 samples or a constant or non-finite column"
)


def spearman(a, b):
    """Spearman's rank correlation of two samples, tied values at their average rank (the usual
    definition: `scipy.stats.spearmanr`); None when it is undefined (fewer than two values, or
    either sample constant or not finite)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    finite = np.all(np.isfinite(a)) and np.all(np.isfinite(b))
    if len(a) < 2 or not finite or np.all(a == a[0]) or np.all(b == b[0]):
        return None
    return float(stats.spearmanr(a, b).statistic)


def write(path, cfg, keys, rows_ok, metrics_ok, started=None):
    """sensitivity.csv (see the module docstring) for the successful samples' rows and
    metrics; returns the path. `started`: the Future of `start_sensitivities(cfg, keys)`, if
    any (else they are computed here)."""
    x0, val, jac, status = local_sensitivities(cfg, keys) if started is None else started.result()
    # Cells that cannot be computed stay empty, with the cause in the last column (never NaN,
    # never a made-up 0).
    nominal_cause = "" if status == Status.OK else f"nominal run failed: {Status(status).message}"
    p = Path(path)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "key", "nominal", "derivative", "elasticity", "spearman", "cause"])
        for m, name in enumerate(M.names(cfg.model)):
            for j, key in enumerate(keys):
                d, v = float(jac[name][j]), float(val[name])
                cause = nominal_cause or ("" if np.isfinite(d) else "derivative not finite")
                deriv = "" if cause else fmt(d)
                el = "" if cause or v == 0 else fmt(d * x0[j] / v)
                rho = spearman(rows_ok[:, j], metrics_ok[:, m])
                if rho is None:
                    cause = f"{cause}; {NO_RANK_CORRELATION}" if cause else NO_RANK_CORRELATION
                w.writerow(
                    [name, key, fmt(x0[j]), deriv, el, "" if rho is None else fmt(rho), cause]
                )
    return p
