"""Measured errors of the property functions against their references, for `docs/validation.md`.

The tests assert bounds; this prints the measured maxima for the comparisons whose tests do not
print them (the others: `python -m pytest -s tests/test_gas.py tests/test_solve.py ...`). Same
grids and references as the tests:

- BWR and Span et al. (2000) pressure, c_v and (dp/dT)_rho against CoolProp (`tests/test_gas.py`,
  `tests/test_span2000.py` grids);
- T (dp/dT)_nu by autodiff and the real-gas c_v departure against the closed forms of docs/model.md;
- the orifice branches at Delta p_tr (value and autodiff slope, the shipped `[orifice]`);
- the LuGre steady state (`stribeck_force`) against the closed-form Stribeck curve.

No ODE solve; a few seconds plus CoolProp's look-ups.  `python experiments/validation_errors.py`
Results: experiments/results/validation_errors.json.
"""

from common import begin, write_results

MACHINE = begin()

import CoolProp.CoolProp as CP  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxacc.io.config import load  # noqa: E402
from jaxacc.physics import gas  # noqa: E402
from jaxacc.physics.span2000 import Span2000  # noqa: E402

BWR_GRID = (
    np.array([250.0, 275.0, 300.0, 325.0, 350.0, 375.0, 400.0]),
    np.array([1.0, 2.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0]) * 1e6,
)
SPAN_GRID = (
    np.array([200.0, 225.0, 250.0, 275.0, 300.0, 350.0, 400.0, 450.0, 500.0]),
    np.array([1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]) * 1e6,
)


def coolprop_grid(temperatures, pressures):
    T, p = (a.ravel() for a in np.meshgrid(temperatures, pressures, indexing="ij"))
    rho = np.array([CP.PropsSI("D", "T", t, "P", q, "Nitrogen") for t, q in zip(T, p, strict=True)])
    at = list(zip(T, rho, strict=True))
    cv = np.array([CP.PropsSI("CVMASS", "T", t, "D", d, "Nitrogen") for t, d in at])
    dpdT = np.array([CP.PropsSI("d(P)/d(T)|Dmass", "T", t, "D", d, "Nitrogen") for t, d in at])
    return dict(T=T, p=p, nu=1.0 / rho, cv=cv, dpdT=dpdT)


def rel(a, b):
    return np.abs(np.asarray(a) / np.asarray(b) - 1.0)


def worst(err, g):
    """The largest error of a grid and where it is."""
    i = int(np.argmax(err))
    return dict(max=float(err[i]), T=float(g["T"][i]), p_mpa=float(g["p"][i]) / 1e6)


def where_max(err, g):
    w = worst(err, g)
    return f"{w['max']:.3e} at {w['T']:g} K / {w['p_mpa']:g} MPa"


def main():
    coolprop = CP.get_global_param_string("version")
    print(f"CoolProp {coolprop}")
    out = dict(coolprop=coolprop)
    props = jax.jit(
        jax.vmap(
            lambda eos, T, nu: (eos.pressure(T, nu), eos.cv(T, nu), eos.dp_dT(T, nu)),
            in_axes=(None, 0, 0),
        )
    )

    g = coolprop_grid(*BWR_GRID)
    T, nu = jnp.asarray(g["T"]), jnp.asarray(g["nu"])
    p, cv_real, dpdT = (np.asarray(a) for a in props(gas.BWR(real_cv=True), T, nu))
    e = rel(p, g["p"])
    out["bwr_pressure_rel"] = dict(
        worst(e, g), le_10mpa=e[g["p"] <= 10e6].max(), le_20mpa=e[g["p"] <= 20e6].max()
    )
    print("BWR (250-400 K, 1-40 MPa) vs CoolProp:")
    print(
        f"  pressure max rel {where_max(e, g)}; <= 10 MPa {e[g['p'] <= 10e6].max():.3e}, "
        f"<= 20 MPa {e[g['p'] <= 20e6].max():.3e}"
    )
    e = rel(cv_real, g["cv"])
    out["bwr_cv_rel"] = dict(worst(e, g), le_20mpa=e[g["p"] <= 20e6].max())
    print(f"  real c_v max rel {where_max(e, g)}; <= 20 MPa {e[g['p'] <= 20e6].max():.3e}")
    e = rel(np.asarray(gas.cv_ideal(T)), g["cv"])
    out["cv0_vs_real_cv_rel"] = worst(e, g)
    print(f"  c_v0 alone (paper) vs real-gas c_v: max rel {where_max(e, g)}")

    # closed forms of docs/model.md
    k, R = gas.BWR_SI, gas.R
    Tn, nun = g["T"], g["nu"]
    x = k["gamma"] / nun**2
    t_dpdt = (
        R * Tn / nun
        + (k["B0"] * R * Tn + 2 * k["C0"] / Tn**2) / nun**2
        + k["b"] * R * Tn / nun**3
        - 2 * k["c"] * (1 + x) * np.exp(-x) / (nun**3 * Tn**2)
    )
    out["t_dpdt_closed_form_rel"] = rel(Tn * dpdT, t_dpdt).max()
    print(f"  T (dp/dT)_nu autodiff vs closed form: max rel {out['t_dpdt_closed_form_rel']:.2e}")
    dep = 6 * k["C0"] / (Tn**3 * nun) - 3 * k["c"] / (k["gamma"] * Tn**3) * (
        2 - (2 + x) * np.exp(-x)
    )
    ours = cv_real - np.asarray(gas.cv_ideal(T))
    out["cv_departure_closed_form_abs"] = np.abs(ours - dep).max()
    out["cv_departure_max"] = np.abs(dep).max()
    print(
        f"  c_v departure autodiff vs closed form: max abs {np.abs(ours - dep).max():.2e} "
        f"J/(kg K) (departure up to {np.abs(dep).max():.1f})"
    )

    g = coolprop_grid(*SPAN_GRID)
    p, cv, dpdT = (
        np.asarray(a) for a in props(Span2000(), jnp.asarray(g["T"]), jnp.asarray(g["nu"]))
    )
    out["span2000_rel"] = dict(
        pressure=worst(rel(p, g["p"]), g),
        cv=worst(rel(cv, g["cv"]), g),
        dp_dT=worst(rel(dpdT, g["dpdT"]), g),
    )
    print("Span et al. (2000) (200-500 K, 1-60 MPa) vs CoolProp:")
    print(f"  pressure max rel {where_max(rel(p, g['p']), g)}")
    print(f"  c_v max rel {where_max(rel(cv, g['cv']), g)}")
    print(f"  (dp/dT)_rho max rel {where_max(rel(dpdT, g['dpdT']), g)}")

    cfg = load("configs/piston_100mm.toml")
    o, f = cfg.params.orifice, cfg.params.fluid
    dp_tr = float(o.transition_pressure(f))
    K = float(o.flow_coefficient(f))
    flow = jax.jit(jax.vmap(jax.value_and_grad(lambda d: o.flow(d, f))))
    # the implementation just inside the laminar branch against the turbulent law's value and
    # slope continued to the same point: equal value and slope at dp_tr leave O(eps^2), O(eps)
    dp = jnp.array([dp_tr * (1 - 1e-8), -dp_tr * (1 - 1e-8)])
    q, s = (np.asarray(a) for a in flow(dp))
    q_t = K * np.sqrt(np.abs(np.asarray(dp))) * np.sign(np.asarray(dp))
    s_t = K / (2 * np.sqrt(np.abs(np.asarray(dp))))
    out["orifice_transition_rel"] = dict(value=rel(q, q_t).max(), slope=rel(s, s_t).max())
    print(f"Orifice (shipped [orifice], K {K:.4e}, dp_tr {dp_tr:.1f} Pa), laminar branch at")
    print(
        f"  |dp| = dp_tr (1 - 1e-8) vs the turbulent law there: value rel {rel(q, q_t).max():.1e}, "
        f"slope rel {rel(s, s_t).max():.1e}"
    )

    fr = cfg.params.friction
    v = np.concatenate([-np.logspace(-5, 0, 200), np.logspace(-5, 0, 200)])
    FC, FS, FV, VS = (float(a) for a in (fr.coulomb, fr.static, fr.viscous, fr.stribeck_velocity))
    ref = np.sign(v) * (FC + (FS - FC) * np.exp(-((v / VS) ** 2))) + FV * v
    ss = np.asarray(jax.jit(lambda v: fr.stribeck_force(v))(jnp.asarray(v)))
    # and the bristle rate vanishes there: the steady state of eq. (9) is the Stribeck curve
    z_ss = np.sign(v) * np.asarray(fr.g(jnp.asarray(v)))
    dz = np.asarray(fr.bristle_rate(jnp.asarray(v), jnp.asarray(z_ss)))
    F = np.asarray(fr.force(jnp.asarray(v), jnp.asarray(z_ss)))
    out["lugre_steady_state"] = dict(
        stribeck_force_rel=rel(ss, ref).max(),
        force_at_z_ss_rel=rel(F, ref).max(),
        max_bristle_rate=np.abs(dz).max(),
    )
    print("LuGre steady state (shipped [friction], |v| 1e-5..1 m/s):")
    print(
        f"  stribeck_force vs closed form max rel {rel(ss, ref).max():.2e}; "
        f"force(v, z_ss) vs closed form {rel(F, ref).max():.2e}; "
        f"max |dz/dt| at z_ss {np.abs(dz).max():.1e} m/s"
    )
    write_results("validation_errors", {}, MACHINE, out)


if __name__ == "__main__":
    main()
