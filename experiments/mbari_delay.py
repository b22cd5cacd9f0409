"""The delay of a log's pressure channels behind its position, identified by a fit.

A data logger may stamp the pressure samples later than the position samples. The increment
correlation of `mbari_import.pressure_lag` finds such a delay when the pressure follows the
position almost at once (the lower chamber of the 2021 log: 16 samples = 0.32 s), but heat
exchange also shifts the pressure against the position, and its correlation is flat over
0.1-0.3 s (the upper chamber of the same log: its peak at 7 samples is 0.869 against 0.857 at
16). A fit separates the two: `log_delay` takes the whole-sample delay k (at the log's own
rate) that minimises the summed mean square error of a closed-form gas spring fitted to every
chamber with its pressure shifted back by k. The pressure channels share the logger, so k is one
number for the log.

The closed-form spring is an ideal gas with the thermal time constant (eqs. 1-3 of the paper
with pv = RT, c_v = 5/2 R): with theta = T V^(gamma - 1),

    dtheta/dt = (T_amb V^(gamma - 1) - theta) / tau,

integrated exactly over each sample interval with V^(gamma - 1) at the interval's midpoint (a
first-order recursive filter when the samples are evenly spaced), and
p = m R T / V with m R = p0 V0 / T0. Its free parameters are the volume at x = 0, tau and (when
`fit_t0`) the initial temperature. It is a nuisance model for the delay only; the study's
models are then fitted to the one shifted log.
"""

import math

import mbari_import as mi
import numpy as np

GAMMA = 1.4  # c_p / c_v of nitrogen as an ideal diatomic gas


def ideal_tau(t, V, p0, tau, T0, t_amb=mi.AMBIENT):
    """p [Pa] at every sample of the ideal gas + tau spring charged with p0 at V[0], T0."""
    from scipy.signal import lfilter

    e = GAMMA - 1.0
    forcing = t_amb * (0.5 * (V[1:] + V[:-1])) ** e
    dt = np.diff(t)
    theta0 = T0 * V[0] ** e
    if np.allclose(dt, dt[0], rtol=1e-6, atol=0.0):  # theta[k] = a theta[k-1] + (1 - a) f
        a = math.exp(-dt[0] / tau)
        rest = lfilter([1.0 - a], [1.0, -a], forcing, zi=[a * theta0])[0]
        theta = np.concatenate([[theta0], rest])
    else:
        decay = np.exp(-dt / tau)
        theta = np.empty_like(V)
        theta[0] = theta0
        for k in range(1, len(V)):
            theta[k] = forcing[k - 1] + (theta[k - 1] - forcing[k - 1]) * decay[k - 1]
    return p0 * V[0] / T0 * (theta / V**e) / V


def fit_ideal_tau(name, data, fit_t0=False):
    """Least-squares fit of `ideal_tau` to one chamber's `{t, x, p_gas}`; returns
    (mean square error in (% of the pressure range)^2, (V_g0, tau, T0))."""
    from scipy.optimize import least_squares

    area = mi.CHAMBERS[name][1]
    lo, hi = mi.CHAMBERS[name][2]
    t, p = data["t"], data["p_gas"]

    def unpack(q):
        return q[0], q[1], q[2] if fit_t0 else mi.AMBIENT

    def res(q):
        v_g0, tau, T0 = unpack(q)
        return (ideal_tau(t, v_g0 - area * data["x"], p[0], tau, T0) - p) / np.ptp(p) * 100.0

    q0 = [mi.gas_volume(name, 0.5 * (lo + hi)), 10.0] + ([mi.AMBIENT] if fit_t0 else [])
    low = [area * mi.STROKE * 1.001, 0.1] + ([200.0] if fit_t0 else [])
    high = [1.0, 100.0] + ([400.0] if fit_t0 else [])
    scale = [0.01, 1.0] + ([10.0] if fit_t0 else [])
    sol = least_squares(res, q0, bounds=(low, high), x_scale=scale)
    return float(np.mean(sol.fun**2)), unpack(sol.x)


def log_delay(chambers, every=1, fit_t0=False, max_lag=0.6):
    """The whole-sample delay k in [0, max_lag] of the pressure channels of a log
    (`{chamber: {t, x, p_gas}}` at the log's own rate) that minimises the summed mean square
    error of `fit_ideal_tau` over its chambers (each fitted on every `every`-th sample of the
    shifted log). Returns (k, {k: summed mean square error})."""
    any_chamber = next(iter(chambers.values()))
    dt = float(np.mean(np.diff(any_chamber["t"])))
    profile = {}
    for k in range(int(max_lag / dt) + 1):
        total = 0.0
        for name, data in chambers.items():
            d = {n: v[::every] for n, v in mi.shift_pressure(data, k).items()}
            total += fit_ideal_tau(name, d, fit_t0)[0]
        profile[k] = total
    return min(profile, key=profile.get), profile
