"""Where the time of one simulation goes, and what the solver options change .

For `configs/piston_100mm.toml` (62.5 s, rtol 1e-6) this prints
  1. the cost of the pieces of one implicit step, each timed inside a compiled loop so that no
     Python dispatch is counted: one vector-field evaluation, its Jacobian (all N columns, and
     only the n non-quadrature ones), a dense LU solve of N x N and of n x n;
  2. solver variants, each compiled once and then timed interleaved with the others (min and
     median of several calls, so that load from other processes hits all variants alike):
     steps, rejected steps, wall time per solve and per attempted step, and the pressure error
     against a tight solve (rtol 1e-10).
The variants are made by swapping what `jaxacc.solve` builds (its root finder's linear solver,
the controller) while tracing, so the solve itself is the shipped one.

    /work/venv/bin/python experiments/profile_solver.py [--reps 7]

Findings are written up in docs/performance.md.
"""

import argparse
import contextlib
import functools
import platform
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import jaxacc
import jaxacc.solve as solve_module

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "piston_100mm.toml"


def loop_time(fn, x, n=2000):
    """Seconds per call of `fn(x)` (x -> x-shaped), measured as n calls in one compiled loop."""
    body = jax.jit(lambda x: jax.lax.fori_loop(0, n, lambda i, c: fn(c) * 1e-30 + x, x))
    body(x).block_until_ready()
    t = time.perf_counter()
    body(x).block_until_ready()
    return (time.perf_counter() - t) / n


def pieces(cfg):
    """Microbenchmarks of one vector-field evaluation, Jacobian and linear solve."""
    model, params = cfg.model, cfg.params
    d = model.derived(params)
    y0 = model.initial_state(params, d) / d.scales
    n_all, n_q = y0.size, model.n_quadratures
    n = n_all - n_q
    f = lambda y: model(0.3, y, (params, d))  # noqa: E731
    jac_full = lambda y: jax.jacfwd(f)(y).sum(axis=1)  # noqa: E731

    def jac_base(y):
        rows = jax.vmap(lambda e: jax.jvp(f, (y,), (e,))[1])(jnp.eye(n_all)[:n])
        return jnp.pad(rows.sum(0), (0, 0))

    a_full = jnp.eye(n_all) + 1e-3 * jax.jacfwd(f)(y0)
    a_base = a_full[:n, :n]
    out = {
        "vector field": loop_time(f, y0),
        f"Jacobian, {n_all} columns (jacfwd)": loop_time(jac_full, y0),
        f"Jacobian, {n} columns (QuadratureLU)": loop_time(jac_base, y0),
        f"LU solve {n_all}x{n_all}": loop_time(lambda y: jnp.linalg.solve(a_full, y), y0),
        f"LU solve {n}x{n}": loop_time(
            lambda y: jnp.concatenate([jnp.linalg.solve(a_base, y[:n]), y[n:]]), y0
        ),
    }
    return out


@contextlib.contextmanager
def patched(n_quadratures=None, pid=None):
    """Trace `jaxacc.simulate` with another linear solver or controller coefficients."""
    orig_solver, orig_pid = solve_module.implicit_solver, diffrax.PIDController
    if n_quadratures is not None:
        solve_module.implicit_solver = lambda name, rtol, n: orig_solver(name, rtol, n_quadratures)
    if pid is not None:
        diffrax.PIDController = functools.partial(orig_pid, **pid)
    try:
        yield
    finally:
        solve_module.implicit_solver, diffrax.PIDController = orig_solver, orig_pid


def compiled(cfg, settings, **patch):
    """A compiled solve of `cfg` under `patch`, with its compile time [s]."""
    fn = jax.jit(lambda p: jaxacc.simulate(cfg.model, p, settings))
    with patched(**patch):
        t = time.perf_counter()
        exe = fn.lower(cfg.params).compile()
    return exe, time.perf_counter() - t


def settings_like(s, **kw):
    base = dict(
        duration=s.duration,
        sample_rate=s.sample_rate,
        solver=s.solver,
        rtol=s.rtol,
        atol=s.atol,
        max_steps=s.max_steps,
    )
    return jaxacc.Settings(**{**base, **kw})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {jax.device_count()} "
        f"{jax.default_backend()} device(s), jax {jax.__version__}, "
        f"diffrax {diffrax.__version__}"
    )
    cfg = jaxacc.load_config(CONFIG)
    s = cfg.settings

    print("\n1. one implicit step's pieces (us per call, in a compiled loop)")
    for k, v in pieces(cfg).items():
        print(f"   {k:40s} {v * 1e6:8.2f}")

    tight, _ = compiled(cfg, settings_like(s, rtol=1e-10, atol=1e-13, max_steps=400_000))
    ref = np.asarray(tight(cfg.params).states["p_hyd"])
    nq = cfg.model.n_quadratures
    variants = {
        "shipped (QuadratureLU)": dict(),
        "full LU (13x13)": dict(n_quadratures=0),
        "PID p=0.2 i=0.4": dict(pid=dict(pcoeff=0.2, icoeff=0.4)),
        "PID p=0.1 i=0.7": dict(pid=dict(pcoeff=0.1, icoeff=0.7)),
        "Kvaerno3": dict(settings=settings_like(s, solver="Kvaerno3")),
        "Kvaerno4": dict(settings=settings_like(s, solver="Kvaerno4")),
    }
    exes = {}
    print(f"\n2. variants (quadrature states: {nq}); compiling ...")
    for name, v in variants.items():
        v = dict(v)
        exes[name] = compiled(cfg, v.pop("settings", s), **v)
    times = {name: [] for name in exes}
    for _ in range(args.reps):
        for name, (exe, _) in exes.items():
            t = time.perf_counter()
            sol = exe(cfg.params)
            sol.ts.block_until_ready()
            times[name].append(time.perf_counter() - t)
    print(
        f"   {'variant':24s} {'compile s':>9s} {'steps':>6s} {'rej':>5s} {'min ms':>8s} "
        f"{'med ms':>8s} {'us/step':>8s} {'p err':>8s}"
    )
    for name, (exe, tc) in exes.items():
        sol = exe(cfg.params)
        steps, rej = int(sol.steps), int(sol.rejected_steps)
        err = float(np.max(np.abs(np.asarray(sol.states["p_hyd"]) - ref) / ref))
        w = np.array(times[name])
        print(
            f"   {name:24s} {tc:9.2f} {steps:6d} {rej:5d} {w.min() * 1e3:8.1f} "
            f"{np.median(w) * 1e3:8.1f} {w.min() / (steps + rej) * 1e6:8.1f} {err:8.1e}"
        )


if __name__ == "__main__":
    main()
