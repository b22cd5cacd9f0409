"""The config schema (docs/config-reference.md): every key with its kind, default, bounds and
meaning (`SCHEMA`, `INPUT_SCHEMA`), the rules between keys (`RULES`), and the checks that every
config and every batch member passes (`bound_errors`, `rule_errors`, `member_errors`)."""

import math
from dataclasses import dataclass

import numpy as np

from ..physics import parameters as P
from ..physics.inputs import Position
from ..physics.piston import Geometry

REQ = object()  # marks a required key


@dataclass(frozen=True)
class Key:
    """One config key: kind ('float', 'int', 'str'), default (REQ: required), bounds, choices."""

    kind: str = "float"
    default: object = REQ
    low: float | None = None  # exclusive lower bound
    low_inclusive: float | None = None
    high_inclusive: float | None = None
    high: float | None = None  # exclusive upper bound
    choices: tuple = ()
    doc: str = ""


POS = dict(low=0.0)
NONNEG = dict(low_inclusive=0.0)
# Where no equation of state of nitrogen here means anything: below the triple point or above
# 2000 K, above 2200 MPa (the reference equation's limit). Refused; the narrower ranges in which
# the equations were checked are warned about (`io.plausibility`).
GAS_T = dict(low_inclusive=63.15, high_inclusive=2000.0)
GAS_P = dict(high_inclusive=2.2e9)

SCHEMA = {
    "geometry": {
        "piston_diameter": Key(**POS, doc="D [m]"),
        "gas_volume": Key(**POS, doc="V_g0 [m^3], gas volume at x = 0"),
        "gas_dead_volume": Key(**POS, doc="[m^3], gas volume left at full stroke"),
        "fluid_dead_volume": Key(**POS, doc="V_f0 [m^3]"),
        "piston_mass": Key(**POS, doc="m_p [kg]"),
        "inclination": Key(
            default=0.0,
            low_inclusive=-math.pi / 2,
            high_inclusive=math.pi / 2,
            doc="theta [rad] above horizontal, gas end up",
        ),
    },
    "gas": {
        "model": Key("str", "bwr", choices=("bwr", "ideal", "span2000")),
        "cv_model": Key("str", "ideal", choices=("ideal", "real")),
        "precharge_pressure": Key(default=None, **POS, **GAS_P, doc="[Pa] at x = 0"),
        "precharge_temperature": Key(default=None, **GAS_T, doc="[K]"),
        "mass": Key(default=None, **POS, doc="[kg], instead of the precharge keys"),
        "thermal_time_constant": Key(**POS, doc="tau [s]"),
    },
    "friction": {
        "coulomb": Key(**POS, doc="F_C [N]"),
        "static": Key(**POS, doc="F_S [N]"),
        "viscous": Key(**NONNEG, doc="F_v [N s/m]"),
        "stiffness": Key(**POS, doc="sigma0 [N/m]"),
        "damping": Key(**NONNEG, doc="sigma1 [N s/m]"),
        "damping_velocity": Key(**POS, doc="v_d [m/s]"),
        "stribeck_velocity": Key(**POS, doc="v_S [m/s]"),
    },
    "fluid": {
        "bulk_modulus": Key(**POS, doc="B [Pa]"),
        "density": Key(**POS, doc="rho [kg/m^3]"),
        "kinematic_viscosity": Key(**POS, doc="[m^2/s]"),
    },
    "orifice": {
        "discharge_coefficient": Key(**POS, doc="C_q [-]"),
        "area": Key(**POS, doc="A_o [m^2]"),
        "transition_reynolds": Key(**POS, doc="Re [-]"),
    },
    "stops": {
        "stiffness": Key(default=1.0e9, **POS, doc="k [N/m] of the Hunt-Crossley contact"),
        "damping": Key(default=5.0, **NONNEG, doc="beta [s/m] of the Hunt-Crossley contact"),
    },
    "ambient": {"temperature": Key(**GAS_T, doc="[K]")},
    "initial": {
        "position": Key(default=None, **NONNEG, doc="[m]"),
        "gas_temperature": Key(default=None, **GAS_T, doc="[K]"),
        "gas_pressure": Key(
            default=None, **POS, doc="[Pa] at t = 0, sets the charge (position input only)"
        ),
    },
    "simulation": {
        "duration": Key(**POS, doc="[s]"),
        "sample_rate": Key(**POS, doc="[Hz] of the saved trajectory"),
        "solver": Key("str", "Kvaerno5"),
        "rtol": Key(default=1e-6, **POS, high=1.0, doc="relative tolerance, < 1"),
        "atol": Key(default=1e-9, **POS, high=1.0, doc="absolute tolerance (scaled states), < 1"),
        "max_steps": Key("int", 200_000, low=0.0, high_inclusive=2**31 - 1),
        "dense_output": Key(
            "str",
            "projected",
            choices=("projected", "hermite"),
            doc="samples between steps: quintic + stiff-pair projection, or diffrax's cubic",
        ),
    },
    "wall": {
        "heat_capacity": Key(**POS, doc="C_w [J/K]"),
        "ambient_conductance": Key(**NONNEG, doc="G_a [W/K]"),
    },
    "leakage": {
        "coefficient": Key(**NONNEG, doc="k [kg/(s Pa)]"),
        "outside_pressure": Key(default=101325.0, **NONNEG, doc="[Pa]"),
    },
}
INPUT_KINDS = ("flow_sine", "flow_step", "pressure_sine", "pressure_step", "csv", "position")
INPUT_SCHEMA = {
    "sine": {"amplitude": Key(), "frequency": Key(**POS, doc="[Hz]"), "offset": Key(default=0.0)},
    "step": {"initial": Key(), "final": Key(), "time": Key(**NONNEG, doc="[s]")},
    "csv": {"path": Key("str")},
    "position": {"file": Key("str", doc="CSV with columns t [s], x [m] (optionally T_amb [K])")},
}
# A position input (a gas spring, docs/model.md) solves the gas side only: these tables and
# geometry keys are not needed, and are ignored (with one note) when given.
GAS_SPRING_UNUSED_TABLES = ("friction", "fluid", "orifice", "stops")
GAS_SPRING_UNUSED_GEOMETRY = ("gas_dead_volume", "fluid_dead_volume", "piston_mass", "inclination")
OPTIONAL_TABLES = ("stops", "initial", "wall", "leakage", "orifice", "uncertainty")
# Tables whose absence switches something off (the orifice is bypassed by a flow input).
EXTENSION_TABLES = ("wall", "leakage", "orifice")
DISTRIBUTIONS = {"normal": ("std",), "lognormal": ("sigma",), "uniform": ("low", "high")}
# The numeric input keys, whatever the input kind (their names do not clash between kinds).
INPUT_KEYS = {n: k for shape in INPUT_SCHEMA.values() for n, k in shape.items() if k.kind != "str"}
# Saved samples of one run at most (docs/simulate.md): ~20 series of 8 bytes per sample is ~0.8 GB
# in memory and ~2 GB of trajectory.csv; refused before anything is allocated.
MAX_SAMPLES = 5_000_000
# Cases of one sweep or Monte Carlo run at most: the cases table, the metrics and the per-case
# checks are held in memory (~1 kB a case); a 1e8-case product is refused before it is built.
MAX_CASES = 1_000_000


def key_spec(key):
    """The schema entry (`Key`: kind, bounds, default) of a dotted key (`input.frequency`
    included), or None (unknown keys)."""
    table, _, name = key.partition(".")
    if table == "input":
        return INPUT_KEYS.get(name)
    return SCHEMA.get(table, {}).get(name)


def bound_error(key, spec: Key, v):
    """Why the number `v` breaks the schema bounds of `key`, or None. The one check of a value
    against its bounds, for config files, `--set` values and Monte Carlo draws alike."""
    if not math.isfinite(v):
        return f"{key}: value {v} is not finite"
    if spec.low is not None and not v > spec.low:
        return f"{key}: must be > {spec.low:g}, got {v:g}"
    if spec.low_inclusive is not None and not v >= spec.low_inclusive:
        return f"{key}: must be >= {spec.low_inclusive:g}, got {v:g}"
    if spec.high_inclusive is not None and not v <= spec.high_inclusive:
        return f"{key}: must be <= {spec.high_inclusive:g}, got {v:g}"
    if spec.high is not None and not v < spec.high:
        return f"{key}: must be < {spec.high:g}, got {v:g}"
    return None


def _stroke(v):
    geo = {n: v[f"geometry.{n}"] for n in ("piston_diameter", "gas_volume", "gas_dead_volume")}
    return Geometry(**geo, fluid_dead_volume=None, piston_mass=None, inclination=None).stroke


@dataclass(frozen=True)
class Rule:
    """A rule between keys: `ok(values)` (vectorised: each value a scalar or an array over the
    members of a batch) and the message for one parameter set that breaks it."""

    keys: tuple
    ok: object
    message: object


RULES = (
    Rule(
        ("geometry.gas_dead_volume", "geometry.gas_volume"),
        lambda v: v["geometry.gas_dead_volume"] < v["geometry.gas_volume"],
        lambda v: (
            f"geometry.gas_dead_volume ({v['geometry.gas_dead_volume']:g}) must be smaller than "
            f"geometry.gas_volume ({v['geometry.gas_volume']:g}): it leaves no stroke"
        ),
    ),
    Rule(
        (
            "initial.position",
            "geometry.piston_diameter",
            "geometry.gas_volume",
            "geometry.gas_dead_volume",
        ),
        lambda v: v["initial.position"] <= _stroke(v),
        lambda v: (
            f"initial.position: {v['initial.position']:g} m is beyond the stroke {_stroke(v):g} m"
        ),
    ),
)


def position_rule(x_max):
    """The rule of a position input (a gas spring) whose table reaches `x_max` [m]: the gas
    volume V_g0 - A x_max stays positive (what `config` checks of the file, per member)."""

    def volume(v):
        return v["geometry.gas_volume"] - math.pi / 4 * v["geometry.piston_diameter"] ** 2 * x_max

    return Rule(
        ("geometry.gas_volume", "geometry.piston_diameter"),
        lambda v: volume(v) > 0,
        lambda v: (
            f"the position table reaches x = {x_max:g} m, where the gas volume "
            f"geometry.gas_volume - A x = {volume(v):g} m^3 is not positive"
        ),
    )


def rules_for(params):
    """`RULES`, and `position_rule` for a position input."""
    if isinstance(params.input, Position):
        return (*RULES, position_rule(float(np.max(np.asarray(params.input.x)))))
    return RULES


def rule_errors(values, rules=RULES):
    """Per member, the message of the first rule of `rules` that `values` (`{dotted key:
    array[n]}`) breaks, or "" (object array [n]). Rules whose keys are absent are skipped."""
    n = len(next(iter(values.values())))
    out = np.full(n, "", dtype=object)
    for rule in rules:
        if not all(k in values for k in rule.keys):
            continue
        with np.errstate(all="ignore"):
            bad = ~np.asarray(rule.ok(values), bool) & (out == "")
        for i in np.nonzero(bad)[0]:
            out[i] = rule.message({k: float(a[i]) for k, a in values.items()})
    return out


def bound_errors(keys, rows):
    """Per row of `rows[n, K]`, the first schema-bound message of its values, or ""."""
    rows = np.asarray(rows, float).reshape(-1, len(keys))
    out = np.full(len(rows), "", dtype=object)
    for j, key in enumerate(keys):
        spec = key_spec(key)
        if spec is None:
            continue
        for i in range(len(rows)):
            if out[i] == "":
                out[i] = bound_error(key, spec, float(rows[i, j])) or ""
    return out


def member_errors(params, keys, rows):
    """Per row of `rows[n, K]` (values of the dotted `keys`, the other keys at their values in
    `params`), why the parameter set is not a valid config, or "": the schema bounds of each
    key (`bound_error`), then the rules between keys (`RULES`), exactly as `from_dict` checks
    a file. Batch members that fail are not simulated (status `Status.INVALID`)."""
    rows = np.asarray(rows, float).reshape(-1, len(keys))
    out = bound_errors(keys, rows)
    given = set(P.keys(params))
    values = {k: rows[:, j] for j, k in enumerate(keys)}
    rules = rules_for(params)
    for rule in rules:
        for k in rule.keys:
            if k not in values and k in given:
                values[k] = np.full(len(rows), float(P.get(params, k)))
    rules = rule_errors(values, rules) if len(rows) else out
    return np.where(out == "", rules, out)
