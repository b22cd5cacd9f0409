"""JAX-RHS Radau (the first baseline, kept for reference): scipy Radau on jaxacc's own RHS.

Not what a user would write: each RHS call pays ~100 us of JAX dispatch, 4-6x slower than the
plain-numpy RHS of `baseline_numpy.py`, which the benchmarks now compare against.

`radau_simulate(cfg, rtol, atol)` integrates `Accumulator.__call__` -- the very vector field that
`jaxacc.simulate` hands to diffrax, on the same scaled states -- with
`scipy.integrate.solve_ivp(method="Radau")`. The right-hand side and its Jacobian (`jax.jacfwd`)
are jitted once and called from numpy, so the comparison measures the integrator, not Python
overhead in the model. Input jumps (step inputs) are honoured by restarting the integration at
each jump instant, as diffrax does with its `jump_ts`.

Used by `experiments/bench_batch.py` and any other benchmark that needs an independent stiff
solver. Run directly for a one-line summary:

    /work/venv/bin/python experiments/radau_baseline.py configs/piston_100mm.toml
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import jaxacc

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does


def radau_functions(cfg):
    """Jitted numpy-callable `(rhs(t, y), jac(t, y), y0, scales)` on the scaled states of `cfg`."""
    model, params = cfg.model, cfg.params
    derived = model.derived(params)
    y0 = np.asarray(model.initial_state(params, derived) / derived.scales)
    args = (params, derived)
    f = jax.jit(lambda t, y: model(t, y, args))
    jac = jax.jit(jax.jacfwd(lambda t, y: model(t, y, args), argnums=1))
    rhs_np = lambda t, y: np.asarray(f(jnp.asarray(t, float), jnp.asarray(y)))  # noqa: E731
    jac_np = lambda t, y: np.asarray(jac(jnp.asarray(t, float), jnp.asarray(y)))  # noqa: E731
    return rhs_np, jac_np, y0, np.asarray(derived.scales)


def radau_simulate(cfg, rtol, atol):
    """Solve `cfg` with scipy Radau on jaxacc's scaled states, saving at `cfg.settings.ts`.

    Returns `(ts, states, nfev, nsteps, wall)`: save times [s], `{state name: array}` in physical
    units, right-hand-side evaluations (Jacobian evaluations not counted), accepted steps (the
    segments of scipy's dense output) and the wall time [s] of the integration alone (the RHS and
    Jacobian are compiled before the clock starts).
    """
    rhs, jac, y0, scales = radau_functions(cfg)
    ts = np.asarray(cfg.settings.ts)
    rhs(0.0, y0)
    jac(0.0, y0)  # compile outside the timing
    jumps = cfg.params.input.jump_times()
    cuts = [] if jumps is None else [float(j) for j in np.asarray(jumps) if 0 < j < ts[-1]]
    edges = [0.0, *sorted(cuts), float(ts[-1])]
    ys, nfev, nsteps = [], 0, 0
    y = y0
    start = time.perf_counter()
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        last = i == len(edges) - 2
        mask = (ts >= a) & ((ts <= b) if last else (ts < b))
        sol = solve_ivp(
            rhs,
            (a, b),
            y,
            method="Radau",
            rtol=rtol,
            atol=atol,
            jac=jac,
            t_eval=ts[mask],
            dense_output=True,
        )
        if sol.status != 0:
            raise RuntimeError(f"Radau failed on [{a}, {b}]: {sol.message}")
        ys.append(sol.y.T)
        nfev += sol.nfev
        nsteps += len(sol.sol.ts) - 1
        y = sol.sol(b)
    wall = time.perf_counter() - start
    phys = np.concatenate(ys, axis=0) * scales
    states = {n: phys[:, k] for k, n in enumerate(cfg.model.state_names)}
    return ts, states, nfev, nsteps, wall


if __name__ == "__main__":
    cfg = jaxacc.load_config(sys.argv[1] if len(sys.argv) > 1 else "configs/piston_100mm.toml")
    s = cfg.settings
    ts, states, nfev, nsteps, wall = radau_simulate(cfg, s.rtol, s.atol)
    print(
        f"Radau: {nsteps} steps, {nfev} RHS evaluations, {wall:.2f} s; "
        f"p_hyd {states['p_hyd'].min() / 1e6:.4f}..{states['p_hyd'].max() / 1e6:.4f} MPa"
    )
