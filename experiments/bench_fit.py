"""Benchmark of the identification (`fitting/`): what a fit costs and what it recovers.

Truth: configs/piston_100mm.toml with tau = 2 s. Data: the virtual rig's 0.5 Hz sinusoidal flow
run (4 s) and a 1 MPa line-pressure step (6 s), 250 Hz, sensor model of `fitting.rig`, seed 0.
Free: F_C, F_S, F_v, tau, started 5-10 % off the truth.

Prints: the machine; compile and run time of one forward loss, of one loss-and-gradient with
reverse mode (diffrax RecursiveCheckpointAdjoint, the default of `jaxacc.simulate`) and with
forward mode (diffrax ForwardMode + jax.jacfwd), and of the residual Jacobian the
Levenberg-Marquardt loop uses; the ratios to the forward loss; the wall time of the fit; the
recovered parameters with their errors and Gauss-Newton stds.

    /work/venv/bin/python experiments/bench_fit.py
"""

import dataclasses
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

import jaxacc
from fitting import data, loss, optimize, rig, uncertainty
from jaxacc import parameters as P

jaxacc.setup.configure_process()  # float64 and the compilation cache, as the CLI does

ROOT = Path(__file__).resolve().parents[1]
FREE = ["friction.coulomb", "friction.static", "friction.viscous", "gas.thermal_time_constant"]
TRUTH = [150.0, 200.0, 400.0, 2.0]
START = [140.0, 210.0, 370.0, 2.2]
RUNS = {"sine": 4.0, "step": 6.0}


def timed(f, repeat=5):
    """(first call incl. compile [s], median of `repeat` further calls [s], result)."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(f())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        times.append(time.perf_counter() - t0)
    return first, float(np.median(times)), out


def main():
    print(
        f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cpus; jax {jax.__version__} on {jax.devices()}"
    )
    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    truth_cfg = dataclasses.replace(
        cfg, params=P.set_many(cfg.params, dict(zip(FREE, TRUTH, strict=True)))
    )
    start_cfg = dataclasses.replace(
        cfg, params=P.set_many(cfg.params, dict(zip(FREE, START, strict=True)))
    )
    exps = []
    for run, duration in RUNS.items():
        c = rig.measure(truth_cfg, run, duration, seed=0, frequency=0.5)
        inp = "q" if "q" in c else "p_line"
        m = data.Measurement(
            run,
            c["t"],
            "flow" if inp == "q" else "pressure",
            c[inp],
            None,
            {k: c[k] for k in data.CHANNELS},
        )
        exps.append(data.experiment(start_cfg, m))
    pr = loss.Problem(exps, FREE)
    print(f"data: {', '.join(f'{r} {d:g} s' for r, d in RUNS.items())}; {pr.n_residuals} residuals")
    u = pr.u0()
    rows = {
        "forward loss": lambda: pr.loss(u)[0],
        "loss+grad reverse (RecursiveCheckpointAdjoint)": lambda: pr.loss_and_grad(u, "reverse"),
        "loss+grad forward (ForwardMode, jacfwd)": lambda: pr.loss_and_grad(u, "forward"),
        "residual Jacobian (ForwardMode, jacfwd)": lambda: pr.jacobian(u),
    }
    base = None
    for name, f in rows.items():
        first, run, _ = timed(f)
        base = base or run
        print(
            f"{name:50s} first call {first:6.1f} s, then {run * 1e3:7.1f} ms "
            f"({run / base:.2f}x forward loss)"
        )
    t0 = time.perf_counter()
    res = optimize.fit(pr, iterations=20, progress=False)
    wall = time.perf_counter() - t0
    _, std, corr, problems = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
    std, corr = std[: len(FREE)], corr[: len(FREE), : len(FREE)]  # marginal over nuisances
    print(
        f"fit: {wall:.1f} s wall (compiled), {res['iterations']} iterations, "
        f"converged {res['converged']}, loss {res['loss']:.2f}"
    )
    print(
        f"{'parameter':28s} {'truth':>10s} {'start':>10s} {'fitted':>10s} {'error':>8s} {'std':>8s}"
    )
    for k, t, s0, s in zip(FREE, TRUTH, START, std, strict=True):
        v = res["values"][k]
        print(
            f"{k:28s} {t:10.4g} {s0:10.4g} {v:10.5g} {100 * (v / t - 1):+7.2f}% {100 * s / t:7.2f}%"
        )
    print("correlation:\n", np.array2string(corr, precision=2))
    for m in problems:
        print("warning:", m)


if __name__ == "__main__":
    main()
