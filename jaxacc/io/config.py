"""TOML config (docs/config-reference.md) -> `Config(model, params, settings, ...)`.

Every check names the file and the dotted key and says what is wrong; nothing runs on a bad
config. The schema below is the single list of keys, their types, bounds and defaults, and
`RULES` the single list of rules between keys. A member of a batch (`sweep`, `montecarlo`)
passes the same checks through `member_errors`: one source of truth for what a valid
parameter set is (docs/errors.md).

An absent table (`[wall]`, `[leakage]`, `[orifice]`) or a value the config does not give
(`gas.mass`, `initial.position`, ...) is None in the parameter pytree; the model's flags are
derived from that (`Accumulator.for_parameters`).
"""

import dataclasses
import os
import sys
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
from ..physics.gas_spring import GasSpring
from ..physics.inputs import Ambient, Position, Sine, Step, Table
from ..physics.orifice import Orifice
from ..physics.piston import EndStops, Geometry
from ..setup import require_float64
from ..solve import Settings, implicit_solver
from .schema import (
    DISTRIBUTIONS,
    EXTENSION_TABLES,
    GAS_SPRING_UNUSED_GEOMETRY,
    GAS_SPRING_UNUSED_TABLES,
    INPUT_KINDS,
    INPUT_SCHEMA,
    MAX_SAMPLES,
    OPTIONAL_TABLES,
    REQ,
    SCHEMA,
    Key,
    bound_error,
    rule_errors,
)
from .tables import read_input_table, read_position_table


@dataclass
class Config:
    """A loaded config: the static model, the parameter pytree, the solver settings, the
    `[uncertainty]` table and the raw TOML (for writing a fitted copy)."""

    model: Accumulator | GasSpring  # GasSpring for a position input (docs/model.md)
    params: P.Parameters
    settings: Settings
    uncertainty: dict = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    path: Path | None = None

    def require_active(self, key: str, origin: str) -> None:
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
    "initial.gas_pressure": "initial.gas_pressure is not set in the config",
    "friction": "a position input has no piston dynamics",
    "fluid": "a position input has no fluid side",
    "stops": "a position input has no piston dynamics",
    "geometry.gas_dead_volume": "a position input does not use it",
    "geometry.fluid_dead_volume": "a position input has no fluid side",
    "geometry.piston_mass": "a position input has no piston dynamics",
    "geometry.inclination": "a position input has no piston dynamics",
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
    if p.initial.gas_pressure is not None:
        sets = "initial.gas_pressure sets the charge"
        off.update({f"gas.{n}": sets for n in ("precharge_pressure", "precharge_temperature")})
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
    shape = kind if kind in ("csv", "position") else kind.split("_")[1]
    rest = {k: v for k, v in table.items() if k != "kind"}
    values = _table({"input": rest}, "input", INPUT_SCHEMA[shape])
    f = lambda k: jnp.asarray(values[k], float)  # noqa: E731
    if shape == "sine":
        quantity = "flow" if kind.startswith("flow") else "pressure"
        return Sine(
            amplitude=f("amplitude"),
            frequency=f("frequency"),
            offset=f("offset"),
            quantity=quantity,
        )
    if shape == "step":
        quantity = "flow" if kind.startswith("flow") else "pressure"
        return Step(initial=f("initial"), final=f("final"), time=f("time"), quantity=quantity)
    if shape == "position":
        data = read_position_table((base_dir / values["file"]).resolve())
        amb = jnp.asarray(data["T_amb"]) if "T_amb" in data else None
        return Position(t=jnp.asarray(data["t"]), x=jnp.asarray(data["x"]), ambient=amb)
    path = (base_dir / values["path"]).resolve()
    data, quantity = read_input_table(path)
    value = data["q"] if quantity == "flow" else data["p_line"]
    amb = jnp.asarray(data["T_amb"]) if "T_amb" in data else None
    return Table(t=jnp.asarray(data["t"]), value=jnp.asarray(value), ambient=amb, quantity=quantity)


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


def from_dict(raw: dict, base_dir: Path = Path("."), path: Path | None = None) -> Config:
    """Build a `Config` from parsed TOML (`raw`); file paths are relative to `base_dir`."""
    require_float64("jaxacc.load_config")
    known = set(SCHEMA) | {"input"} | set(OPTIONAL_TABLES)
    for name in raw:
        if name not in known:
            raise ConfigError(f"[{name}]: unknown table (known: {', '.join(sorted(known))})")
    spring = isinstance(raw.get("input"), dict) and raw["input"].get("kind") == "position"
    t = {}
    for name, schema in SCHEMA.items():
        if name in EXTENSION_TABLES and name not in raw:
            t[name] = None  # off
        elif spring and name in GAS_SPRING_UNUSED_TABLES:
            t[name] = None  # no piston, friction, fluid or orifice: only the gas is solved
        elif spring and name == "geometry":
            opt = {
                k: dataclasses.replace(schema[k], default=None) for k in GAS_SPRING_UNUSED_GEOMETRY
            }
            t[name] = _table(raw, name, {**schema, **opt}) | dict.fromkeys(opt)
        else:
            t[name] = _table(raw, name, schema, required=name not in OPTIONAL_TABLES)
    if spring:
        _note_unused(raw)
    inp = _input(raw, base_dir)
    gas = t["gas"]
    charge_given = t["initial"]["gas_pressure"] is not None
    if charge_given and not spring:
        raise ConfigError('initial.gas_pressure: only for [input] kind = "position"')
    if spring and t["initial"]["position"] is not None:
        raise ConfigError("initial.position: a position input gives x(0) (its first row)")
    mass_given = gas["mass"] is not None
    pre = [gas["precharge_pressure"] is not None, gas["precharge_temperature"] is not None]
    if mass_given and any(pre):
        raise ConfigError("gas.mass: give either gas.mass or the precharge keys, not both")
    if charge_given and (mass_given or any(pre)):
        raise ConfigError(
            "initial.gas_pressure: give either it or the charge (gas.mass or the precharge keys)"
        )
    if not mass_given and not charge_given and not all(pre):
        missing = "gas.precharge_pressure" if not pre[0] else "gas.precharge_temperature"
        raise ConfigError(f"{missing}: missing required key (or give gas.mass)")
    if spring:
        assert isinstance(inp, Position)  # `spring` is the position input kind
        _check_volume(t["geometry"], inp, raw["input"]["file"])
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
    make = lambda cls, vals: cls(**{k: a(v) for k, v in vals.items()})  # noqa: E731
    block = lambda cls, vals: None if vals is None else make(cls, vals)  # noqa: E731
    gas_vals = {
        k: gas[k]
        for k in ("precharge_pressure", "precharge_temperature", "thermal_time_constant", "mass")
    }
    params = P.Parameters(
        geometry=make(Geometry, t["geometry"]),
        gas=make(Gas, gas_vals),
        friction=block(LuGre, t["friction"]),
        fluid=block(Fluid, t["fluid"]),
        orifice=block(Orifice, t["orifice"]),
        stops=block(EndStops, t["stops"]),
        ambient=make(Ambient, t["ambient"]),
        initial=make(P.Initial, t["initial"]),
        input=inp,
        wall=block(P.Wall, t["wall"]),
        leakage=block(P.Leakage, t["leakage"]),
    )
    if spring:
        model = GasSpring.for_parameters(eos, params)
    else:
        model = Accumulator.for_parameters(eos, params)
    settings = Settings(**sim)
    return Config(model, params, settings, _uncertainty(raw, model, params), raw, path)


def _note_unused(raw):
    """One line on stderr naming what a position input ignores, if the config gives any."""
    unused = [f"[{n}]" for n in GAS_SPRING_UNUSED_TABLES if n in raw]
    geometry = raw.get("geometry", {})
    unused += [f"geometry.{n}" for n in GAS_SPRING_UNUSED_GEOMETRY if n in geometry]
    if unused:
        print(
            f'jaxacc: note: input.kind = "position" solves the gas side only; ignored: '
            f"{', '.join(unused)}",
            file=sys.stderr,
        )


def _check_volume(geometry, inp: Position, file):
    """Refuse a position table that drives the gas volume V_g0 - A x to zero or below."""
    values = {k: None if v is None else jnp.asarray(v) for k, v in geometry.items()}
    g = Geometry(**values)  # pyright: ignore[reportArgumentType] (absent keys are None)
    x_max = float(jnp.max(inp.x))
    if not float(g.gas_volume_at(x_max)) > 0.0:
        raise ConfigError(
            f"input.file {file}: x reaches {x_max:g} m, where the gas volume geometry.gas_volume"
            f" - A x = {float(g.gas_volume_at(x_max)):g} m^3 is not positive"
        )


def load(path: str | os.PathLike[str]) -> Config:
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
