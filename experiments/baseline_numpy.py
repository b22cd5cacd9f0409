"""What a careful user would run instead of jaxacc: the model of docs/model.md as a plain Python
RHS + scipy.

The base model of docs/model.md (BWR nitrogen with the project's constants, c_v0 of eq. 3,
energy eq. 1 with T_wall = ambient, LuGre eqs. 6-10, the Hunt-Crossley end stops, fluid eq. 11,
flow input) written from the equations on scalar Python floats (`math`, no JAX, no numpy inside
the RHS), the 5 physical states `x, v, z, T, p_hyd`, with an analytic Jacobian, solved by
`scipy.integrate.solve_ivp` (Radau, BDF, LSODA) and, if the `scikit-sundae` package is installed,
SUNDIALS CVODE (BDF, dense direct linear solver) on the same RHS and Jacobian.

Tolerances mean what they mean in jaxacc: `atol` applies to the states scaled as jaxacc scales
them (stroke, v_S, F_S/sigma0, T_amb, precharge pressure), given to the solvers as the vector
`atol * scale` on the physical states. Only the parameter values are read through jaxacc
(`load_config`); every equation, the gas mass and the initial state are computed here.

    PYTHONPATH=. python experiments/baseline_numpy.py [--config PATH] [--rate 50] [--rtol 1e-6]

prints, for each solver, the wall time of one simulation, its steps and RHS evaluations, and the
error of its saved samples against the rtol 1e-10 Radau solve of this same RHS and against
jaxacc's own rtol 1e-10 solve (which also shows that the RHS here is jaxacc's model).
"""

import argparse
import math
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from jaxacc.setup import configure_process

configure_process()  # float64 and the compilation cache, as the CLI does

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "piston_100mm.toml"
G = 9.80665

# BWR nitrogen (Cooper & Goldfrank 1967), molar table in kPa, m^3/kmol, K -> per-kg SI
_RU, _M = 8.31447e3, 28.013
R = _RU / _M
_B0 = 0.04074 / _M
_A0 = 106.73e3 / _M**2
_C0 = 8.164e5 * 1e3 / _M**2
_b = 0.002328 / _M**2
_GAM = 0.0053 / _M**2
_a = 2.54e3 / _M**3
_c = 7.379e4 * 1e3 / _M**3
_ALPHA = 1.272e-4 / _M**3
# ideal-gas c_p/R fit (Younglove 1982), eq. 3
N1, N2, N3, N4, N5, N6, N7, N8, N9 = (
    -735.210401157252,
    34.2239980411978,
    -0.55764828456762,
    3.50404228308756,
    -1.73390185081005e-5,
    1.74650849766463e-8,
    -3.56892033544348e-12,
    1.00538722808834,
    3353.4061,
)
STATES = ("x", "v", "z", "T_gas", "p_hyd")
# the elementary functions `Model.field` needs, for Python floats
MATH = SimpleNamespace(exp=math.exp, sin=math.sin, fabs=abs, fmax=max)


def bwr_pressure(T, nu):
    """Eq. 2 (with C0/T^2) [Pa]."""
    g = _GAM / nu**2
    return (
        R * T / nu
        + (_B0 * R * T - _A0 - _C0 / T**2) / nu**2
        + (_b * R * T - _a) / nu**3
        + _a * _ALPHA / nu**6
        + _c * (1.0 + g) * math.exp(-g) / (nu**3 * T**2)
    )


def cv0(T, exp=math.exp):
    """Eq. 3, corrected [J/(kg K)] (`exp` for other number types: `Model.field`)."""
    u = N9 / T
    eu = exp(u)
    return R * (
        N1 / T**3
        + N2 / T**2
        + N3 / T
        + (N4 - 1.0)
        + N5 * T
        + N6 * T**2
        + N7 * T**3
        + N8 * u * u * eu / (eu - 1.0) ** 2
    )


def dcv0_dT(T):
    u = N9 / T
    w = math.exp(u)
    dpe_du = u * w * ((2.0 + u) * (w - 1.0) - 2.0 * u * w) / (w - 1.0) ** 3
    return R * (
        -3.0 * N1 / T**4
        - 2.0 * N2 / T**3
        - N3 / T**2
        + N5
        + 2.0 * N6 * T
        + 3.0 * N7 * T**2
        + N8 * dpe_du * (-u / T)
    )


class Model:
    """The 5-state base model with the parameter values of one config, as plain floats."""

    def __init__(self, cfg):
        p = cfg.params
        f = lambda a: float(np.asarray(a))  # noqa: E731
        geo, fr = p.geometry, p.friction
        self.A = math.pi * f(geo.piston_diameter) ** 2 / 4.0
        self.V0, self.Vf0 = f(geo.gas_volume), f(geo.fluid_dead_volume)
        self.L = (self.V0 - f(geo.gas_dead_volume)) / self.A
        self.mp, self.theta = f(geo.piston_mass), f(geo.inclination)
        self.tau, self.Tamb = f(p.gas.thermal_time_constant), f(p.ambient.temperature)
        self.FC, self.FS, self.Fv = f(fr.coulomb), f(fr.static), f(fr.viscous)
        self.s0, self.s1 = f(fr.stiffness), f(fr.damping)
        self.vd, self.vS = f(fr.damping_velocity), f(fr.stribeck_velocity)
        self.B = f(p.fluid.bulk_modulus)
        self.ks, self.beta = f(p.stops.stiffness), f(p.stops.damping)
        inp = p.input
        if type(inp).__name__ != "Sine" or inp.quantity != "flow":
            raise SystemExit("baseline_numpy: only a flow_sine input is written here")
        self.qa, self.qw, self.q0 = f(inp.amplitude), 2 * math.pi * f(inp.frequency), f(inp.offset)
        if cfg.model.mass_given:
            self.m = f(p.gas.mass)
        else:  # the mass whose BWR pressure at V_g0 and the precharge temperature is p0
            p0, T0 = f(p.gas.precharge_pressure), f(p.gas.precharge_temperature)
            nu = brentq(lambda n: bwr_pressure(T0, n) - p0, 0.2 * R * T0 / p0, 5 * R * T0 / p0)
            self.m = self.V0 / nu
        self.p_ref = f(p.gas.precharge_pressure) if not cfg.model.mass_given else None
        x0 = f(p.initial.position) if cfg.model.position_given else 0.0
        T0 = f(p.initial.gas_temperature) if cfg.model.gas_temperature_given else self.Tamb
        self.w_p = self.mp * G * math.sin(self.theta) / self.A
        p_h0 = bwr_pressure(T0, (self.V0 - self.A * x0) / self.m) + self.w_p
        self.y0 = np.array([x0, 0.0, 0.0, T0, p_h0])
        p_ref = self.p_ref or bwr_pressure(self.Tamb, self.V0 / self.m)
        self.scales = np.array([self.L, self.vS, self.FS / self.s0, self.Tamb, p_ref])

    def rhs(self, t, y):
        """dy/dt of the 5 physical states (docs/model.md), on floats."""
        return np.array(self.field(t, *y.tolist()))

    def field(self, t, x, v, z, T, ph, ops=MATH):
        """The 5 rates `(dx, dv, dz, dT, dp_hyd)` of docs/model.md as a tuple, written once for
        any number type: `ops` supplies exp, sin, fabs and fmax (`MATH` for floats;
        `casadi_baseline.py` passes CasADi's, so its symbolic model is this very code)."""
        A, m = self.A, self.m
        nu = (self.V0 - A * x) / m
        g = _GAM / nu**2
        E = ops.exp(-g)
        nu2, nu3 = nu * nu, nu * nu * nu
        p_gas = (
            R * T / nu
            + (_B0 * R * T - _A0 - _C0 / T**2) / nu2
            + (_b * R * T - _a) / nu3
            + _a * _ALPHA / nu3**2
            + _c * (1.0 + g) * E / (nu3 * T * T)
        )
        dpdT = (
            R / nu
            + (_B0 * R + 2.0 * _C0 / T**3) / nu2
            + _b * R / nu3
            - 2.0 * _c * (1.0 + g) * E / (nu3 * T**3)
        )
        dT = (self.Tamb - T) / self.tau + T / cv0(T, ops.exp) * dpdT * A * v / m
        av = ops.fabs(v)
        gv = (self.FC + (self.FS - self.FC) * ops.exp(-((v / self.vS) ** 2))) / self.s0
        dz = v - av * z / gv
        F = self.s0 * z + self.s1 * ops.exp(-((v / self.vd) ** 2)) * dz + self.Fv * v
        lo, hi = ops.fmax(-x, 0.0), ops.fmax(x - self.L, 0.0)
        f_stop = ops.fmax(self.ks * lo * (1.0 - self.beta * v), 0.0) - ops.fmax(
            self.ks * hi * (1.0 + self.beta * v), 0.0
        )
        dv = ((ph - p_gas) * A - F + f_stop) / self.mp - G * math.sin(self.theta)
        q = self.q0 + self.qa * ops.sin(self.qw * t)
        dp = self.B / (self.Vf0 + A * x) * (q - A * v)
        return v, dv, dz, dT, dp

    def jac(self, t, y):
        """Analytic Jacobian d rhs / d y (checked against finite differences in `main`)."""
        x, v, z, T, ph = y.tolist()
        A, m = self.A, self.m
        nu = (self.V0 - A * x) / m
        dnu_dx = -A / m
        g = _GAM / nu**2
        E = math.exp(-g)
        nu2, nu3, nu4 = nu * nu, nu**3, nu**4
        T2, T3, T4 = T * T, T**3, T**4
        dp_dnu = (
            -R * T / nu2
            - 2.0 * (_B0 * R * T - _A0 - _C0 / T2) / nu3
            - 3.0 * (_b * R * T - _a) / nu4
            - 6.0 * _a * _ALPHA / nu**7
            + _c / T2 * E * (2.0 * g * g - 3.0 - 3.0 * g) / nu4
        )
        dpdT = (
            R / nu
            + (_B0 * R + 2.0 * _C0 / T3) / nu2
            + _b * R / nu3
            - 2.0 * _c * (1.0 + g) * E / (nu3 * T3)
        )
        dPT_dT = -6.0 * _C0 / (T4 * nu2) + 6.0 * _c * (1.0 + g) * E / (nu3 * T4)
        dPT_dnu = (
            -R / nu2
            - 2.0 * (_B0 * R + 2.0 * _C0 / T3) / nu3
            - 3.0 * _b * R / nu4
            - 2.0 * _c / T3 * E * (2.0 * g * g - 3.0 - 3.0 * g) / nu4
        )
        cv = cv0(T)
        H = T * dpdT / cv
        dH_dT = dpdT / cv + T * dPT_dT / cv - T * dpdT * dcv0_dT(T) / cv**2
        dH_dnu = T * dPT_dnu / cv
        k = A * v / m
        # friction
        av, sv = abs(v), math.copysign(1.0, v) if v != 0.0 else 0.0
        es = math.exp(-((v / self.vS) ** 2))
        gv = (self.FC + (self.FS - self.FC) * es) / self.s0
        dgv = (self.FS - self.FC) / self.s0 * es * (-2.0 * v / self.vS**2)
        dz = v - av * z / gv
        dz_dz = -av / gv
        dz_dv = 1.0 - sv * z / gv + av * z * dgv / gv**2
        s1e = self.s1 * math.exp(-((v / self.vd) ** 2))
        ds1e = s1e * (-2.0 * v / self.vd**2)
        dF_dz = self.s0 + s1e * dz_dz
        dF_dv = ds1e * dz + s1e * dz_dv + self.Fv
        # stops
        dfs_dx = dfs_dv = 0.0
        lo, hi = -x, x - self.L
        if lo > 0.0 and 1.0 - self.beta * v > 0.0:
            dfs_dx += -self.ks * (1.0 - self.beta * v)
            dfs_dv += -self.ks * lo * self.beta
        if hi > 0.0 and 1.0 + self.beta * v > 0.0:
            dfs_dx -= self.ks * (1.0 + self.beta * v)
            dfs_dv -= self.ks * hi * self.beta
        Vh = self.Vf0 + A * x
        q = self.q0 + self.qa * math.sin(self.qw * t)
        mp = self.mp
        return np.array(
            [
                [0.0, 1.0, 0.0, 0.0, 0.0],
                [
                    (-dp_dnu * dnu_dx * A + dfs_dx) / mp,
                    (-dF_dv + dfs_dv) / mp,
                    -dF_dz / mp,
                    -dpdT * A / mp,
                    A / mp,
                ],
                [0.0, dz_dv, dz_dz, 0.0, 0.0],
                [dH_dnu * dnu_dx * k, H * A / m, 0.0, -1.0 / self.tau + dH_dT * k, 0.0],
                [-self.B * A / Vh**2 * (q - A * v), -self.B * A / Vh, 0.0, 0.0, 0.0],
            ]
        )


def settings_of(cfg, rate):
    """Save times of the case: `k / rate` for k = 0 .. round(duration * rate)."""
    n = int(round(cfg.settings.duration * rate)) + 1
    return np.arange(n) / rate


def solve_scipy(model, ts, method, rtol, atol, jac=True):
    """One `solve_ivp` run; `(states [n_t, 5], info)` with wall time, steps, nfev, njev."""
    t = time.perf_counter()
    sol = solve_ivp(
        model.rhs,
        (ts[0], ts[-1]),
        model.y0,
        method=method,
        t_eval=ts,
        rtol=rtol,
        atol=atol * model.scales,
        jac=model.jac if jac else None,
    )
    wall = time.perf_counter() - t
    if sol.status != 0:
        raise RuntimeError(f"{method} failed: {sol.message}")
    return sol.y.T, dict(wall=wall, nfev=sol.nfev, njev=sol.njev, steps=None)


def cvode_available():
    try:
        import sksundae  # noqa: F401
    except ImportError:
        return False
    return True


def solve_cvode(model, ts, rtol, atol, max_order=5):
    """SUNDIALS CVODE (BDF, dense LU, analytic Jacobian) through scikit-sundae.

    BDF above order 2 is not A-stable: the lightly damped ~2 kHz piston-on-oil mode then keeps
    the steps tiny (measured: 377 000 RHS evaluations at rtol 1e-6, order <= 5). A careful user
    caps the order at 2 (`max_order=2`, "CVODE2"): 6 000 evaluations."""
    from sksundae.cvode import CVODE

    def rhsfn(t, y, yp):
        yp[:] = model.rhs(t, y)

    def jacfn(t, y, yp, JJ):
        JJ[:, :] = model.jac(t, y)

    solver = CVODE(
        rhsfn,
        method="BDF",
        rtol=rtol,
        atol=atol * model.scales,
        jacfn=jacfn,
        max_num_steps=1_000_000,
        max_order=max_order,
    )
    t = time.perf_counter()
    sol = solver.solve(ts, model.y0)
    wall = time.perf_counter() - t
    if not sol.success:
        raise RuntimeError(f"CVODE failed: {sol.message}")
    return np.asarray(sol.y), dict(wall=wall, nfev=sol.nfev, njev=sol.njev, steps=None)


SOLVERS = ("Radau", "BDF", "LSODA", "CVODE", "CVODE2")


def run(model, ts, name, rtol, atol):
    if name.startswith("CVODE"):
        return solve_cvode(model, ts, rtol, atol, max_order=2 if name == "CVODE2" else 5)
    return solve_scipy(model, ts, name, rtol, atol)


def sample_errors(ys, ref):
    """Max errors of the saved samples against `ref` (both `[n_t, 5]` physical, or dicts):
    p_hyd relative to its max, x relative to its range, T_gas relative to its range; and the
    largest of the three (`err`)."""
    get = lambda a, n: a[n] if isinstance(a, dict) else a[:, STATES.index(n)]  # noqa: E731
    out = {}
    for n, norm in (("p_hyd", "max"), ("x", "range"), ("T_gas", "range")):
        r, y = np.asarray(get(ref, n)), np.asarray(get(ys, n))
        scale = np.max(np.abs(r)) if norm == "max" else np.ptp(r)
        out[n] = float(np.max(np.abs(y - r)) / scale)
    out["err"] = max(out.values())
    return out


def jaxacc_reference(cfg, rate, rtol=1e-10):
    """jaxacc's own tight solve of the same case (states dict, physical)."""
    import jaxacc

    s = cfg.settings
    tight = jaxacc.Settings(
        duration=s.duration,
        sample_rate=rate,
        solver="Kvaerno5",
        rtol=rtol,
        atol=rtol * 1e-3,
        max_steps=1_000_000,
    )
    sol = jaxacc.simulate(cfg.model, cfg.params, tight)
    return {n: np.asarray(sol.states[n]) for n in STATES}


def check_jacobian(model):
    """Largest relative difference of the analytic Jacobian from central differences, at a few
    states along a short solve (sliding, sticking, compressing)."""
    ts = np.linspace(0.0, 20.0, 9)
    ys, _ = solve_scipy(model, ts, "Radau", 1e-8, 1e-10)
    worst = 0.0
    for t, y in zip(ts[1:], ys[1:], strict=True):
        J = model.jac(t, y)
        h = 1e-6 * model.scales
        fd = np.stack(
            [
                (model.rhs(t, y + h[k] * e) - model.rhs(t, y - h[k] * e)) / (2 * h[k])
                for k, e in enumerate(np.eye(5))
            ],
            axis=1,
        )
        col = np.abs(fd) * model.scales  # compare on the scaled states
        scale = np.max(col, axis=1, keepdims=True) + 1e-300
        worst = max(worst, float(np.max(np.abs(J - fd) * model.scales / scale)))
    return worst


def main():
    import jaxacc

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG))
    ap.add_argument("--rate", type=float, default=50.0, help="saved samples per second")
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--atol", type=float, default=1e-9, help="on jaxacc's scaled states")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument(
        "--solvers",
        nargs="+",
        default=["Radau", "CVODE2"],
        choices=SOLVERS,
        help="BDF, LSODA and CVODE (order <= 5) take minutes at rtol 1e-6 (see solve_cvode)",
    )
    args = ap.parse_args()
    cfg = jaxacc.load_config(args.config)
    model = Model(cfg)
    ts = settings_of(cfg, args.rate)
    print(f"case: {args.config}, {ts[-1]} s, {len(ts)} samples; gas mass {model.m:.6f} kg")
    print(f"analytic Jacobian vs central differences: max rel diff {check_jacobian(model):.1e}")
    t = time.perf_counter()
    ref, _ = solve_scipy(model, ts, "Radau", 1e-10, 1e-13)
    print(f"reference: Radau rtol 1e-10, atol 1e-13 ({time.perf_counter() - t:.1f} s)")
    jref = jaxacc_reference(cfg, args.rate)
    e = sample_errors(jref, ref)
    print(
        "jaxacc Kvaerno5 rtol 1e-10 vs this reference: "
        + ", ".join(f"{k} {v:.1e}" for k, v in e.items())
    )
    names = [n for n in args.solvers if not n.startswith("CVODE") or cvode_available()]
    if len(names) < len(args.solvers):
        print("CVODE: scikit-sundae is not installed; skipped")
    for name in names:
        walls = []
        for _ in range(args.reps):
            ys, info = run(model, ts, name, args.rtol, args.atol)
            walls.append(info["wall"])
        e1, e2 = sample_errors(ys, ref), sample_errors(ys, jref)
        print(
            f"{name:6s} rtol {args.rtol:g}: min {min(walls) * 1e3:.1f} ms, median "
            f"{np.median(walls) * 1e3:.1f} ms ({args.reps} runs), nfev {info['nfev']}, njev "
            f"{info['njev']}; error vs own ref: p_hyd {e1['p_hyd']:.1e} (of max), x "
            f"{e1['x']:.1e} (of range), T {e1['T_gas']:.1e} (of range); vs jaxacc ref: "
            f"{e2['err']:.1e}"
        )


if __name__ == "__main__":
    main()
