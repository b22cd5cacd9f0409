"""docs/model.md, extensions in full simulations: span2000, the `[wall]` node and `[leakage]`.

Every test shares one solver set-up (20 s at 20 Hz) and one input shape (a flow step, whose level,
instant and every other number are parameter leaves), so the whole file compiles three models:
span2000, BWR, and BWR with both [wall] and [leakage] (each switched to its neutral value by a
dotted-key set where a test wants the other alone: C_w = 1e15 J/K pins T_wall at ambient,
k = 0 keeps the mass). References are independent: CoolProp's
isentrope, the closed-form solution of the linear two-node heat problem (scipy's expm), scipy's
`solve_ivp` of the leak ODE, trapezoid integrals of the saved samples, single-exponential fits.
"""

import copy
import math
import tomllib

import CoolProp.CoolProp as CP
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize
from helpers import CONFIGS, short

from jaxacc.io import config as C
from jaxacc.io import report
from jaxacc.physics import parameters as P
from jaxacc.physics.gas import bwr_pressure
from jaxacc.solve import energy_balance

RAW = tomllib.loads((CONFIGS / "piston_100mm.toml").read_text())
DURATION, RATE = 20.0, 20.0  # [s], [Hz]: the one solver set-up of this file
T_STOP = 1.0  # [s] end of the fast compression of the step tests
Q_FAST = 5.0e-4  # [m^3/s] flow of that compression (0.5 L in 1 s)
TAU = 2.0  # [s] gas thermal time constant of the step tests
WALL = {"heat_capacity": 170.0, "ambient_conductance": 8.0}  # ~2 m c_v, slow time ~ 30 s
LEAK = {"coefficient": 5.0e-11, "outside_pressure": 101325.0}  # ~4 % of the gas in 20 s
INERT_WALL = {"wall__heat_capacity": 1.0e15}  # T_wall stays at ambient: the base model's gas
NO_LEAK = {"leakage__coefficient": 0.0}


def load(gas_model="bwr", wall=None, leakage=None, q=Q_FAST, t_stop=T_STOP, tau=TAU):
    """The 100 mm config with a flow step `q` until `t_stop` then 0, and extension tables."""
    raw = copy.deepcopy(RAW)
    raw["gas"]["model"] = gas_model
    raw["gas"]["thermal_time_constant"] = tau
    raw["input"] = {"kind": "flow_step", "initial": q, "final": 0.0, "time": t_stop}
    if wall is not None:
        raw["wall"] = wall
    if leakage is not None:
        raw["leakage"] = leakage
    return C.from_dict(raw)


@pytest.fixture(scope="module")
def run(simulate_jit):
    """`run(cfg, **dotted_overrides)` -> (params, Solution) with the shared settings."""

    def go(cfg, **values):
        params = P.set_many(cfg.params, {k.replace("__", "."): v for k, v in values.items()})
        sol = simulate_jit(cfg.model, params, short(cfg, DURATION, RATE))
        assert int(sol.status) == 0
        return params, sol

    return go


@pytest.fixture(scope="module")
def base(run):
    cfg = load()
    return (cfg, *run(cfg))


@pytest.fixture(scope="module")
def extended():
    """BWR with [wall] and [leakage] both on."""
    return load(wall=WALL, leakage=LEAK)


@pytest.fixture(scope="module")
def walled(run, extended):
    """The wall alone (no leak)."""
    return (extended, *run(extended, **NO_LEAK))


# --- gas.model = "span2000" -------------------------------------------------------------------
def test_span2000_adiabatic_compression_follows_coolprop_isentrope(run):
    """tau = 1e9 s: the gas path is reversible and adiabatic (friction heat leaves through the
    seal, it never enters the gas in this model), so T and p must follow CoolProp's isentrope
    through the initial state. The run reaches 31 MPa and 483 K; measured agreement 1.5e-7 in T
    and 1.7e-7 in p over the whole compression; asserted 1e-5 (the solver's rtol is 1e-6)."""
    cfg = load("span2000", q=1.0e-4, t_stop=12.0, tau=1.0e9)  # 1.2 L squeezed out of 1.8 L
    params, sol = run(cfg)
    mass = float(cfg.model.derived(params).gas_mass)
    rho = mass / np.asarray(sol.outputs["V_gas"])[::10]
    T = np.asarray(sol.states["T_gas"])[::10]
    p = np.asarray(sol.outputs["p_gas"])[::10]
    s0 = CP.PropsSI("Smass", "T", T[0], "Dmass", rho[0], "Nitrogen")
    T_ref = np.array([CP.PropsSI("T", "Dmass", r, "Smass", s0, "Nitrogen") for r in rho])
    p_ref = np.array([CP.PropsSI("P", "Dmass", r, "Smass", s0, "Nitrogen") for r in rho])
    assert p.max() > 1.5e7 and T.max() > 380.0  # a real compression, far into the real-gas range
    np.testing.assert_allclose(T, T_ref, rtol=1e-5)
    np.testing.assert_allclose(p, p_ref, rtol=1e-5)


# --- [wall] -----------------------------------------------------------------------------------
def test_inert_wall_and_no_leak_is_the_base_model(run, base, extended):
    """C_w -> infinity pins T_wall at ambient and k = 0 keeps the gas mass: the trajectory is the
    base model's (to the solver's tolerance: the two solves take different steps; measured ~2e-5
    in p_hyd, which rings with the piston-on-oil mode at the step, ~1e-7 in x and T)."""
    _, _, sol0 = base
    _, sol = run(extended, **INERT_WALL, **NO_LEAK)
    assert float(np.ptp(sol.states["T_wall"])) < 1e-9
    np.testing.assert_array_equal(sol.states["gas_mass"], sol.states["gas_mass"][0])
    for name in ("x", "T_gas", "p_hyd"):
        np.testing.assert_allclose(
            sol.states[name],
            sol0.states[name],
            rtol=1e-4,
            atol=1e-4 * float(np.max(np.abs(sol0.states[name]))),
        )


def test_wall_energy_closes_over_gas_wall_and_ambient(walled):
    """Work in = heat to ambient + heat stored in the wall + losses + stored energy, to 1e-4 of
    the energy moved; the exact wall-ambient integral equals the trapezoid of G_a (T_wall - T_amb)
    over the samples; gas -> wall heat = wall storage + wall -> ambient heat."""
    cfg, params, sol = walled
    eb = energy_balance(cfg.model, params, sol)
    assert abs(float(eb["energy_balance_residual"])) < 1e-4 * float(eb["energy_moved"])
    cols = report.columns(cfg.model, sol)
    to_ambient = WALL["ambient_conductance"] * (cols["T_wall"] - RAW["ambient"]["temperature"])
    trap = np.trapezoid(to_ambient, cols["t"])
    assert float(eb["wall_heat_out"]) == pytest.approx(trap, rel=1e-3)
    stored = WALL["heat_capacity"] * (cols["T_wall"][-1] - cols["T_wall"][0])
    assert float(eb["heat_out"]) == pytest.approx(stored + float(eb["wall_heat_out"]), rel=1e-4)
    assert float(eb["wall_heat_out"]) > 0.05 * float(eb["heat_out"]) > 0.0  # both paths matter
    summ = report.summary(cfg.model, params, sol)
    assert summ["wall_heat_out"] == pytest.approx(float(eb["wall_heat_out"]))
    assert list(cols) == [*report.TRAJECTORY_COLUMNS, "T_wall", "gas_mass"]


def _single_exponential(t, p):
    """Least-squares fit p ~ p_inf + a exp(-t / theta); returns (theta, rms misfit / |a|)."""
    f = lambda t, p_inf, a, theta: p_inf + a * np.exp(-t / theta)  # noqa: E731
    (p_inf, a, theta), _ = scipy.optimize.curve_fit(f, t, p, p0=(p[-1], p[0] - p[-1], TAU))
    return theta, float(np.sqrt(np.mean((f(t, p_inf, a, theta) - p) ** 2)) / abs(a)), p_inf


def _post_step(sol):
    k = int(round(T_STOP * RATE))
    return k, np.asarray(sol.ts)[k:] - T_STOP


def test_step_base_model_relaxes_with_one_time_constant(base):
    """After the compression stops the base model's gas cools at constant volume,
    dT/dt = (T_amb - T)/tau: the pressure is one exponential with time constant tau (measured:
    fitted 2.006 s for tau = 2 s, rms misfit 5e-5 of the amplitude)."""
    _, _, sol = base
    k, t = _post_step(sol)
    theta, misfit, _ = _single_exponential(t, np.asarray(sol.outputs["p_gas"])[k:])
    assert theta == pytest.approx(TAU, rel=0.02)
    assert misfit < 2e-3


def test_step_wall_gives_a_slow_second_relaxation(base, walled):
    """With the wall node: a fast exchange gas <-> wall and a slow wall -> ambient relaxation.
    (1) T_gas and T_wall follow the closed-form solution of the linear two-node problem
        C_g dT/dt = C_g (T_w - T)/tau,  C_w dT_w/dt = C_g (T - T_w)/tau + G_a (T_amb - T_w)
    (C_g = m c_v0 from CoolProp's ideal-gas c_p0 - R); (2) at 3 tau after the stop the base gas
    temperature has relaxed to e^-3 of its excess (measured 0.0500 against 0.0498: the piston
    still rings on the oil for a moment after the stop) and the base pressure to 5.9 %, the
    walled pressure still holds 38 % (asserted > 30 %); (3) a single exponential fits the walled
    pressure only to 4 % rms of its amplitude (asserted > 2 %; the base model: 5e-5)."""
    cfg, params, sol = walled
    k, t = _post_step(sol)
    T = np.asarray(sol.states["T_gas"])[k:]
    Tw = np.asarray(sol.states["T_wall"])[k:]
    T_amb = RAW["ambient"]["temperature"]
    mass = float(cfg.model.derived(params).gas_mass)
    T_mid = 0.5 * (T[0] + T_amb)
    cv0 = CP.PropsSI("Cp0mass", "T", T_mid, "P", 1e5, "Nitrogen") - CP.PropsSI(
        "GAS_CONSTANT", "Nitrogen"
    ) / CP.PropsSI("MOLARMASS", "Nitrogen")
    c_g, c_w, g_a = mass * cv0, WALL["heat_capacity"], WALL["ambient_conductance"]
    a = np.array([[-1 / TAU, 1 / TAU], [c_g / (c_w * TAU), -(c_g / TAU + g_a) / c_w]])
    y0 = np.array([T[0], Tw[0]]) - T_amb
    ref = np.stack([scipy.linalg.expm(a * ti) @ y0 for ti in t])
    slow, fast = sorted(-np.linalg.eigvals(a))
    assert 1 / slow > 10 * TAU > 10 / fast  # two well separated time scales
    np.testing.assert_allclose(T - T_amb, ref[:, 0], atol=0.01 * y0[0])
    np.testing.assert_allclose(Tw - T_amb, ref[:, 1], atol=0.01 * y0[0])

    def left_at_3tau(s):
        p = np.asarray(s.outputs["p_gas"])[k:]
        p_inf = float(bwr_pressure(T_amb, float(s.outputs["V_gas"][-1]) / mass))
        return (p[int(3 * TAU * RATE)] - p_inf) / (p[0] - p_inf)

    T_base = np.asarray(base[2].states["T_gas"])[k:] - T_amb
    assert T_base[int(3 * TAU * RATE)] / T_base[0] == pytest.approx(math.exp(-3.0), rel=1e-2)
    assert left_at_3tau(base[2]) < 0.07
    assert left_at_3tau(sol) > 0.3
    _, misfit, _ = _single_exponential(t, np.asarray(sol.outputs["p_gas"])[k:])
    assert misfit > 0.02


# --- [leakage] --------------------------------------------------------------------------------
def test_leak_mass_lost_is_the_integral_of_the_leak_rate(run, extended):
    """gas_mass(0) - gas_mass(t) = trapezoid of k (p_gas - p_out) over the saved samples, during
    a compression and the cooling after it (wall on too). The trapezoid's own error at 20 Hz is
    (dt^2 / 12) int |p''| dt: measured 6e-6 of the mass lost; asserted 1e-4. The energy balance
    over gas, wall, ambient and leaked gas closes as well."""
    params, sol = run(extended)
    cols = report.columns(extended.model, sol)
    rate = LEAK["coefficient"] * (cols["p_gas"] - LEAK["outside_pressure"])
    lost = cols["gas_mass"][0] - cols["gas_mass"]
    integral = scipy.integrate.cumulative_trapezoid(rate, cols["t"], initial=0.0)
    assert lost[-1] > 0.02 * cols["gas_mass"][0]
    np.testing.assert_allclose(lost, integral, rtol=0.0, atol=1e-4 * lost[-1])
    summ = report.summary(extended.model, params, sol)
    assert summ["gas_lost"] == pytest.approx(lost[-1])
    eb = energy_balance(extended.model, params, sol)
    assert abs(float(eb["energy_balance_residual"])) < 1e-4 * float(eb["energy_moved"])


def test_leak_precharge_decays_at_rest(run, extended):
    """Piston at rest at x = 0, no flow, near-isothermal gas (tau = 1 ms): the gas mass obeys
    dm/dt = -k (p(T_amb, V_g0/m) - p_out). Compared with scipy's solve_ivp of that scalar ODE
    (BWR pressure, rtol 1e-10; measured 2.4e-5, asserted 1e-4) and, for the ideal-gas picture,
    with the closed-form exponential p - p_out ~ exp(-k R T Z t / V) at the initial Z = 0.993
    (measured 1.7e-3, asserted 1 %). The leak time V/(k R T) is 20 s: the pressure falls to
    38 % in the 20 s rest."""
    k = 1.15e-9
    params, sol = run(
        extended,
        input__initial=0.0,
        initial__position=0.0,
        gas__thermal_time_constant=1e-3,
        leakage__coefficient=k,
        **INERT_WALL,
    )
    t = np.asarray(sol.ts)
    p = np.asarray(sol.outputs["p_gas"])
    V = RAW["geometry"]["gas_volume"]
    T_amb = RAW["ambient"]["temperature"]
    p_out = LEAK["outside_pressure"]
    m0 = float(sol.states["gas_mass"][0])
    pressure = lambda m: float(bwr_pressure(T_amb, V / m))  # noqa: E731
    ref = scipy.integrate.solve_ivp(
        lambda _, m: [-k * (pressure(m[0]) - p_out)],
        (0, DURATION),
        [m0],
        t_eval=t,
        rtol=1e-10,
        atol=1e-14,
        method="LSODA",
    )
    p_ref = np.array([pressure(m) for m in ref.y[0]])
    assert p[-1] < 0.5 * p[0]
    np.testing.assert_allclose(p, p_ref, rtol=1e-4)
    r_n2 = CP.PropsSI("GAS_CONSTANT", "Nitrogen") / CP.PropsSI("MOLARMASS", "Nitrogen")
    z0 = p[0] * V / (m0 * r_n2 * T_amb)
    closed = p_out + (p[0] - p_out) * np.exp(-k * r_n2 * T_amb * z0 * t / V)
    np.testing.assert_allclose(p, closed, rtol=0.01)


# --- configuration and parameters -------------------------------------------------------------
def test_extension_tables_absent_leave_the_base_model(base):
    cfg, params, sol = base
    assert not cfg.model.wall and not cfg.model.leakage
    assert cfg.model.state_names[:5] == ("x", "v", "z", "T_gas", "p_hyd")
    assert "T_wall" not in cfg.model.state_names and "gas_mass" not in cfg.model.state_names
    assert list(report.columns(cfg.model, sol)) == list(report.TRAJECTORY_COLUMNS)
    summ = report.summary(cfg.model, params, sol)
    assert "wall_heat_out" not in summ and "gas_lost" not in summ


def test_extension_parameters_are_dotted_keys():
    """`fit`, `sweep` and `montecarlo` reach leaves by dotted key: the new ones are there, can be
    set, and can carry an `[uncertainty]` entry."""
    raw = copy.deepcopy(RAW)
    raw["wall"] = dict(WALL)
    raw["leakage"] = dict(LEAK)
    raw["gas"]["model"] = "span2000"
    raw["uncertainty"] = {
        "wall.heat_capacity": {"dist": "lognormal", "sigma": 0.3},
        "leakage.coefficient": {"dist": "uniform", "low": 0.0, "high": 1e-10},
    }
    cfg = C.from_dict(raw)
    assert cfg.model.wall and cfg.model.leakage
    assert cfg.model.eos.__class__.__name__ == "Span2000"
    keys = P.keys(cfg.params)
    for key in (
        "wall.heat_capacity",
        "wall.ambient_conductance",
        "leakage.coefficient",
        "leakage.outside_pressure",
    ):
        assert key in keys
    p2 = P.set(cfg.params, "wall.heat_capacity", 123.0)
    assert float(P.get(p2, "wall.heat_capacity")) == 123.0
    assert set(cfg.uncertainty) == {"wall.heat_capacity", "leakage.coefficient"}
    # What sweep / montecarlo do with them: parse a --set, draw samples, check config bounds.
    from jaxacc.studies import sampling, sweep

    assert sweep.parse_sets(["wall.heat_capacity=100,200", "leakage.coefficient=0,1e-12"], cfg) == {
        "wall.heat_capacity": [100.0, 200.0],
        "leakage.coefficient": [0.0, 1e-12],
    }
    names, rows = sampling.sample(cfg.params, cfg.uncertainty, 64, seed=1)
    assert names == ("wall.heat_capacity", "leakage.coefficient")
    assert np.all(rows[:, 0] > 0) and np.all((rows[:, 1] >= 0) & (rows[:, 1] <= 1e-10))
    bad = sampling.invalid(names, np.array([[0.0, 1e-12], [100.0, -1e-12]]))
    assert "wall.heat_capacity" in bad[0] and "leakage.coefficient" in bad[1]


@pytest.mark.parametrize(
    "table,key,value",
    [
        ("wall", "heat_capacity", 0.0),
        ("wall", "ambient_conductance", -1.0),
        ("leakage", "coefficient", -1e-12),
        ("leakage", "bogus", 1.0),
    ],
)
def test_extension_config_errors_name_the_key(table, key, value):
    raw = copy.deepcopy(RAW)
    raw["wall"] = dict(WALL)
    raw["leakage"] = dict(LEAK)
    raw[table][key] = value
    with pytest.raises(C.ConfigError, match=rf"{table}\.{key}"):
        C.from_dict(raw)


def test_wall_requires_its_keys():
    raw = copy.deepcopy(RAW)
    raw["wall"] = {"heat_capacity": 100.0}
    with pytest.raises(C.ConfigError, match="wall.ambient_conductance"):
        C.from_dict(raw)


def test_example_config_loses_about_one_percent_per_month():
    """configs/piston_100mm_wall_leak.toml: at 5 MPa its leak coefficient loses ~1 % of the gas
    in 30 days (closed form: m(t) = m0 exp(-k p / m0 t) to first order, p nearly constant)."""
    cfg = C.load(CONFIGS / "piston_100mm_wall_leak.toml")
    assert cfg.model.wall and cfg.model.leakage
    assert cfg.model.eos.__class__.__name__ == "Span2000"
    m0 = float(cfg.model.derived(cfg.params).gas_mass)
    k = float(P.get(cfg.params, "leakage.coefficient"))
    p0 = float(P.get(cfg.params, "gas.precharge_pressure"))
    month = 30 * 86400.0
    lost = k * (p0 - float(P.get(cfg.params, "leakage.outside_pressure"))) * month / m0
    assert 0.007 < lost < 0.013
