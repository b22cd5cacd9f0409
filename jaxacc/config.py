"""TOML config (SPEC section 2) -> `Config(model, params, settings, ...)`.

Every check names the file and the dotted key and says what is wrong; nothing runs on a bad
config. The schema below is the single list of keys, their types, bounds and defaults.
"""

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import jax.numpy as jnp

from . import parameters as P
from .accumulator import Accumulator
from .errors import ConfigError
from .fluid import Fluid
from .friction import LuGre
from .gas import BWR, Gas, IdealGas
from .inputs import Ambient, Sine, Step, Table
from .orifice import Orifice
from .piston import EndStops, Geometry
from .solve import Settings, implicit_solver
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
        "max_steps": Key("int", 200_000, low=0.0),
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
# Placeholder orifice for flow inputs, where the orifice is bypassed (SPEC section 1).
UNUSED_ORIFICE = {"discharge_coefficient": 0.7, "area": 1e-5, "transition_reynolds": 100.0}


def key_spec(key):
    """The schema entry (`Key`: kind, bounds, default) of a dotted table key, or None (input
    keys, unknown keys)."""
    table, _, name = key.partition(".")
    return SCHEMA.get(table, {}).get(name)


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
        parameter of this config or has no effect in it (see `Accumulator.inactive_keys`)."""
        require_active(self.model, self.params, key, origin)


def require_active(model, params, key, origin):
    """Raise a ConfigError naming `origin` if `key` is not a numeric parameter of `params` or
    has no effect under `model`."""
    if key not in P.keys(params):
        raise ConfigError(
            f"{origin} {key!r}: not a numeric parameter (known: "
            f"{', '.join(k for k in P.keys(params))})"
        )
    why = model.inactive_keys(params).get(key)
    if why is not None:
        raise ConfigError(f"{origin} {key!r}: has no effect in this config ({why})")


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
    elif not math.isfinite(v):
        raise ConfigError(f"{key}: value {v} is not finite")
    if spec.low is not None and not v > spec.low:
        raise ConfigError(f"{key}: must be > {spec.low:g}, got {v:g}")
    if spec.low_inclusive is not None and not v >= spec.low_inclusive:
        raise ConfigError(f"{key}: must be >= {spec.low_inclusive:g}, got {v:g}")
    if spec.high_inclusive is not None and not v <= spec.high_inclusive:
        raise ConfigError(f"{key}: must be <= {spec.high_inclusive:g}, got {v:g}")
    return float(v) if spec.kind == "float" else v


def _table(raw, where, schema, required=True):
    table = raw.get(where)
    if table is None:
        if required:
            raise ConfigError(f"[{where}]: missing required table")
        table = {}
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table")
    for name in table:
        if name not in schema:
            raise ConfigError(f"{where}.{name}: unknown key (known: {', '.join(schema)})")
    return {name: _value(where, name, spec, table) for name, spec in schema.items()}


def _input(raw, base_dir):
    table = raw.get("input")
    if not isinstance(table, dict):
        raise ConfigError("[input]: missing required table")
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
    geo, gas = t["geometry"], t["gas"]
    if not geo["gas_dead_volume"] < geo["gas_volume"]:
        raise ConfigError(
            f"geometry.gas_dead_volume ({geo['gas_dead_volume']:g}) must be smaller than "
            f"geometry.gas_volume ({geo['gas_volume']:g}): it leaves no stroke"
        )
    mass_given = gas["mass"] is not None
    pre = [gas["precharge_pressure"] is not None, gas["precharge_temperature"] is not None]
    if mass_given and any(pre):
        raise ConfigError("gas.mass: give either gas.mass or the precharge keys, not both")
    if not mass_given and not all(pre):
        missing = "gas.precharge_pressure" if not pre[0] else "gas.precharge_temperature"
        raise ConfigError(f"{missing}: missing required key (or give gas.mass)")
    if inp.quantity == "pressure" and t["orifice"] is None:
        raise ConfigError("[orifice]: required for a pressure input")
    stroke = float(Geometry(**geo).stroke)
    initial = t["initial"]
    if initial["position"] is not None and initial["position"] > stroke:
        raise ConfigError(
            f"initial.position: {initial['position']:g} m is beyond the stroke {stroke:g} m"
        )
    sim = t["simulation"]
    try:
        implicit_solver(sim["solver"])
    except ValueError as e:
        raise ConfigError(f"simulation.solver: {e}") from None
    if gas["model"] == "span2000":
        from .span2000 import Span2000

        eos = Span2000()
    elif gas["model"] == "ideal":
        eos = IdealGas()
    else:
        eos = BWR(real_cv=gas["cv_model"] == "real")
    a = lambda v: jnp.asarray(jnp.nan if v is None else v, float)  # noqa: E731
    block = lambda cls, vals: cls(**{k: a(v) for k, v in vals.items()})  # noqa: E731
    gas_vals = {
        k: gas[k]
        for k in ("precharge_pressure", "precharge_temperature", "thermal_time_constant", "mass")
    }
    params = P.Parameters(
        geometry=block(Geometry, geo),
        gas=block(Gas, gas_vals),
        friction=block(LuGre, t["friction"]),
        fluid=block(Fluid, t["fluid"]),
        orifice=block(Orifice, t["orifice"] or UNUSED_ORIFICE),
        stops=block(EndStops, t["stops"]),
        ambient=block(Ambient, t["ambient"]),
        initial=block(P.Initial, initial),
        input=inp,
        wall=block(P.Wall, t["wall"] or {"heat_capacity": 1.0, "ambient_conductance": 0.0}),
        leakage=block(P.Leakage, t["leakage"] or {"coefficient": 0.0, "outside_pressure": 0.0}),
    )
    model = Accumulator(
        eos=eos,
        wall=t["wall"] is not None,
        leakage=t["leakage"] is not None,
        mass_given=mass_given,
        position_given=initial["position"] is not None,
        gas_temperature_given=initial["gas_temperature"] is not None,
    )
    settings = Settings(**sim)
    return Config(model, params, settings, _uncertainty(raw, model, params), raw, path)


def load(path) -> Config:
    """Read and validate a TOML config file."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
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
