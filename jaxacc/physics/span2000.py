"""Span et al. (2000) reference equation of state for nitrogen (`gas.model = "span2000"`).

R. Span, E. W. Lemmon, R. T. Jacobsen, W. Wagner, A. Yokozeki, "A Reference Equation of State for
the Thermodynamic Properties of Nitrogen for Temperatures from 63.151 to 1000 K and Pressures to
2200 MPa", J. Phys. Chem. Ref. Data 29, 1361 (2000).

The equation is a reduced Helmholtz energy a(T, rho) / (R T) = alpha(delta, tau) = alpha0 + alphar,
with delta = rho / rho_c and tau = T_c / T. Every property used here is a derivative of that one
function, taken by JAX autodiff (no hand-written derivatives):

    p   = rho R T delta (d alpha / d delta)          [= rho R T (1 + delta d alphar / d delta)]
    c_v = -R tau^2 (d^2 alpha / d tau^2)             [ideal-gas and residual parts together]

and `(dp/dT)_nu` is `jax.grad` of `pressure` (base class). The coefficients of alpha0 and alphar
are read from `jaxacc/data/nitrogen_span2000.json`, extracted from CoolProp 8.0's fluid file by
`experiments/extract_span2000.py` (they are the paper's Tables 12 and 17). The reducing state,
the molar mass and the molar gas constant are the paper's own numbers (its section 2), written
here, not taken from whichever CoolProp made the file: CoolProp 8.0 stored rho_c = 11.183901
mol/dm^3 where the paper gives 11.1839 (CoolProp 8.1 went back to the paper), 1.3e-7 apart.
CoolProp itself is never imported here.

Units: T [K], nu specific volume [m^3/kg], p [Pa], c_v [J/(kg K)].
"""

import importlib.resources
import json

import jax
import jax.numpy as jnp
import numpy as np

from .gas import AbstractEquationOfState


def _load():
    text = (importlib.resources.files("jaxacc") / "data" / "nitrogen_span2000.json").read_text()
    return json.loads(text)


_DATA = _load()

SOURCE = _DATA["source"]
# The paper's constants (Span et al. 2000, section 2): critical temperature, density and pressure,
# molar mass and the molar gas constant used in the fit of the equation.
T_C = 126.192  # reducing (critical) temperature [K]
RHOMOLAR_C = 11.1839e3  # reducing (critical) density [mol/m^3] (11.1839 mol/dm^3)
P_C = 3.3958e6  # critical pressure [Pa]: not a parameter of the equation, a check of it
M = 28.01348e-3  # molar mass [kg/mol]
R_MOLAR = 8.31451  # molar gas constant of the EOS [J/(mol K)]
RHO_C = RHOMOLAR_C * M  # reducing (critical) density [kg/m^3]
R = R_MOLAR / M  # specific gas constant of the EOS [J/(kg K)]


def _collect(records, kind, keys):
    """Concatenate the coefficient lists `keys` of all records of type `kind` (float64 arrays)."""
    cols = {k: [] for k in keys}
    for rec in records:
        if rec["type"] == kind:
            for k in keys:
                cols[k].extend(np.atleast_1d(np.asarray(rec[k], dtype=np.float64)).tolist())
    return tuple(np.asarray(cols[k], dtype=np.float64) for k in keys)


def _check_types(records, known):
    unknown = {rec["type"] for rec in records} - set(known)
    if unknown:
        raise ValueError(f"unsupported Helmholtz term types in nitrogen_span2000.json: {unknown}")


# --- Ideal-gas part alpha0 (CoolProp term conventions) --------------------------------------
#   IdealGasHelmholtzLead:                    ln(delta) + a1 + a2 tau
#   IdealGasHelmholtzLogTau:                  a ln(tau)
#   IdealGasHelmholtzPower:                   sum n tau^t
#   IdealGasHelmholtzPlanckEinsteinFunctionT: sum n ln(1 - exp(-(v / Tcrit) tau))
_A0 = _DATA["alpha0"]
_check_types(
    _A0,
    (
        "IdealGasHelmholtzLead",
        "IdealGasHelmholtzLogTau",
        "IdealGasHelmholtzPower",
        "IdealGasHelmholtzPlanckEinsteinFunctionT",
    ),
)
_LEAD_A1, _LEAD_A2 = (
    float(np.sum(a)) for a in _collect(_A0, "IdealGasHelmholtzLead", ("a1", "a2"))
)
(_LOGTAU_A,) = (float(np.sum(a)) for a in _collect(_A0, "IdealGasHelmholtzLogTau", ("a",)))
_POW0_N, _POW0_T = _collect(_A0, "IdealGasHelmholtzPower", ("n", "t"))
_PE_N, _PE_V, _PE_TCRIT = _collect(
    _A0, "IdealGasHelmholtzPlanckEinsteinFunctionT", ("n", "v", "Tcrit")
)
_PE_THETA = _PE_V / _PE_TCRIT  # exponent per unit tau (v in K, scaled by the term's own Tcrit)
if not any(rec["type"] == "IdealGasHelmholtzLead" for rec in _A0):
    raise ValueError("alpha0 has no IdealGasHelmholtzLead term (the ln(delta) term)")

# --- Residual part alphar --------------------------------------------------------------------
#   ResidualHelmholtzPower:    sum n delta^d tau^t exp(-delta^l)   (no exponential where l = 0)
#   ResidualHelmholtzGaussian: sum n delta^d tau^t exp(-eta (delta - eps)^2 - beta (tau - gamma)^2)
_AR = _DATA["alphar"]
_check_types(_AR, ("ResidualHelmholtzPower", "ResidualHelmholtzGaussian"))
_POW_N, _POW_D, _POW_T, _POW_L = _collect(_AR, "ResidualHelmholtzPower", ("n", "d", "t", "l"))
_POW_C = (_POW_L > 0).astype(np.float64)  # 1 where the term carries exp(-delta^l), else 0
_GAU_N, _GAU_D, _GAU_T, _GAU_ETA, _GAU_EPS, _GAU_BETA, _GAU_GAMMA = _collect(
    _AR, "ResidualHelmholtzGaussian", ("n", "d", "t", "eta", "epsilon", "beta", "gamma")
)


def alpha0(delta, tau):
    """Ideal-gas part of the reduced Helmholtz energy, alpha0(delta, tau) [-].

    Elementwise in broadcastable `delta` = rho/rho_c > 0 and `tau` = T_c/T > 0. The Planck-Einstein
    logarithm is written as log1p(-exp(-x)) so it stays accurate (and smooth) for large x.
    """
    delta = jnp.asarray(delta)
    tau = jnp.asarray(tau)
    lt = jnp.log(tau)[..., None]
    t = tau[..., None]
    return (
        jnp.log(delta)
        + _LEAD_A1
        + _LEAD_A2 * tau
        + _LOGTAU_A * jnp.log(tau)
        + jnp.sum(_POW0_N * jnp.exp(_POW0_T * lt), axis=-1)
        + jnp.sum(_PE_N * jnp.log1p(-jnp.exp(-_PE_THETA * t)), axis=-1)
    )


def alphar(delta, tau):
    """Residual part of the reduced Helmholtz energy, alphar(delta, tau) [-].

    Elementwise in broadcastable `delta` > 0 and `tau` > 0. Powers are evaluated as
    exp(d ln delta + t ln tau), which is smooth to any derivative order for delta, tau > 0.
    """
    delta = jnp.asarray(delta)[..., None]
    tau = jnp.asarray(tau)[..., None]
    ld = jnp.log(delta)
    lt = jnp.log(tau)
    power = _POW_N * jnp.exp(_POW_D * ld + _POW_T * lt - _POW_C * jnp.exp(_POW_L * ld))
    gauss = _GAU_N * jnp.exp(
        _GAU_D * ld
        + _GAU_T * lt
        - _GAU_ETA * (delta - _GAU_EPS) ** 2
        - _GAU_BETA * (tau - _GAU_GAMMA) ** 2
    )
    return jnp.sum(power, axis=-1) + jnp.sum(gauss, axis=-1)


def helmholtz(delta, tau):
    """Reduced Helmholtz energy alpha = a / (R T) = alpha0 + alphar of Span et al. (2000) [-]."""
    return alpha0(delta, tau) + alphar(delta, tau)


def _partial(f, argnum):
    """Partial derivative of an elementwise f(delta, tau) by forward-mode autodiff.

    A JVP with a unit tangent gives the elementwise derivative for scalar and array arguments
    alike, and composes with further jvp/grad/jacfwd (the solver needs third derivatives).
    """

    def df(delta, tau):
        args = [delta, tau]
        x = args[argnum]

        def g(x):
            a = list(args)
            a[argnum] = x
            return f(*a)

        return jax.jvp(g, (x,), (jnp.ones_like(x),))[1]

    return df


_alpha_delta = _partial(helmholtz, 0)
_alpha_tau_tau = _partial(_partial(helmholtz, 1), 1)


def reduced_state(T, nu):
    """(delta, tau) = (1 / (nu rho_c), T_c / T) for T [K] and nu [m^3/kg]."""
    T = jnp.asarray(T, dtype=float)
    nu = jnp.asarray(nu, dtype=float)
    return 1.0 / (nu * RHO_C), T_C / T


class Span2000(AbstractEquationOfState):
    """Span et al. (2000) reference Helmholtz-energy EOS for nitrogen (`gas.model = "span2000"`).

    Field-less: the coefficients are module-level constants (never pytree leaves). `pressure` and
    `cv` both differentiate the one function `helmholtz`; they accept scalars or broadcastable
    arrays and work under jit, vmap and grad, with finite higher derivatives for delta, tau > 0.
    Valid (per the source) for 63.151-1000 K and up to 2200 MPa; over 1-60 MPa, 200-500 K it
    agrees with CoolProp 8.0 (same equation) to ~1e-14 relative in p, c_v and (dp/dT)_nu.
    """

    def pressure(self, T, nu):
        """p = rho R T delta (d alpha / d delta) [Pa], T [K], nu [m^3/kg]."""
        delta, tau = reduced_state(T, nu)
        T = jnp.asarray(T, dtype=float)
        return R * T / jnp.asarray(nu, dtype=float) * delta * _alpha_delta(delta, tau)

    def cv(self, T, nu):
        """c_v = -R tau^2 (d^2 alpha0 / d tau^2 + d^2 alphar / d tau^2) [J/(kg K)], real gas."""
        delta, tau = reduced_state(T, nu)
        return -R * tau**2 * _alpha_tau_tau(delta, tau)
