"""TOML config (SPEC section 2) -> `Config(model, params, settings, ...)`.

Every check names the file and the dotted key and says what is wrong; nothing runs on a bad
config. The schema below is the single list of keys, their types, bounds and defaults, and
`RULES` the single list of rules between keys. A member of a batch (`sweep`, `montecarlo`)
passes the same checks through `member_errors`: one source of truth for what a valid
parameter set is (docs/errors.md).

An absent table (`[wall]`, `[leakage]`, `[orifice]`) or a value the config does not give
(`gas.mass`, `initial.position`, ...) is None in the parameter pytree; the model's flags are
derived from that (`Accumulator.for_parameters`).
"""

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError
from ..physics import parameters as P
from ..physics.accumulator import Accumulator
from ..physics.fluid import Fluid
from ..physics.friction import LuGre
from ..physics.gas import BWR, Gas, IdealGas
from ..physics.inputs import Ambient, Sine, Step, Table
from ..physics.orifice import Orifice
from ..physics.piston import EndStops, Geometry
from ..setup import require_float64
from ..solve.solver import Settings, implicit_solver
from .tables import read_input_table

REQ = object()  # marks a required key


@dataclass(frozen=True)
class Key:
    """One config key: kind ('float', 'int', 'str'), default (REQ: required), bounds, choices."""

    kind: str = "float"
    default: object = REQ
    low: float | None = None  # exclusive lower bound
    low_inclusive: float | None = None
    high_inclusive: float | None = None
    choices: tuple = ()
    doc: str = ""


POS = dict(low=0.0)
NONNEG = dict(low_inclusive=0.0)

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
        "precharge_pressure": Key(default=None, **POS, doc="[Pa] at x = 0"),
        "precharge_temperature": Key(default=None, **POS, doc="[K]"),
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
    "ambient": {"temperature": Key(**POS, doc="[K]")},
    "initial": {
        "position": Key(default=None, **NONNEG, doc="[m]"),
        "gas_temperature": Key(default=None, **POS, doc="[K]"),
    },
    "simulation": {
        "duration": Key(**POS, doc="[s]"),
        "sample_rate": Key(**POS, doc="[Hz] of the saved trajectory"),
        "solver": Key("str", "Kvaerno5"),
        "rtol": Key(default=1e-6, **POS),
        "atol": Key(default=1e-9, **POS),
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
INPUT_KINDS = ("flow_sine", "flow_step", "pressure_sine", "pressure_step", "csv")
INPUT_SCHEMA = {
    "sine": {"amplitude": Key(), "frequency": Key(**POS, doc="[Hz]"), "offset": Key(default=0.0)},
    "step": {"initial": Key(), "final": Key(), "time": Key(**NONNEG, doc="[s]")},
    "csv": {"path": Key("str")},
}
OPTIONAL_TABLES = ("stops", "initial", "wall", "leakage", "orifice", "uncertainty")
# Tables whose absence switches something off (the orifice is bypassed by a flow input).
EXTENSION_TABLES = ("wall", "leakage", "orifice")
DISTRIBUTIONS = {"normal": ("std",), "lognormal": ("sigma",), "uniform": ("low", "high")}
# The numeric input keys, whatever the input kind (their names do not clash between kinds).
INPUT_KEYS = {n: k for shape in INPUT_SCHEMA.values() for n, k in shape.items() if k.kind != "str"}
# Saved samples of one run at most (SPEC section 3): ~20 series of 8 bytes per sample is ~0.8 GB
# in memory and ~2 GB of trajectory.csv; refused before anything is allocated.
MAX_SAMPLES = 5_000_000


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


def rule_errors(values):
    """Per member, the message of the first rule of `RULES` that `values` (`{dotted key:
    array[n]}`) breaks, or "" (object array [n]). Rules whose keys are absent are skipped."""
    n = len(next(iter(values.values())))
    out = np.full(n, "", dtype=object)
    for rule in RULES:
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
    for rule in RULES:
        for k in rule.keys:
            if k not in values and k in given:
                values[k] = np.full(len(rows), float(P.get(params, k)))
    rules = rule_errors(values) if len(rows) else out
    return np.where(out == "", rules, out)


@dataclass
class Config:
    """A loaded config: the static model, the parameter pytree, the solver settings, the
    `[uncertainty]` table and the raw TOML (for writing a fitted copy)."""

    model: Accumulator
    params: P.Parameters
    settings: Settings
    uncertainty: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    path: Path | None = None

    def require_active(self, key, origin):
        """Raise a ConfigError naming `origin` (e.g. "--set") if `key` is not a numeric
        parameter of this config or has no effect in it (see `inactive_keys`)."""
        require_active(self.model, self.params, key, origin)


ABSENT = {
    "wall": "[wall] is off",
    "leakage": "[leakage] is off",
    "orifice": "the config has no [orifice] table",
    "gas.mass": "the gas mass follows from the precharge",
    "gas.precharge_pressure": "gas.mass is given",
    "gas.precharge_temperature": "gas.mass is given",
    "initial.position": "initial.position is not set in the config",
    "initial.gas_temperature": "initial.gas_temperature is not set in the config",
}


def inactive_keys(model, p: P.Parameters):
    """`{dotted key: reason}` for the schema keys that have no effect on `(model, p)`: absent
    (None in `p`: a table that is off, a value the config does not give) or ignored (the orifice
    of a flow input, the ambient temperature when the input table gives T_amb). Sweeping,
    sampling or fitting one of them would silently change nothing, so callers refuse them."""
    del model  # every reason follows from the parameters
    present = set(P.keys(p))
    off = {}
    for table, names in SCHEMA.items():
        if table not in P.Parameters.__dataclass_fields__:
            continue
        for name in names:
            key = f"{table}.{name}"
            if key not in present and names[name].kind == "float":
                off[key] = ABSENT.get(key) or ABSENT.get(table) or "not given"
    if p.orifice is not None and p.input.quantity == "flow":
        bypassed = "a flow input bypasses the orifice"
        off.update({f"orifice.{n}": bypassed for n in SCHEMA["orifice"]})
    if getattr(p.input, "ambient", None) is not None:
        off["ambient.temperature"] = "the input's T_amb column gives the ambient temperature"
    return off


def require_active(model, params, key, origin):
    """Raise a ConfigError naming `origin` if `key` is not a numeric parameter of `params` or
    has no effect under `model`."""
    why = inactive_keys(model, params).get(key)
    if why is not None:
        raise ConfigError(f"{origin} {key!r}: has no effect in this config ({why})")
    if key not in P.keys(params):
        raise ConfigError(
            f"{origin} {key!r}: not a numeric parameter (known: "
            f"{', '.join(k for k in P.keys(params))})"
        )


def _value(where, name, spec: Key, table):
    if name not in table:
        if spec.default is REQ:
            raise ConfigError(f"{where}.{name}: missing required key")
        return spec.default
    v = table[name]
    key = f"{where}.{name}"
    if spec.kind == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{key}: expected a string, got {type(v).__name__}")
        if spec.choices and v not in spec.choices:
            raise ConfigError(f"{key}: {v!r} is not one of {', '.join(spec.choices)}")
        return v
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{key}: expected a number, got {type(v).__name__} {v!r}")
    if spec.kind == "int":
        if not isinstance(v, int):
            raise ConfigError(f"{key}: expected an integer, got {v!r}")
    try:
        number = float(v)
    except OverflowError:  # an integer literal beyond float range (hundreds of digits)
        raise ConfigError(f"{key}: the integer {str(v)[:12]}... is too large") from None
    why = bound_error(key, spec, number)
    if why:
        raise ConfigError(why)
    return number if spec.kind == "float" else v


def _not_a_table(where, value):
    return ConfigError(
        f"{where} = {str(value)[:40]}: must be a table ([{where}] with its keys), "
        f"got {type(value).__name__}"
    )


def _table(raw, where, schema, required=True):
    table = raw.get(where)
    if table is None:
        if required:
            raise ConfigError(f"[{where}]: missing required table")
        table = {}
    if not isinstance(table, dict):
        raise _not_a_table(where, table)
    for name in table:
        if name not in schema:
            raise ConfigError(f"{where}.{name}: unknown key (known: {', '.join(schema)})")
    return {name: _value(where, name, spec, table) for name, spec in schema.items()}


def _input(raw, base_dir):
    table = raw.get("input")
    if table is None:
        raise ConfigError("[input]: missing required table")
    if not isinstance(table, dict):
        raise _not_a_table("input", table)
    kind = table.get("kind")
    if kind not in INPUT_KINDS:
        raise ConfigError(f"input.kind: {kind!r} is not one of {', '.join(INPUT_KINDS)}")
    shape = "csv" if kind == "csv" else kind.split("_")[1]
    rest = {k: v for k, v in table.items() if k != "kind"}
    values = _table({"input": rest}, "input", INPUT_SCHEMA[shape])
    f = lambda k: jnp.asarray(values[k], float)  # noqa: E731
    if shape == "sine":
        quantity = "flow" if kind.startswith("flow") else "pressure"
        return Sine(f("amplitude"), f("frequency"), f("offset"), quantity=quantity)
    if shape == "step":
        quantity = "flow" if kind.startswith("flow") else "pressure"
        return Step(f("initial"), f("final"), f("time"), quantity=quantity)
    path = (base_dir / values["path"]).resolve()
    data, quantity = read_input_table(path)
    value = data["q"] if quantity == "flow" else data["p_line"]
    amb = jnp.asarray(data["T_amb"]) if "T_amb" in data else None
    return Table(jnp.asarray(data["t"]), jnp.asarray(value), amb, quantity=quantity)


def _uncertainty(raw, model, params, where="uncertainty"):
    table = raw.get(where, {})
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}]: expected a table of dotted keys")
    out = {}
    for key, spec in table.items():
        require_active(model, params, key, f"[{where}]")
        if not isinstance(spec, dict) or spec.get("dist") not in DISTRIBUTIONS:
            raise ConfigError(f"{where}.{key!r}: needs dist = one of {', '.join(DISTRIBUTIONS)}")
        need = DISTRIBUTIONS[spec["dist"]]
        args = {}
        for name in spec:
            if name != "dist" and name not in need:
                raise ConfigError(f"{where}.{key!r}.{name}: unknown for dist = {spec['dist']!r}")
        for name in need:
            args[name] = _value(f"{where}.{key!r}", name, Key(), spec)
        if "std" in args and args["std"] < 0 or "sigma" in args and args["sigma"] < 0:
            raise ConfigError(f"{where}.{key!r}: the spread must be >= 0")
        if "low" in args and not args["low"] < args["high"]:
            raise ConfigError(f"{where}.{key!r}: low must be < high")
        out[key] = dict(dist=spec["dist"], **args)
    return out


def from_dict(raw, base_dir=Path("."), path=None) -> Config:
    """Build a `Config` from parsed TOML (`raw`); file paths are relative to `base_dir`."""
    require_float64("jaxacc.load_config")
    known = set(SCHEMA) | {"input"} | set(OPTIONAL_TABLES)
    for name in raw:
        if name not in known:
            raise ConfigError(f"[{name}]: unknown table (known: {', '.join(sorted(known))})")
    t = {}
    for name, schema in SCHEMA.items():
        if name in EXTENSION_TABLES and name not in raw:
            t[name] = None  # off
        else:
            t[name] = _table(raw, name, schema, required=name not in OPTIONAL_TABLES)
    inp = _input(raw, base_dir)
    gas = t["gas"]
    mass_given = gas["mass"] is not None
    pre = [gas["precharge_pressure"] is not None, gas["precharge_temperature"] is not None]
    if mass_given and any(pre):
        raise ConfigError("gas.mass: give either gas.mass or the precharge keys, not both")
    if not mass_given and not all(pre):
        missing = "gas.precharge_pressure" if not pre[0] else "gas.precharge_temperature"
        raise ConfigError(f"{missing}: missing required key (or give gas.mass)")
    if inp.quantity == "pressure" and t["orifice"] is None:
        raise ConfigError("[orifice]: required for a pressure input")
    given = {
        f"{table}.{name}": np.array([v])
        for table, vals in t.items()
        if vals is not None
        for name, v in vals.items()
        if isinstance(v, float)
    }
    broken = rule_errors(given)[0]
    if broken:
        raise ConfigError(broken)
    sim = t["simulation"]
    n_samples = sim["duration"] * sim["sample_rate"]
    if not n_samples <= MAX_SAMPLES:
        raise ConfigError(
            f"simulation.sample_rate: {sim['sample_rate']:g} Hz over simulation.duration "
            f"{sim['duration']:g} s is {n_samples:.3g} saved samples (~{n_samples * 160 / 1e9:.3g}"
            f" GB); at most {MAX_SAMPLES:.0e} per run: lower the sample rate or the duration"
        )
    try:
        implicit_solver(sim["solver"])
    except ValueError as e:
        raise ConfigError(f"simulation.solver: {e}") from None
    if gas["model"] == "span2000":
        from ..physics.span2000 import Span2000

        eos = Span2000()
    elif gas["model"] == "ideal":
        eos = IdealGas()
    else:
        eos = BWR(real_cv=gas["cv_model"] == "real")
    a = lambda v: None if v is None else jnp.asarray(v, float)  # noqa: E731
    block = lambda cls, vals: None if vals is None else cls(**{k: a(v) for k, v in vals.items()})  # noqa: E731
    gas_vals = {
        k: gas[k]
        for k in ("precharge_pressure", "precharge_temperature", "thermal_time_constant", "mass")
    }
    params = P.Parameters(
        geometry=block(Geometry, t["geometry"]),
        gas=block(Gas, gas_vals),
        friction=block(LuGre, t["friction"]),
        fluid=block(Fluid, t["fluid"]),
        orifice=block(Orifice, t["orifice"]),
        stops=block(EndStops, t["stops"]),
        ambient=block(Ambient, t["ambient"]),
        initial=block(P.Initial, t["initial"]),
        input=inp,
        wall=block(P.Wall, t["wall"]),
        leakage=block(P.Leakage, t["leakage"]),
    )
    model = Accumulator.for_parameters(eos, params)
    settings = Settings(**sim)
    return Config(model, params, settings, _uncertainty(raw, model, params), raw, path)


def load(path) -> Config:
    """Read and validate a TOML config file."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is accepted
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (UTF-8) file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    try:
        return from_dict(raw, path.parent, path)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
