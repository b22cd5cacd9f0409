"""Sizing an accumulator for a duty (`jaxacc size`, docs/model.md), and a precharge converted
between temperatures with the real-gas equation of state (`jaxacc precharge`).

**The duty.** Charged slowly to `p_max` (the gas at the ambient temperature T, the piston at rest
in force balance: p_hyd = p_max), the accumulator must deliver `volume` of oil at the constant
flow `volume / time` while the port pressure p_hyd stays at or above `p_min`, at every
temperature T of the range. The gas mass is fixed at the fill: the precharge `p0` at
`gas.precharge_temperature` in the gas volume V_g0 (docs/model.md). Each candidate is one run of
the config's own model (its equation of state, heat exchange with tau, friction, fluid
compressibility, end stops) from that charged state, and what it *delivers* is the volume out
when p_hyd first falls below `p_min` (linear between saved samples), so the duty holds exactly
when `delivered >= volume` at every T. The discharge runs on past the duty's time (`HORIZON`
times it) so that what an over-sized accumulator delivers is measured too (a lower bound, flagged,
when even that horizon does not exhaust it).

**The candidates.** The other geometry scales with V_g0 as a geometrically similar accumulator
(`SCALING`: diameter with the cube root, dead volumes and piston mass with the volume); friction
forces, tau and the fluid are held at the config's values (the report says so). Without a
precharge given, the precharge is chosen by the textbook rule at the hottest temperature of the
range, converted to the fill temperature with the real-gas EOS: p0(T_max) = 0.9 p_min (the
highest precharge that still keeps the piston off its oil-side stop at p_min with a margin;
delivered volume grows with the precharge up to there).

**Why bisection, not gradients.** What is asked is the smallest V_g0 for which a first-passage
event (p_hyd reaching p_min) comes after the duty, at the worst of several temperatures: a
maximum over temperatures of an event time, with end-stop hits and failed runs on the way, is
not smooth, and a gradient step proves nothing about the size it lands on. A bracket does: every
round simulates `candidates` sizes at every temperature in one batch (`jaxacc.studies.batch`,
one compiled program for all rounds), keeps the largest failing and the smallest passing size,
and stops when they are `rtol` apart. The answer is the smallest size that *was simulated* and
holds the duty, never an interpolation. With 8 candidates a round shrinks the bracket 9x: three
or four rounds from the textbook bracket reach 0.1 %.

**The textbook alternatives** (what a manufacturer's calculator would choose, ideal gas, the
precharge 0.9 p_min at the fill temperature unless `--precharge` is given):
isothermal, V0 = dV / [p0/p1 - p0/p2]; adiabatic (slow charge, adiabatic discharge, n = 1.4),
V0 = dV / [(p0/p2) ((p2/p1)^(1/n) - 1)]; polytropic, the catalogue formula
V0 = dV / [(p0/p1)^(1/n) - (p0/p2)^(1/n)] with n by the rule of thumb on the discharge time (1.4
up to 1 min, 1.0 from 3 min, linear between). Each is simulated with the model like a candidate:
`delivered_by_model` says how much of the duty it really delivers, and at which temperature it
fails.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError
from ..io.config import from_dict
from ..physics import parameters
from ..physics.gas import specific_volume
from ..physics.piston import G
from ..solve import Status
from .batch import Batch

# dotted key -> exponent of the volume ratio V_g0 / V_g0(config): a geometrically similar vessel
SCALING = {
    "geometry.gas_volume": 1.0,
    "geometry.piston_diameter": 1.0 / 3.0,
    "geometry.gas_dead_volume": 1.0,
    "geometry.fluid_dead_volume": 1.0,
    "geometry.piston_mass": 1.0,
}
STATE_KEYS = ("gas.precharge_pressure", "initial.position", "initial.gas_temperature")
KEYS = (*SCALING, *STATE_KEYS, "ambient.temperature")
HORIZON = 2.5  # the discharge runs this many duty times (what an over-sized choice delivers)
SAMPLES = 600  # saved samples over the horizon: the first passage is interpolated between them
PRECHARGE_RULE = 0.9  # precharge = 0.9 p_min (at the hottest temperature)
GAMMA = 1.4  # the textbook adiabatic exponent of nitrogen


@dataclass(frozen=True)
class Duty:
    """What the accumulator must do: deliver `volume` [m^3] within `time` [s] between `p_max`
    and `p_min` [Pa], at each of `temperatures` [K]; `precharge` [Pa] at the fill temperature, or
    None (chosen by the 0.9 p_min rule at the hottest temperature)."""

    p_min: float
    p_max: float
    volume: float
    time: float
    temperatures: tuple
    precharge: float | None = None

    def __post_init__(self):
        checks = (
            ("--p-min", self.p_min > 0, "must be > 0"),
            ("--p-max", self.p_max > self.p_min, f"must be > --p-min ({self.p_min:g} Pa)"),
            ("--volume", self.volume > 0, "must be > 0"),
            ("--time", self.time > 0, "must be > 0"),
            ("--temperature", all(t > 0 for t in self.temperatures), "must be > 0 K"),
        )
        for name, ok, why in checks:
            if not ok:
                raise ConfigError(f"{name}: {why}")
        if self.precharge is not None and not 0 < self.precharge < self.p_max:
            raise ConfigError(f"--precharge: must be in (0, --p-max), got {self.precharge:g} Pa")

    @property
    def flow(self):
        """The discharge flow [m^3/s] (positive out of the accumulator)."""
        return self.volume / self.time


@eqx.filter_jit
def _convert(eos, pressure, t_from, t_to):
    nu = jax.vmap(lambda p, t: specific_volume(eos, t, p))(pressure, t_from)
    return jax.vmap(eos.pressure)(t_to, nu)


@eqx.filter_jit
def _volumes(eos, temperature, pressure):
    return jax.vmap(lambda t, p: specific_volume(eos, t, p))(temperature, pressure)


def _vector(f, eos, *args):
    a = np.broadcast_arrays(*(np.asarray(x, float) for x in args))
    out = f(eos, *(jnp.asarray(x.ravel()) for x in a))
    return np.asarray(out).reshape(a[0].shape)


def convert_precharge(eos, pressure, t_from, t_to):
    """The pressure [Pa] at `t_to` [K] of the gas whose pressure at `t_from` [K] is `pressure`,
    same mass in the same volume (a precharge read at one temperature, expected at another):
    p(t_to, nu) with nu from `eos.pressure(t_from, nu) = pressure`. Broadcasts."""
    return _vector(_convert, eos, pressure, t_from, t_to)


def specific_volumes(eos, temperature, pressure):
    """nu(T, p) [m^3/kg] of `eos`, broadcast over the arguments."""
    return _vector(_volumes, eos, temperature, pressure)


def rule_of_thumb_exponent(time):
    """The catalogue's polytropic exponent for a discharge of `time` [s]: 1.4 (adiabatic) up to
    1 min, 1.0 (isothermal) from 3 min, linear between."""
    return float(np.interp(time, [60.0, 180.0], [GAMMA, 1.0]))


def polytropic_gas_volume(volume, p0, p1, p2, n):
    """The catalogue formula solved for V0: dV = V0 [(p0/p1)^(1/n) - (p0/p2)^(1/n)]."""
    return volume / ((p0 / p1) ** (1 / n) - (p0 / p2) ** (1 / n))


def slow_charge_gas_volume(volume, p0, p1, p2, n):
    """V0 for an isothermal (slow) charge to p2 and a polytropic discharge to p1, ideal gas:
    dV = V0 (p0/p2) [(p2/p1)^(1/n) - 1] (n = 1: the isothermal answer)."""
    return volume / ((p0 / p2) * ((p2 / p1) ** (1 / n) - 1.0))


def textbook(duty: Duty, precharge):
    """`{name: {"gas_volume", "precharge_pressure", "n", "formula"}}` of the three textbook
    sizings (module docstring) for the precharge `precharge` [Pa]."""
    p1, p2, dv = duty.p_min, duty.p_max, duty.volume
    n = rule_of_thumb_exponent(duty.time)
    return {
        "isothermal": dict(
            gas_volume=slow_charge_gas_volume(dv, precharge, p1, p2, 1.0),
            n=1.0,
            formula="dV = V0 (p0/p1 - p0/p2)",
        ),
        "adiabatic": dict(
            gas_volume=slow_charge_gas_volume(dv, precharge, p1, p2, GAMMA),
            n=GAMMA,
            formula="dV = V0 (p0/p2) ((p2/p1)^(1/n) - 1), isothermal charge, adiabatic discharge",
        ),
        "polytropic": dict(
            gas_volume=polytropic_gas_volume(dv, precharge, p1, p2, n),
            n=n,
            formula="dV = V0 ((p0/p1)^(1/n) - (p0/p2)^(1/n)), n by discharge time",
        ),
    }


def _base_raw(cfg, eos):
    """The config's raw tables with the gas charge as precharge keys (a `gas.mass` is converted
    at the ambient temperature) and without `[uncertainty]`."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in cfg.raw.items()}
    raw.pop("uncertainty", None)
    gas = raw.setdefault("gas", {})
    if "mass" in gas:
        p = cfg.params
        t = float(p.ambient.temperature)
        nu = float(p.geometry.gas_volume) / float(gas.pop("mass"))
        gas["precharge_pressure"] = float(eos.pressure(jnp.asarray(t), jnp.asarray(nu)))
        gas["precharge_temperature"] = t
    return raw


@dataclass
class Evaluation:
    """Candidates `gas_volumes[k]` at `temperatures[j]`: `delivered[k, j]` [m^3], `cause[k][j]`
    ("" when p_hyd fell below p_min; else why the run says less), `p_hyd[k, j, n_t]` and
    `precharge[k]` [Pa at the fill temperature]."""

    gas_volumes: np.ndarray
    precharge: np.ndarray
    temperatures: tuple
    delivered: np.ndarray
    cause: list
    p_hyd: np.ndarray
    ts: np.ndarray
    flow: float

    def holds(self, volume):
        """Per candidate: does it deliver `volume` at every temperature?"""
        return np.all(self.delivered >= volume, axis=1)

    def worst(self, k):
        """Index of the temperature at which candidate `k` delivers least."""
        return int(np.argmin(self.delivered[k]))


@dataclass
class Sizer:
    """The duty's simulations for one config: `evaluate(gas_volumes, precharges)` runs every
    candidate at every temperature of the duty in one batch (one compile per process)."""

    cfg: object
    duty: Duty
    block: int = 8
    runs: int = field(default=0, init=False)

    def __post_init__(self):
        cfg, duty = self.cfg, self.duty
        self.eos = cfg.model.eos
        raw = _base_raw(cfg, self.eos)
        self.fill_temperature = float(raw["gas"]["precharge_temperature"])
        self.config_precharge = float(raw["gas"]["precharge_pressure"])
        horizon = HORIZON * duty.time
        raw["initial"] = {"position": 0.0, "gas_temperature": duty.temperatures[0]}
        raw["input"] = {
            "kind": "flow_sine",
            "amplitude": 0.0,
            "frequency": 1.0 / horizon,
            "offset": -duty.flow,
        }
        sim = dict(raw.get("simulation", {}))
        sim.update(duration=horizon, sample_rate=SAMPLES / horizon)
        raw["simulation"] = sim
        self.raw = raw
        base = Path(cfg.path).parent if cfg.path is not None else Path(".")
        self.duty_cfg = from_dict(raw, base, cfg.path)
        p = self.duty_cfg.params
        self.reference = {k: float(parameters.get(p, k)) for k in SCALING}
        self.inclination = float(p.geometry.inclination)
        self.batch = Batch(
            self.duty_cfg.model,
            p,
            self.duty_cfg.settings,
            KEYS,
            block=self.block,
            chunk=self.block * 8,
            trajectories=("p_hyd",),
        )

    def geometry(self, gas_volume):
        """`{dotted key: value}` of the geometry scaled to `gas_volume` [m^3]."""
        s = gas_volume / self.reference["geometry.gas_volume"]
        return {k: self.reference[k] * s**e for k, e in SCALING.items()}

    def charged(self, gas_volume, precharge, temperature):
        """`(initial.position [m], weight pressure [Pa])` of the accumulator of `gas_volume`
        [m^3] and `precharge` [Pa at the fill temperature], charged slowly to p_max at
        `temperature` [K] (arrays broadcast). A negative position means the precharge at that
        temperature is above p_max: the accumulator takes no oil."""
        geo = self.geometry(np.asarray(gas_volume, float))
        area = math.pi * geo["geometry.piston_diameter"] ** 2 / 4
        weight = geo["geometry.piston_mass"] * G * math.sin(self.inclination) / area
        nu_fill = specific_volumes(self.eos, self.fill_temperature, precharge)
        nu_max = specific_volumes(self.eos, temperature, self.duty.p_max - weight)
        mass = gas_volume / nu_fill
        return (gas_volume - mass * nu_max) / area, weight

    def design_precharge(self):
        """The precharge [Pa at the fill temperature]: `duty.precharge` if given, else the one
        that is `PRECHARGE_RULE` p_min at the hottest temperature of the duty."""
        if self.duty.precharge is not None:
            return self.duty.precharge
        t_hot = max(self.duty.temperatures)
        return float(
            convert_precharge(
                self.eos, PRECHARGE_RULE * self.duty.p_min, t_hot, self.fill_temperature
            )
        )

    def rows(self, gas_volumes, precharges):
        """Batch rows (`KEYS`) of every candidate at every temperature (temperature fastest)."""
        temps = np.asarray(self.duty.temperatures, float)
        v = np.repeat(np.asarray(gas_volumes, float), len(temps))
        p0 = np.repeat(np.asarray(precharges, float), len(temps))
        t = np.tile(temps, len(gas_volumes))
        x0, _ = self.charged(v, p0, t)
        geo = self.geometry(v)
        return np.column_stack([*(geo[k] for k in SCALING), p0, x0, t, t])

    def evaluate(self, gas_volumes, precharges):
        """Simulate the candidates (module docstring) -> `Evaluation`."""
        gas_volumes = np.atleast_1d(np.asarray(gas_volumes, float))
        precharges = np.broadcast_to(np.asarray(precharges, float), gas_volumes.shape)
        rows = self.rows(gas_volumes, precharges)
        res = self.batch.run(rows)
        self.runs += len(rows)
        reasons = self.batch.invalid(rows)
        ts = self.duty_cfg.settings.sample_times
        n, nt = len(gas_volumes), len(self.duty.temperatures)
        delivered = np.zeros(n * nt)
        causes = []
        for i in range(n * nt):
            t_out, why = first_passage(ts, res["traj"]["p_hyd"][i], self.duty.p_min)
            status = Status(int(res["status"][i]))
            if status == Status.INVALID:
                why = reasons[i] or status.message
                if rows[i, KEYS.index("initial.position")] < 0:
                    why = "the precharge at this temperature is above p_max: takes no oil"
                t_out = 0.0
            elif why == "failed":
                why = f"{status.message} before p_hyd reached p_min"
            delivered[i] = self.duty.flow * t_out
            causes.append(why)
        return Evaluation(
            gas_volumes=gas_volumes,
            precharge=np.asarray(precharges, float),
            temperatures=tuple(self.duty.temperatures),
            delivered=delivered.reshape(n, nt),
            cause=[causes[k * nt : (k + 1) * nt] for k in range(n)],
            p_hyd=res["traj"]["p_hyd"].reshape(n, nt, -1),
            ts=ts,
            flow=self.duty.flow,
        )


def first_passage(ts, p, p_min):
    """`(t, cause)`: when the series `p` first falls below `p_min` (linear between samples;
    cause ""), else the last time it is known: the end of the horizon (cause "horizon": a lower
    bound) or the last finite sample of a failed run (cause "failed")."""
    p = np.asarray(p, float)
    bad = ~np.isfinite(p)
    below = p < p_min
    hit = below | bad
    if not hit.any():
        return float(ts[-1]), "horizon"
    k = int(np.argmax(hit))
    if k == 0:
        return 0.0, "" if below[0] else "failed"
    if bad[k]:
        return float(ts[k - 1]), "failed"
    f = (p[k - 1] - p_min) / (p[k - 1] - p[k])
    return float(ts[k - 1] + f * (ts[k] - ts[k - 1])), ""


def search(sizer: Sizer, precharge, start, rtol=1e-3, candidates=8, max_rounds=8):
    """The smallest simulated gas volume that holds the duty, bracketed to `rtol`: rounds of
    `candidates` sizes, geometric between the bracket's ends (module docstring), from `start =
    (lo, hi)`, widened by 4x while it does not bracket. Returns `(gas_volume, evaluation of the
    chosen size, rounds: [(lo, hi)], the largest failing size)`."""
    lo, hi = start
    passing, failing = None, None  # (volume, evaluation row)
    rounds = []
    for _ in range(max_rounds):
        if passing is not None and failing is not None:
            a, b = failing[0], passing[0]
            if b / a - 1 <= rtol:
                break
            vols = a * (b / a) ** (np.arange(1, candidates + 1) / (candidates + 1))
        else:
            vols = lo * (hi / lo) ** (np.arange(candidates) / (candidates - 1))
        ev = sizer.evaluate(vols, precharge)
        ok = ev.holds(sizer.duty.volume)
        if ok.any():
            k = int(np.argmax(ok))
            if passing is None or vols[k] < passing[0]:
                passing = (vols[k], ev, k)
        below = np.nonzero(~ok & (vols < (passing[0] if passing else np.inf)))[0]
        if len(below):
            k = int(below[-1])
            if failing is None or vols[k] > failing[0]:
                failing = (vols[k], ev, k)
        rounds.append((float(vols.min()), float(vols.max())))
        physical = [c == "" or c == "horizon" for row in ev.cause for c in row]
        if passing is None and not any(physical):
            raise SizingError(f"no run of the duty reached p_min: {_why(ev, len(vols) - 1)}")
        if passing is None:
            lo, hi = hi, hi * 4.0
        elif failing is None:
            lo, hi = lo / 4.0, lo
    else:
        if passing is None:
            raise SizingError(
                f"no gas volume up to {hi:.4g} m^3 holds the duty: "
                f"{_why(failing[1], failing[2]) if failing else 'every run failed'}"
            )
    return passing, failing, rounds


def _why(ev, k):
    j = ev.worst(k)
    c = ev.cause[k][j]
    return c or f"p_hyd falls below p_min after {ev.delivered[k, j] * 1e3:.4g} L"


class SizingError(Exception):
    """No accumulator of the config's family holds the duty (a failed run: exit 1)."""


@dataclass
class Sized:
    """What `size` found: `result` (sizing.json), the `Sizer`, the chosen candidate's
    evaluation (`chosen`, row `k`) and the alternatives' (`alternatives`, one row each)."""

    result: dict
    sizer: Sizer
    chosen: Evaluation
    k: int
    alternatives: Evaluation


def size(cfg, duty: Duty, rtol=1e-3, candidates=8) -> Sized:
    """Size the config's accumulator for `duty` (module docstring): `Sized`, whose `result` is
    the dict of sizing.json (docs/model.md)."""
    sizer = Sizer(cfg, duty)
    p0 = sizer.design_precharge()
    t_hot = max(duty.temperatures)
    hot = float(convert_precharge(sizer.eos, p0, sizer.fill_temperature, t_hot))
    if hot >= duty.p_max:
        raise ConfigError(
            f"--precharge: {p0:g} Pa at {sizer.fill_temperature:g} K is {hot:g} Pa at {t_hot:g} K,"
            f" not below --p-max: the accumulator would take no oil"
        )
    books = textbook(duty, duty.precharge or PRECHARGE_RULE * duty.p_min)
    guesses = [b["gas_volume"] for b in books.values()]
    (v, ev, k), failing, rounds = search(
        sizer, p0, (0.5 * min(guesses), 2.0 * max(guesses)), rtol=rtol, candidates=candidates
    )
    alt = sizer.evaluate(guesses, [duty.precharge or PRECHARGE_RULE * duty.p_min] * 3)
    result = dict(
        gas_volume=float(v),
        precharge_pressure=float(p0),
        precharge_temperature=sizer.fill_temperature,
        delivered=float(ev.delivered[k].min()),
        limiting_temperature=float(ev.temperatures[ev.worst(k)]),
        per_temperature=_per_temperature(ev, k, duty),
        geometry={key: float(x) for key, x in sizer.geometry(v).items()},
        bracket=[float(failing[0]) if failing else None, float(v)],
        rtol=rtol,
        rounds=len(rounds),
        simulations=sizer.runs,
        duty=dict(
            p_min=duty.p_min,
            p_max=duty.p_max,
            volume=duty.volume,
            time=duty.time,
            flow=duty.flow,
            temperatures=list(duty.temperatures),
            precharge_given=duty.precharge is not None,
            precharge_rule=None if duty.precharge else f"{PRECHARGE_RULE} p_min at {t_hot:g} K",
        ),
        alternatives={},
        notes=[
            "other geometry scaled as a geometrically similar vessel (diameter ~ V^(1/3), dead "
            "volumes and piston mass ~ V); friction forces, thermal_time_constant and the fluid "
            "held at the config's values",
            "delivered: oil out at the duty's flow until p_hyd first falls below p_min",
        ],
    )
    for i, (name, book) in enumerate(books.items()):
        result["alternatives"][name] = dict(
            gas_volume=float(book["gas_volume"]),
            precharge_pressure=float(alt.precharge[i]),
            n=book["n"],
            formula=book["formula"],
            delivered_by_model=float(alt.delivered[i].min()),
            holds=bool(alt.holds(duty.volume)[i]),
            error=float(book["gas_volume"] / v - 1.0),
            per_temperature=_per_temperature(alt, i, duty),
        )
    return Sized(result, sizer, ev, k, alt)


def _per_temperature(ev, k, duty):
    out = []
    for j, t in enumerate(ev.temperatures):
        d = float(ev.delivered[k, j])
        cause = ev.cause[k][j]
        out.append(
            dict(
                temperature=float(t),
                delivered=d,
                holds=bool(d >= duty.volume),
                lower_bound=cause == "horizon",
                cause=cause or "p_hyd reached p_min",
            )
        )
    return out


def sized_config(sizer: Sizer, result):
    """Raw TOML tables of the chosen accumulator running the duty at its limiting temperature:
    charged to p_max, then the constant discharge for the duty's time (for `jaxacc simulate`)."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in sizer.raw.items()}
    t = result["limiting_temperature"]
    v, p0 = result["gas_volume"], result["precharge_pressure"]
    for key, value in result["geometry"].items():
        raw["geometry"][key.split(".")[1]] = value
    raw["gas"]["precharge_pressure"] = p0
    x0, _ = sizer.charged(v, p0, t)
    raw["initial"] = {"position": float(x0), "gas_temperature": t}
    raw["ambient"] = {"temperature": t}
    duty = sizer.duty
    raw["input"] = dict(sizer.raw["input"], frequency=1.0 / duty.time)
    raw["simulation"] = dict(
        sizer.raw["simulation"], duration=duty.time, sample_rate=min(SAMPLES, 1e5) / duty.time
    )
    return raw


def temperatures(temperature=None, t_min=None, t_max=None, default=None):
    """The duty's temperatures [K]: one, or a range's ends and its middle (the delivered volume
    is checked at each), or `default` (the config's ambient temperature)."""
    if temperature is not None:
        if t_min is not None or t_max is not None:
            raise ConfigError("--temperature: give it or --t-min and --t-max, not both")
        return (float(temperature),)
    if t_min is not None or t_max is not None:
        if t_min is None or t_max is None:
            raise ConfigError("--t-min and --t-max: give both (or --temperature)")
        if not t_min <= t_max:
            raise ConfigError(f"--t-min ({t_min:g} K) must be <= --t-max ({t_max:g} K)")
        if t_min == t_max:
            return (float(t_min),)
        return (float(t_min), 0.5 * (t_min + t_max), float(t_max))
    return (float(default),)


def curves(sized: Sized):
    """Characteristic curves for `plots.sizing`: the chosen size at each temperature, and each
    alternative at its limiting temperature."""
    ev, alt = sized.chosen, sized.alternatives
    vol = ev.flow * ev.ts
    out = [
        (f"chosen {ev.gas_volumes[sized.k] * 1e3:.4g} L at {t:g} K", vol, ev.p_hyd[sized.k, j], "-")
        for j, t in enumerate(ev.temperatures)
    ]
    for i, name in enumerate(sized.result["alternatives"]):
        j = alt.worst(i)
        label = f"{name} {alt.gas_volumes[i] * 1e3:.4g} L at {alt.temperatures[j]:g} K"
        out.append((label, vol, alt.p_hyd[i, j], "--"))
    return out


def table(result):
    """The stdout table of a sizing: the chosen size and each alternative, with what the model
    says it delivers (worst temperature) and where it fails."""
    d = result["duty"]
    need = d["volume"]
    lines = [
        f"duty: {need * 1e3:.4g} L in {d['time']:g} s from {d['p_max'] / 1e5:.4g} to "
        f"{d['p_min'] / 1e5:.4g} bar at {', '.join(f'{t:g}' for t in d['temperatures'])} K",
        f"{'sizing':<12}{'V0 [L]':>10}{'p0 [bar]':>10}{'delivers [L]':>14}{'of duty':>9}  verdict",
    ]
    rows = [("model", result, True)] + [(n, a, False) for n, a in result["alternatives"].items()]
    for name, r, chosen in rows:
        got = r["delivered"] if chosen else r["delivered_by_model"]
        per = r["per_temperature"]
        bad = [p for p in per if not p["holds"]]
        if not bad:
            verdict = "holds" if chosen else "holds (over-sized)"
        else:
            worst = min(bad, key=lambda p: p["delivered"])
            verdict = (
                f"fails at {worst['temperature']:g} K: {worst['cause']} after "
                f"{worst['delivered'] * 1e3:.4g} L"
            )
        bound = ">=" if any(p["lower_bound"] for p in per if p["delivered"] == got) else "  "
        lines.append(
            f"{name:<12}{r['gas_volume'] * 1e3:>10.4g}{r['precharge_pressure'] / 1e5:>10.4g}"
            f"{bound:>4}{got * 1e3:>10.4g}{got / need:>9.0%}  {verdict}"
        )
    m = result.get("margin")
    if m and m.get("samples"):
        est = m["gas_volume_p95_estimate"]
        lines.append(
            f"Monte Carlo over {', '.join(m['keys'])} ({m['samples']} samples): holds in "
            f"{m['holds_fraction']:.0%}, 5 % quantile delivers {m['delivered_p05'] * 1e3:.4g} L; "
            f"~{est * 1e3 if est else float('nan'):.4g} L for 95 % (scaled estimate, not simulated)"
        )
    lines.append(
        f"precharge at {result['precharge_temperature']:g} K; bracket "
        f"{result['bracket'][0] * 1e3 if result['bracket'][0] else float('nan'):.5g}.."
        f"{result['bracket'][1] * 1e3:.5g} L after {result['rounds']} rounds, "
        f"{result['simulations']} simulations"
    )
    return "\n".join(lines)


def write(out, sized: Sized, title=""):
    """DIR/sizing.json, DIR/sized.toml, DIR/sizing.png; returns the paths."""
    from ..io import plots
    from ..io.report import write_json
    from ..io.toml_text import dumps_toml

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "sizing.json", out / "sized.toml", out / "sizing.png"]
    write_json(paths[0], sized.result)
    header = (
        "# Written by `jaxacc size`: the chosen accumulator charged to p_max at its limiting\n"
        "# temperature, then the duty's constant discharge (run it with `jaxacc simulate`).\n"
    )
    paths[1].write_text(header + dumps_toml(sized_config(sized.sizer, sized.result)))
    plots.sizing(paths[2], sized.sizer.duty, curves(sized), title=title)
    return paths


def precharge_table(cfg, targets, pressure=None, at=None):
    """A precharge at other temperatures, same gas mass in the same volume (a service check:
    the precharge read at the workshop's temperature against the fill's). `pressure` [Pa] at
    `at` [K] default to the config's `gas.precharge_pressure` and `gas.precharge_temperature`.
    Returns `{"pressure", "temperature", "eos", "rows": [{"temperature", "pressure" (the
    config's EOS), "ideal_gas" (p T / T_at), "difference" (relative)}]}`."""
    gas = cfg.params.gas
    if pressure is None:
        if gas.precharge_pressure is None:
            raise ConfigError("--pressure: the config gives gas.mass, not a precharge pressure")
        pressure = float(gas.precharge_pressure)
    if at is None:
        if gas.precharge_temperature is None:
            raise ConfigError("--at: the config gives no gas.precharge_temperature")
        at = float(gas.precharge_temperature)
    for name, v in (("--pressure", pressure), ("--at", at), *(("--to", t) for t in targets)):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{name}: must be a positive number, got {v:g}")
    targets = np.asarray(targets, float)
    real = convert_precharge(cfg.model.eos, pressure, at, targets)
    if not np.all(np.isfinite(real)):
        raise ConfigError("--pressure: the config's EOS has no gas state at this pressure")
    ideal = pressure * targets / at
    rows = [
        dict(
            temperature=float(t), pressure=float(p), ideal_gas=float(i), difference=float(p / i - 1)
        )
        for t, p, i in zip(targets, real, ideal, strict=True)
    ]
    eos = type(cfg.model.eos).__name__
    return dict(pressure=float(pressure), temperature=float(at), eos=eos, rows=rows)


def precharge_text(table):
    """The stdout table of `precharge_table` (bar and degrees Celsius beside SI)."""
    lines = [
        f"precharge {table['pressure'] / 1e5:.5g} bar at {table['temperature']:g} K "
        f"({table['temperature'] - 273.15:.4g} degC), same gas mass and volume ({table['eos']}):",
        f"{'T [K]':>9}{'T [degC]':>10}{'p [bar]':>11}{'p [Pa]':>14}{'ideal gas [bar]':>17}"
        f"{'real/ideal':>12}",
    ]
    for r in table["rows"]:
        t = r["temperature"]
        lines.append(
            f"{t:>9.2f}{t - 273.15:>10.2f}{r['pressure'] / 1e5:>11.5g}"
            f"{r['pressure']:>14.6g}{r['ideal_gas'] / 1e5:>17.5g}{r['difference']:>+12.2%}"
        )
    return "\n".join(lines)


def margin(sized: Sized, samples, seed=0):
    """Monte Carlo margin of the chosen size over the config's `[uncertainty]` table: `samples`
    draws (`jaxacc.studies.sampling`, around the config's values), each applied to the sized
    accumulator as the same *relative* deviation (a 2 % precharge spread stays 2 %), each run
    through the duty at every temperature. Keys the duty sets itself (the temperatures, the
    initial state, the input) or that have no effect in it are left out, by name. Returns
    `{"samples", "seed", "keys", "left_out", "holds_fraction", "delivered_p05",
    "delivered_median", "gas_volume_p95_estimate"}`; the last is the chosen size scaled by
    volume / delivered_p05 (delivery is close to proportional to the size): an estimate, not a
    simulated size."""
    from ..io.config import inactive_keys
    from . import sampling

    sizer, res = sized.sizer, sized.result
    cfg = sizer.cfg
    duty_cfg = sizer.duty_cfg
    off = inactive_keys(duty_cfg.model, duty_cfg.params)
    fixed = {"initial.position", "initial.gas_temperature", "ambient.temperature"}
    fixed |= {k for k in cfg.uncertainty if k in off}
    fixed |= {k for k in cfg.uncertainty if k.startswith(("input.", "initial.", "ambient."))}
    keys = [k for k in cfg.uncertainty if k not in fixed]
    left_out = sorted(set(cfg.uncertainty) - set(keys))
    if not keys:
        return dict(samples=0, seed=seed, keys=[], left_out=left_out)
    draw_keys, draws = sampling.sample(
        cfg.params, {k: cfg.uncertainty[k] for k in keys}, samples, seed
    )
    nominal = np.array([float(parameters.get(cfg.params, k)) for k in draw_keys])
    rel = draws / nominal
    v, p0 = res["gas_volume"], res["precharge_pressure"]
    base = sizer.rows([v], [p0])  # one row per temperature
    temps = np.asarray(sizer.duty.temperatures, float)
    rows = np.repeat(base, samples, axis=0).reshape(len(temps), samples, -1)
    rows = np.transpose(rows, (1, 0, 2)).reshape(samples * len(temps), -1)  # temperature fastest
    extra = [k for k in draw_keys if k not in KEYS]
    sized_values = {k: float(parameters.get(duty_cfg.params, k)) for k in extra}
    cols = np.zeros((len(rows), len(extra)))
    for j, k in enumerate(draw_keys):
        r = np.repeat(rel[:, j], len(temps))
        if k in KEYS:
            rows[:, KEYS.index(k)] *= r
        else:
            cols[:, extra.index(k)] = sized_values[k] * r
    # a drawn precharge or geometry changes the charged position
    vol = rows[:, KEYS.index("geometry.gas_volume")]
    pre = rows[:, KEYS.index("gas.precharge_pressure")]
    t = rows[:, KEYS.index("ambient.temperature")]
    rows[:, KEYS.index("initial.position")] = sizer.charged(vol, pre, t)[0]
    batch = Batch(
        duty_cfg.model,
        duty_cfg.params,
        duty_cfg.settings,
        (*KEYS, *extra),
        block=sizer.block,
        chunk=sizer.block * 8,
        trajectories=("p_hyd",),
    )
    out = batch.run(np.column_stack([rows, cols]))
    ts = duty_cfg.settings.sample_times
    delivered = np.array(
        [sizer.duty.flow * first_passage(ts, p, sizer.duty.p_min)[0] for p in out["traj"]["p_hyd"]]
    ).reshape(samples, len(temps))
    worst = delivered.min(axis=1)
    p05 = float(np.quantile(worst, 0.05))
    return dict(
        samples=int(samples),
        seed=int(seed),
        keys=list(draw_keys),
        left_out=left_out,
        holds_fraction=float(np.mean(worst >= sizer.duty.volume)),
        delivered_p05=p05,
        delivered_median=float(np.median(worst)),
        gas_volume_p95_estimate=float(v * sizer.duty.volume / p05) if p05 > 0 else None,
    )
