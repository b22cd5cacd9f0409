"""The paper's one-group-at-a-time calibration (section 5.2) against our all-at-once fit, on the
same virtual-rig data with a known truth.

Truth: configs/piston_100mm.toml with tau = 2 s. Rig runs (`fitting.rig`, 250 Hz, sensor noise,
seed 0): a sinusoidal servo flow (0.25 Hz, one period) and a 1 MPa line-pressure step (6 s).

Paper's way:
- Stribeck curve off the sinusoidal run: friction F = (p_hyd - p_gas) A - m_p a, with v and a
  from a Savitzky-Golay derivative of the measured position (window 51 samples, cubic), then
  F(v) = sign(v) (F_C + (F_S - F_C) exp(-(v/v_S)^2)) + F_v v fitted by `scipy.optimize.curve_fit`
  to the sliding samples (|v| > 1 mm/s), v_S fixed at the config value (as we fit it below).
- tau off the step response: after a line-pressure step the gas pressure is held near the line
  pressure while the compressed gas cools, so the gas volume (the piston position) creeps on as
  x(t) = x_inf + (x_1 - x_inf) exp(-(t - t_1)/tau); fitted to the measured position from 0.3 s
  after the step (once the fast compression is over) on.

Ours: F_C, F_S, F_v, tau fitted together to both runs through the solver (`fitting`).

    /work/venv/bin/python experiments/calibration_compare.py
"""

import dataclasses
import time
from pathlib import Path

import numpy as np
from scipy.optimize import curve_fit
from scipy.signal import savgol_filter

import jaxacc
from fitting import data, loss, optimize, rig, uncertainty
from jaxacc import parameters as P

ROOT = Path(__file__).resolve().parents[1]
FREE = ["friction.coulomb", "friction.static", "friction.viscous", "gas.thermal_time_constant"]
TRUTH = dict(zip(FREE, [150.0, 200.0, 400.0, 2.0], strict=True))
START = dict(zip(FREE, [140.0, 210.0, 370.0, 2.2], strict=True))
SINE_F, SINE_T, STEP_T, T_STEP = 0.25, 4.0, 6.0, 0.2


def stribeck_from_sine(cols, params):
    """(F_C, F_S, F_v) read off the sinusoidal run (the paper's Stribeck-curve method)."""
    t, x = cols["t"], cols["x"]
    dt = t[1] - t[0]
    v = savgol_filter(x, 51, 3, deriv=1, delta=dt)
    a = savgol_filter(x, 51, 3, deriv=2, delta=dt)
    g = params.geometry
    force = (cols["p_hyd"] - cols["p_gas"]) * float(g.area) - float(g.piston_mass) * a
    v_s = float(params.friction.stribeck_velocity)
    sel = np.abs(v) > 1e-3

    def curve(v, fc, fs, fv):
        return np.sign(v) * (fc + (fs - fc) * np.exp(-((v / v_s) ** 2))) + fv * v

    popt, _ = curve_fit(curve, v[sel], force[sel], p0=[START[k] for k in FREE[:3]])
    return dict(zip(FREE[:3], popt, strict=True))


def tau_from_step(cols):
    """tau read off the step response's creep of the gas volume (exponential fit to x)."""
    sel = cols["t"] >= T_STEP + 0.3
    t, p = cols["t"][sel] - cols["t"][sel][0], cols["x"][sel]

    def curve(t, p_inf, dp, tau):
        return p_inf + dp * np.exp(-t / tau)

    popt, _ = curve_fit(curve, t, p, p0=[p[-1], p[0] - p[-1], START[FREE[3]]])
    return popt[2]


def main():
    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    truth_cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, TRUTH))
    start_cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, START))
    sine = rig.measure(truth_cfg, "sine", SINE_T, seed=0, frequency=SINE_F)
    step = rig.measure(truth_cfg, "step", STEP_T, seed=0, t_step=T_STEP)
    one = {**stribeck_from_sine(sine, truth_cfg.params), FREE[3]: tau_from_step(step)}

    exps = []
    for c in (sine, step):
        inp = "q" if "q" in c else "p_line"
        m = data.Measurement(inp, c["t"], "flow" if inp == "q" else "pressure", c[inp], None,
                             {k: c[k] for k in data.CHANNELS})
        exps.append(data.experiment(start_cfg, m))
    pr = loss.Problem(exps, FREE)
    t0 = time.perf_counter()
    res = optimize.fit(pr, iterations=20, progress=False)
    wall = time.perf_counter() - t0
    _, std, _, _ = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
    std = std[:len(FREE)]  # marginal over the nuisance initial positions
    print(f"rig: sine {SINE_F} Hz {SINE_T} s, step 1 MPa {STEP_T} s, 250 Hz, seed 0")
    print(f"all-at-once fit: {wall:.1f} s (incl. compile), {res['iterations']} iterations")
    print(f"{'parameter':28s} {'truth':>9s} {'one-group':>10s} {'error':>8s} {'all-at-once':>12s} "
          f"{'error':>8s} {'std':>7s}")
    for k, s in zip(FREE, std, strict=True):
        t, a, b = TRUTH[k], one[k], res["values"][k]
        print(f"{k:28s} {t:9.4g} {a:10.5g} {100 * (a / t - 1):+7.2f}% {b:12.5g} "
              f"{100 * (b / t - 1):+7.2f}% {100 * s / t:6.2f}%")


if __name__ == "__main__":
    main()
