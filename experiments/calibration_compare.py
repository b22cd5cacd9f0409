"""The paper's one-group-at-a-time calibration (section 5.2) against our all-at-once fit, on the
same virtual-rig data with a known truth.

Truth: configs/piston_100mm.toml with tau = 2 s. Rig runs (`jaxacc.studies.rig`, 250 Hz, sensor
noise, seed 0): a sinusoidal servo flow (0.25 Hz, one period) and a 1 MPa line-pressure step (6 s).

Paper's way:
- Stribeck curve off the sinusoidal run: friction F = (p_hyd - p_gas) A - m_p a, with v and a
  from a Savitzky-Golay derivative of the measured position (window 51 samples, cubic); the
  sliding samples (|v| > 1 mm/s) are averaged in velocity bins (the measured Stribeck curve),
  and F(v) = sign(v) (F_C + (F_S - F_C) exp(-(v/v_S)^2)) + F_v v is fitted to the bin means by
  `scipy.optimize.curve_fit`, v_S fixed at the config value (as in the fit below).
- tau off the step response, as the paper does it: "iterated in the simulation model" until the
  simulated pressure matches, i.e. a one-parameter fit through the solver to the step run, with
  the friction fixed at the values just read off the Stribeck curve. (A plain exponential fitted
  to the measured creep of x after the step measures the constant-pressure time constant,
  about gamma tau, not tau.)

Ours: F_C, F_S, F_v, tau fitted together to both runs through the solver (`fitting`).

    python experiments/calibration_compare.py

Results: experiments/results/calibration_compare.json.
"""

import dataclasses
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import numpy as np  # noqa: E402
from scipy.optimize import curve_fit  # noqa: E402
from scipy.signal import savgol_filter  # noqa: E402

import jaxacc  # noqa: E402
from fitting import loss, optimize, uncertainty  # noqa: E402
from jaxacc.io import measurements as data  # noqa: E402
from jaxacc.physics import parameters as P  # noqa: E402
from jaxacc.studies import rig  # noqa: E402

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

    def curve(v, fc, bump, fv):  # bump = F_S - F_C >= 0
        return np.sign(v) * (fc + bump * np.exp(-((v / v_s) ** 2))) + fv * v

    edges = np.quantile(v[sel], np.linspace(0.0, 1.0, 41))  # 40 bins, equal counts
    idx = np.clip(np.searchsorted(edges, v[sel]) - 1, 0, 39)
    vb = np.array([v[sel][idx == i].mean() for i in range(40)])
    fb = np.array([force[sel][idx == i].mean() for i in range(40)])
    p0 = [START[FREE[0]], START[FREE[1]] - START[FREE[0]], START[FREE[2]]]
    (fc, bump, fv), _ = curve_fit(curve, vb, fb, p0=p0, bounds=(0.0, np.inf))
    return dict(zip(FREE[:3], (fc, fc + bump, fv), strict=True))


def experiment(cfg, cols):
    """A `fitting` experiment of the rig run `cols` under `cfg`."""
    inp = "q" if "q" in cols else "p_line"
    m = data.Measurement(
        inp,
        cols["t"],
        "flow" if inp == "q" else "pressure",
        cols[inp],
        None,
        {k: cols[k] for k in data.CHANNELS if k in cols},
    )
    return data.experiment(cfg, m)


def tau_from_step(cfg, cols, friction):
    """tau iterated in the simulation of the step run, friction fixed (the paper's way)."""
    cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, friction))
    pr = loss.Problem([experiment(cfg, cols)], FREE[3:])
    return optimize.fit(pr, iterations=20, progress=False)["values"][FREE[3]]


def main():
    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    truth_cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, TRUTH))
    start_cfg = dataclasses.replace(cfg, params=P.set_many(cfg.params, START))
    sine = rig.measure(truth_cfg, "sine", SINE_T, seed=0, frequency=SINE_F)
    step = rig.measure(truth_cfg, "step", STEP_T, seed=0, t_step=T_STEP)
    stribeck = stribeck_from_sine(sine, truth_cfg.params)
    print(
        "Stribeck curve read off the sine run:",
        {k: round(float(v), 2) for k, v in stribeck.items()},
    )
    one = {**stribeck, FREE[3]: tau_from_step(start_cfg, step, stribeck)}

    pr = loss.Problem([experiment(start_cfg, c) for c in (sine, step)], FREE)
    t0 = time.perf_counter()
    res = optimize.fit(pr, iterations=20, progress=False)
    wall = time.perf_counter() - t0
    _, std, _, _ = uncertainty.covariance(res["J"], res["r"], pr.dx_du(res["u"]))
    std = std[: len(FREE)]  # marginal over the nuisance initial positions
    print(f"rig: sine {SINE_F} Hz {SINE_T} s, step 1 MPa {STEP_T} s, 250 Hz, seed 0")
    print(f"all-at-once fit: {wall:.1f} s (incl. compile), {res['iterations']} iterations")
    print(
        f"{'parameter':28s} {'truth':>9s} {'one-group':>10s} {'error':>8s} {'all-at-once':>12s} "
        f"{'error':>8s} {'std':>7s}"
    )
    table = {}
    for k, s in zip(FREE, std, strict=True):
        t, a, b = TRUTH[k], one[k], res["values"][k]
        print(
            f"{k:28s} {t:9.4g} {a:10.5g} {100 * (a / t - 1):+7.2f}% {b:12.5g} "
            f"{100 * (b / t - 1):+7.2f}% {100 * s / t:6.2f}%"
        )
        table[k] = dict(
            truth=t,
            one_group=float(a),
            one_group_error=float(a) / t - 1,
            all_at_once=float(b),
            all_at_once_error=float(b) / t - 1,
            std=float(s) / t,
        )
    args = dict(sine_hz=SINE_F, sine_s=SINE_T, step_s=STEP_T, t_step=T_STEP, seed=0)
    figures = dict(fit_seconds=wall, iterations=res["iterations"], parameters=table)
    write_results("calibration_compare", args, MACHINE, figures)


if __name__ == "__main__":
    main()
