"""Nitrogen: equations of state, heat capacity and the thermal balance of the gas.

Paper eqs. (1)-(3), corrected as in docs/model.md. An equation of state is a field-less
`eqx.Module` (its constants are module-level, so they never become leaves of the parameter
pytree); `(dp/dT)_nu` always comes from `jax.grad` of `pressure`, one source of truth.

Units: T [K], nu specific volume [m^3/kg], p [Pa], c_v [J/(kg K)].
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

# --- Benedict-Webb-Rubin constants (Cooper & Goldfrank 1967, Cengel & Boles Table 3-4) -----
# Molar table in kPa, m^3/kmol, K; converted below to the per-kilogram SI form.
_RU = 8.31447e3  # universal gas constant [J/(kmol K)]
_M = 28.013  # molar mass of N2 [kg/kmol]
_BWR_MOLAR = dict(
    a=2.54, A0=106.73, b=0.002328, B0=0.04074, c=7.379e4, C0=8.164e5, alpha=1.272e-4, gamma=0.0053
)
R = _RU / _M  # specific gas constant [J/(kg K)]
BWR_SI = dict(
    B0=_BWR_MOLAR["B0"] / _M,
    A0=_BWR_MOLAR["A0"] * 1e3 / _M**2,
    C0=_BWR_MOLAR["C0"] * 1e3 / _M**2,
    b=_BWR_MOLAR["b"] / _M**2,
    gamma=_BWR_MOLAR["gamma"] / _M**2,
    a=_BWR_MOLAR["a"] * 1e3 / _M**3,
    c=_BWR_MOLAR["c"] * 1e3 / _M**3,
    alpha=_BWR_MOLAR["alpha"] / _M**3,
)

# --- Ideal-gas heat capacity, Younglove (1982) c_p/R fit, paper eq. (3) --------------------
N_COEFFS = (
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


def cv_ideal(T):
    """Ideal-gas c_v0 of eq. (3), corrected: constant term N4 - 1, Planck-Einstein last term."""
    n1, n2, n3, n4, n5, n6, n7, n8, n9 = N_COEFFS
    u = n9 / T
    eu = jnp.exp(u)
    poly = n1 / T**3 + n2 / T**2 + n3 / T + (n4 - 1.0) + n5 * T + n6 * T**2 + n7 * T**3
    return R * (poly + n8 * u**2 * eu / (eu - 1.0) ** 2)


class AbstractEquationOfState(eqx.Module):
    """p(T, nu) and c_v(T, nu) of the gas. Subclasses are field-less and final."""

    @abc.abstractmethod
    def pressure(self, T, nu) -> jax.Array:
        """Pressure [Pa] at temperature T [K] and specific volume nu [m^3/kg]."""

    @abc.abstractmethod
    def cv(self, T, nu) -> jax.Array:
        """Isochoric specific heat capacity [J/(kg K)]."""

    def dp_dT(self, T, nu) -> jax.Array:
        """(dp/dT)_nu by automatic differentiation of `pressure`."""
        return jax.grad(self.pressure, argnums=0)(T, nu)


class IdealGas(AbstractEquationOfState):
    """p = R T / nu with c_v0 of eq. (3) (`gas.model = "ideal"`)."""

    def pressure(self, T, nu):
        return R * T / nu

    def cv(self, T, nu):
        return cv_ideal(T)


def bwr_pressure(T, nu):
    """Benedict-Webb-Rubin pressure, eq. (2) with the corrected C0/T^2 term."""
    k = BWR_SI
    g = k["gamma"] / nu**2
    return (
        R * T / nu
        + (k["B0"] * R * T - k["A0"] - k["C0"] / T**2) / nu**2
        + (k["b"] * R * T - k["a"]) / nu**3
        + k["a"] * k["alpha"] / nu**6
        + k["c"] * (1.0 + g) * jnp.exp(-g) / (nu**3 * T**2)
    )


def bwr_residual_helmholtz(T, nu):
    """Residual specific Helmholtz energy a_res = int_nu^inf (p - R T/nu') dnu' [J/kg] of eq. (2).

    Integrated in closed form; its derivatives give the BWR pressure (p = R T/nu - da/dnu) and the
    real-gas c_v departure (-T d^2a/dT^2), so both come from one function.
    """
    k = BWR_SI
    g = k["gamma"] / nu**2
    return (
        (k["B0"] * R * T - k["A0"] - k["C0"] / T**2) / nu
        + (k["b"] * R * T - k["a"]) / (2.0 * nu**2)
        + k["a"] * k["alpha"] / (5.0 * nu**5)
        + k["c"] / (2.0 * k["gamma"] * T**2) * (2.0 - (2.0 + g) * jnp.exp(-g))
    )


def bwr_cv_departure(T, nu):
    """c_v - c_v0 = -T d^2 a_res / dT^2, by autodiff of the residual Helmholtz energy."""
    d2a = jax.grad(jax.grad(bwr_residual_helmholtz, argnums=0), argnums=0)(T, nu)
    return -T * d2a


class BWR(AbstractEquationOfState):
    """Benedict-Webb-Rubin nitrogen, eq. (2).

    `real_cv=False` is the paper's choice (c_v0 alone, `cv_model = "ideal"`); `real_cv=True` adds
    the departure that the EOS implies (`cv_model = "real"`).
    """

    real_cv: bool = eqx.field(static=True, default=False)

    def pressure(self, T, nu):
        return bwr_pressure(T, nu)

    def cv(self, T, nu):
        cv0 = cv_ideal(T)
        return cv0 + bwr_cv_departure(T, nu) if self.real_cv else cv0


def specific_volume(eos: AbstractEquationOfState, T, p):
    """The specific volume nu [m^3/kg] at which `eos.pressure(T, nu) = p`.

    Newton on log(nu) from the ideal-gas guess; differentiable through the implicit function
    theorem (optimistix), so a fit of the precharge pressure gets exact gradients.
    """
    T = jnp.asarray(T, float)
    p = jnp.asarray(p, float)

    def residual(log_nu, _):
        return jnp.log(eos.pressure(T, jnp.exp(log_nu))) - jnp.log(p)

    solver = optx.Newton(rtol=1e-13, atol=1e-13)
    sol = optx.root_find(residual, solver, jnp.log(R * T / p), max_steps=64, throw=False)
    # A failed solve gives NaN, never a wrong finite volume: the run is then reported as
    # non-finite instead of silently using it.
    return jnp.where(sol.result == optx.RESULTS.successful, jnp.exp(sol.value), jnp.nan)


def specific_volume_rate(V_gas, dV_dt, m, dm_dt):
    """dnu/dt [m^3/(kg s)] of nu = V_gas / m as the volume and the mass change."""
    return dV_dt / m - V_gas * dm_dt / m**2


def heat_to_wall(eos, m, T, nu, T_wall, tau):
    """Heat flow from the gas to the wall [W], the thermal time constant's Newton law of eq. (1):
    m c_v (T - T_wall) / tau."""
    return m * eos.cv(T, nu) * (T - T_wall) / tau


def internal_energy_rate(eos, m, T, nu, p, dT_dt, dnu_dt):
    """m du/dt [W] of the gas of mass m at pressure p = `eos.pressure(T, nu)`: du = c_v dT +
    (T (dp/dT)_nu - p) dnu, the caloric equation of state of eqs. (1)-(2) (its integral is the
    internal-energy change when no gas leaks; the energy bookkeeping's `U_gas`)."""
    return m * (eos.cv(T, nu) * dT_dt + (T * eos.dp_dT(T, nu) - p) * dnu_dt)


def temperature_rate(eos, T, nu, dnu_dt, T_wall, tau):
    """Gas energy equation, eq. (1) in its consistent form [K/s].

    dT/dt = (T_wall - T)/tau - (T / c_v) (dp/dT)_nu dnu/dt
    """
    return (T_wall - T) / tau - T / eos.cv(T, nu) * eos.dp_dT(T, nu) * dnu_dt


class Gas(eqx.Module):
    """`[gas]` parameters. Either `mass` or the two precharge values is given, the other is
    None (`Accumulator.mass_given` follows from that); the precharge defines the gas mass."""

    precharge_pressure: jax.Array | None
    precharge_temperature: jax.Array | None
    thermal_time_constant: jax.Array
    mass: jax.Array | None


def gas_mass(eos: AbstractEquationOfState, gas: Gas, gas_volume, mass_given: bool):
    """Gas mass [kg]: `gas.mass` if given, else the mass whose EOS pressure at V_g0 and the
    precharge temperature equals the precharge pressure (docs/model.md)."""
    if mass_given:
        assert gas.mass is not None, "mass_given without gas.mass"  # Accumulator._check
        return gas.mass
    return gas_volume / specific_volume(eos, gas.precharge_temperature, gas.precharge_pressure)
