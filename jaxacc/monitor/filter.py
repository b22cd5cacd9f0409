"""Condition monitoring (docs/monitor.md): track the gas mass, the seal friction and the thermal
time constant online from a measurement stream, and raise an alarm when the precharge is low.

Method (docs/monitor.md): an extended Kalman filter on the accumulator's state augmented with
slowly drifting parameters. The filter state, each entry scaled to order one, is

    x, v, z, T_gas, p_hyd, [T_wall], gas_mass      the model's states (/ `Accumulator` scales)
    leak                                           k (p_pre - p_out) / m_0 [1/s]: the relative
                                                   rate of gas loss at the precharge pressure
    log F_C, log F_S, log tau                      friction and thermal time constant

The gas mass is a state of the project's own vector field with the `[leakage]` extension on
(docs/model.md, extensions) and an unknown coefficient k that starts at zero, so a leak cools the
gas as
the physics says (the dm/dt term of dnu/dt) and a steady leak is tracked without lag; k, F_C,
F_S and tau are random walks. The transition over one sample interval integrates
`Accumulator` (paper eqs. 1-15, one copy of the physics) with diffrax's L-stable, stiffly
accurate ESDIRK Kvaerno3 at one fixed step, the input linear between the two samples exactly
as `fitting` and the rig tabulate it. At 50 Hz the piston-on-oil mode (~2 kHz) and the LuGre
bristles (~100 Hz at sliding speed) are far faster than the sampling: the L-stable step damps
them to their quasi-static values (force balance, Stribeck friction) within the interval
instead of resolving them, while the slow states (x, T_gas, gas_mass) keep the method's order.
The Jacobians of the transition and of the measurement come from `jax.jacfwd`; predict and
update are one compiled function.

A gas spring (a position input, `GasSpring`; streams t, x, p_gas and/or T_gas) runs the same
filter on the gas alone: the state is

    T_gas, [T_wall], gas_mass                     `GasSpring`'s states (/ its scales)
    leak, log tau                                 as above

the measured x is the input (linear between samples, as `inputs.Position` tabulates it), the
transition integrates `GasSpring` (eqs. 1-3) and the measurements are p_gas and/or T_gas. There
is no friction to track; the gas mass (a leak) and the thermal time constant are what such a
condition monitor follows. Its nominal gas mass is the config's charge.

The precharge equivalent is `eos.pressure(T_ref, V_g0 / m_gas)` with the config's EOS and
T_ref = `gas.precharge_temperature` (a gas spring charged by `initial.gas_pressure` or
`gas.mass` has none: `ambient.temperature`), its std by the delta method (`jax.grad`). A
quantity whose posterior std is still above `IDENTIFIED_RATIO` x its prior std is reported as
not estimable, by name and reason; the precharge alarm never fires on a precharge that is not
estimable.
"""

import dataclasses
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, DataError
from ..physics import parameters as P
from ..physics.accumulator import Accumulator, Derived
from ..physics.gas import gas_mass
from ..physics.gas_spring import GasSpring, is_gas_spring
from ..physics.inputs import Position, Table
from ..solve.implicit import FIXED_STEP_SOLVER, implicit_solver

MEASURABLE = ("p_gas", "p_hyd", "x")
SPRING_MEASURABLE = ("p_gas", "T_gas")  # a gas spring's measured outputs (x is its input)
AUGMENTED = ("leak", "log_coulomb", "log_static", "log_tau")  # parameters in the filter state
SPRING_AUGMENTED = ("leak", "log_tau")
# estimates reported (estimates.csv columns, with `_std`) and the filter state each rests on
ESTIMATES = {
    "gas_mass": "gas_mass",
    "precharge_equivalent": "gas_mass",
    "coulomb": "log_coulomb",
    "static": "log_static",
    "thermal_time_constant": "log_tau",
    "gas_mass_rate": "leak",
}
REPORTED = (*ESTIMATES, "T_gas", "x")  # in the order of `Monitor.update`'s packed output
SPRING_ESTIMATES = {k: ESTIMATES[k] for k in ESTIMATES if k not in ("coulomb", "static")}
SPRING_REPORTED = (*SPRING_ESTIMATES, "T_gas")
P_OUT = 101325.0  # [Pa] pressure outside the gas valve
IDENTIFIED_RATIO = 0.5  # posterior/prior std above which a quantity counts as not estimable


@dataclasses.dataclass(frozen=True)
class Tuning:
    """Prior uncertainty and drift (process noise) of the filter.

    Priors are 1 sigma at the start, relative (or in log) for the parameters; drifts are random-
    walk intensities per sqrt(second). `substeps` fixed implicit steps per sample interval.
    """

    mass_prior: float = 0.10  # relative std of the initial gas mass
    rate_prior: float = 1e-3  # [1/s] std of the initial relative leak rate
    friction_prior: float = 0.3  # std of log F_C, log F_S
    tau_prior: float = 0.5  # std of log tau
    temperature_prior: float = 2.0  # [K]
    position_prior: float = 0.1  # x std as a fraction of the stroke when x is not measured
    mass_drift: float = 2e-5  # relative gas mass per sqrt(s)
    rate_drift: float = 2e-6  # relative leak rate [1/s] per sqrt(s)
    friction_drift: float = 1e-2  # log friction per sqrt(s)
    tau_drift: float = 3e-3  # log tau per sqrt(s)
    state_noise: float = 1e-4  # scaled base states per sqrt(s): model and discretisation error
    input_error: float = 0.01  # relative error of a flow input: x is dead-reckoned from it
    substeps: int = 1


class FilterDivergence(RuntimeError):
    """The filter's prediction or update came out non-finite (Newton failure in the implicit
    step, or a stream far outside the model); the state before that sample is kept."""


def reference_temperature(params):
    """T_ref [K] of the precharge equivalent: `gas.precharge_temperature`, or for a config
    without one (a gas spring charged by its mass or initial pressure) `ambient.temperature`."""
    t = params.gas.precharge_temperature
    return params.ambient.temperature if t is None else t


def precharge_equivalent(eos, params, mass):
    """The precharge equivalent of the gas mass `mass` [kg] (docs/monitor.md): the pressure
    [Pa] that this gas would have at `geometry.gas_volume` and `reference_temperature`, with
    the config's equation of state `eos`."""
    return eos.pressure(reference_temperature(params), params.geometry.gas_volume / mass)


class Monitor:
    """Incremental condition monitor: `update(t, u, measurements, T_amb=None)` per sample.

    `cfg` is the nominal accumulator (a `jaxacc.Config`); `quantity` "flow" (input `q`) or
    "pressure" (input `p_line`); `channels` the measured outputs (subset of p_gas, p_hyd, x) and
    `noise` their 1-sigma sensor noise. For a gas spring (`cfg` with a position input),
    `quantity` is "position" (input `x`) and `channels` a subset of p_gas, T_gas. The first
    call initialises the filter at rest at the first measurement; each later call predicts
    over the interval since the previous sample and updates with the new measurements (NaN:
    that channel missing at this sample).
    """

    def __init__(self, cfg, channels, noise, quantity="flow", tuning=Tuning(), alarm=0.95):
        self.spring = spring = is_gas_spring(cfg.model)
        measurable = SPRING_MEASURABLE if spring else MEASURABLE
        unknown = [c for c in channels if c not in measurable]
        if unknown or not channels:
            raise DataError(
                f"monitor: measured channels must be among {measurable}, got {channels}"
            )
        if spring != (quantity == "position"):
            raise DataError(
                f"monitor: a {'gas spring' if spring else 'accumulator'} config cannot monitor a "
                f"stream whose input is {quantity!r}"
            )
        if quantity == "pressure" and cfg.params.orifice is None:
            raise ConfigError("a line-pressure input ('p_line') needs an [orifice] table")
        self.cfg, self.tuning, self.quantity = cfg, tuning, quantity
        self.augmented = SPRING_AUGMENTED if spring else AUGMENTED
        self.estimates = SPRING_ESTIMATES if spring else ESTIMATES
        self.reported = SPRING_REPORTED if spring else REPORTED
        self.channels = tuple(c for c in measurable if c in channels)
        self.noise = np.array([float(noise[c]) for c in self.channels])
        # the filter's model: the config's with the gas mass as a state (a [leakage] table,
        # docs/model.md, extensions, whose coefficient starts at zero and is estimated) and no
        # energy
        # bookkeeping; its flags follow these parameters (Accumulator.for_parameters)
        no_leak = P.Leakage(coefficient=jnp.asarray(0.0), outside_pressure=jnp.asarray(P_OUT))
        self.params = p = eqx.tree_at(
            lambda q: q.leakage, cfg.params, no_leak, is_leaf=lambda x: x is None
        )
        if spring:  # the charge as the config gives it (`GasSpring.derived`)
            self.model = model = GasSpring.for_parameters(cfg.model.eos, p)
            self.m0 = float(model.derived(p).gas_mass)
        else:
            self.model = model = Accumulator.for_parameters(cfg.model.eos, p, energy=False)
            self.m0 = float(gas_mass(model.eos, p.gas, p.geometry.gas_volume, model.mass_given))
        d = model.derived(p)
        self.scales = np.asarray(d.scales)
        self.n_base = len(model.state_names)
        self.names = model.state_names + self.augmented
        # leak coefficient k [kg/(s Pa)] = leak state x leak_scale: the state is then the
        # relative rate of gas loss at the precharge pressure [1/s]
        self.leak_scale = self.m0 / (float(self._nominal_precharge()) - P_OUT)
        self.p_nominal = float(self._nominal_precharge())  # [Pa]
        self.alarm_threshold = alarm * self.p_nominal
        summary = self._make_summary()
        step = self._make_step()

        def packed(s, P, nis, x):
            """Everything the host needs after an update, in one array (one transfer)."""
            values, stds = summary(s, P, x)
            rep = self.reported
            flat = [values[k] for k in rep] + [stds[k] for k in rep] + [nis]
            return s, P, jnp.concatenate([jnp.stack(flat), jnp.sqrt(jnp.diag(P))])

        # unjitted as well, for `Fleet`'s vmap over streams; `x`, a gas spring's position now
        # (the input; an accumulator's x is a state)
        self.packed_first = lambda s, P, x: packed(s, P, jnp.zeros(()), x)
        self.packed_step = lambda s, P, t0, t1, u, *a: packed(*step(s, P, t0, t1, u, *a), u[-1])
        self._first = jax.jit(self.packed_first)
        self._step = jax.jit(self.packed_step)
        self.state = None
        self.prior_std = self.std = None
        self.alarms = []
        self._alarm_on = False
        self._last = None

    # --- set-up ------------------------------------------------------------------------------
    def _nominal_precharge(self):
        p = self.params
        if self.spring:
            return precharge_equivalent(self.model.eos, p, self.m0)
        if self.model.mass_given:
            return self.model.eos.pressure(
                p.gas.precharge_temperature, p.geometry.gas_volume / p.gas.mass
            )
        return p.gas.precharge_pressure

    def i(self, name):
        """Index of `name` in the filter state."""
        return self.names.index(name)

    def _unpack(self, s, t0, t1, u, ta):
        """(y physical, params, derived) of filter state `s` over the interval [t0, t1]."""
        p = self.params
        y = s[: self.n_base] * self.scales
        ex = lambda n: jnp.exp(s[self.i(n)])  # noqa: E731
        gas = eqx.tree_at(lambda g: g.thermal_time_constant, p.gas, ex("log_tau"))
        leak = P.Leakage(coefficient=s[self.i("leak")] * self.leak_scale, outside_pressure=P_OUT)
        d = Derived(gas_mass=jnp.asarray(self.m0), scales=jnp.asarray(self.scales))
        if self.spring:
            # x linear over the interval, extended by one more interval at the same slope, so
            # that dx/dt at t1 (where the stiffly accurate step's last stage sits) is the
            # interval's slope, not the zero `Position` gives past the end of its table
            t, x = jnp.stack([t0, t1, 2 * t1 - t0]), jnp.stack([u[0], u[1], 2 * u[1] - u[0]])
            amb = None if ta is None else jnp.stack([ta[0], ta[1], ta[1]])
            inp = Position(t=t, x=x, ambient=amb)
            params = eqx.tree_at(lambda q: (q.gas, q.input, q.leakage), p, (gas, inp, leak))
            return y, params, d
        fr = eqx.tree_at(
            lambda f: (f.coulomb, f.static), p.friction, (ex("log_coulomb"), ex("log_static"))
        )
        inp = Table(jnp.stack([t0, t1]), u, ta, quantity=self.quantity)
        params = eqx.tree_at(
            lambda q: (q.friction, q.gas, q.input, q.leakage), p, (fr, gas, inp, leak)
        )
        return y, params, d

    def _transition(self, s, t0, t1, u, ta):
        """Filter state at t1 from the state at t0: the accumulator ODE over one interval, the
        parameters held (their random walk is the process noise)."""
        y, params, d = self._unpack(s, t0, t1, u, ta)
        n = self.tuning.substeps
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(self.model),
            implicit_solver(FIXED_STEP_SOLVER, 1e-8),
            t0=t0,
            t1=t1,
            dt0=(t1 - t0) / n,
            y0=y / self.scales,
            args=(params, d),
            saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.ConstantStepSize(),
            max_steps=n,
            adjoint=diffrax.ForwardMode(),  # for the transition's jacfwd (fixed_steps has none)
            throw=False,
        )
        return jnp.concatenate([sol.ys[-1], s[self.n_base :]])

    def _channel_scale(self, c):
        if self.spring:  # pressures by the nominal charge, T_gas by its state scale
            return self.p_nominal if c == "p_gas" else self.scales[0]
        return self.scales[self.model.index("x" if c == "x" else "p_hyd")]

    def _measure(self, s, t, u, ta):
        """Predicted measurements at t, each divided by its channel scale."""
        y, params, d = self._unpack(s, t - 1.0, t, u, ta)
        out = {n: y[i] for i, n in enumerate(self.model.state_names)}
        if "p_gas" in self.channels:
            out["p_gas"] = self.model.evaluate(t, y, params, d)[1]["p_gas"]
        return jnp.stack([out[c] / self._channel_scale(c) for c in self.channels])

    def _make_step(self):
        tn = self.tuning
        z_scale = np.array([self._channel_scale(c) for c in self.channels])
        drift = dict(
            gas_mass=tn.mass_drift,
            leak=tn.rate_drift,
            log_coulomb=tn.friction_drift,
            log_static=tn.friction_drift,
            log_tau=tn.tau_drift,
        )
        q_diag = np.array([drift.get(n, tn.state_noise) ** 2 for n in self.names])

        if self.quantity == "flow":  # (concrete here, outside the traced step)
            ix = self.i("x")
            area, x_scale = float(self.params.geometry.area), float(self.scales[ix])

        def q_input(u, h):
            """Process noise of x from the input's error: a flow known to `input_error`
            moves the piston by an uncertain input_error |q| h / A in one interval."""
            if self.quantity != "flow":
                return jnp.zeros(len(self.names))
            sx = tn.input_error * jnp.mean(jnp.abs(u)) * h / area / x_scale
            return jnp.zeros(len(self.names)).at[ix].set(sx**2)

        def step(s, P, t0, t1, u, ta, z, noise):
            """Predict from t0 to t1, update with the measurements z at t1 (NaN: missing)."""

            def F(s_):
                s1 = self._transition(s_, t0, t1, u, ta)
                return s1, s1

            Phi, s_pred = jax.jacfwd(F, has_aux=True)(s)
            P_pred = Phi @ P @ Phi.T + jnp.diag(q_diag) * (t1 - t0) + jnp.diag(q_input(u, t1 - t0))
            h = lambda s_: self._measure(s_, t1, u, ta)  # noqa: E731
            Hj = jax.jacfwd(h)(s_pred)
            zs = z / z_scale
            ok = jnp.isfinite(zs)
            innov = jnp.where(ok, zs - h(s_pred), 0.0)
            Rm = jnp.diag(jnp.where(ok, (noise / z_scale) ** 2, 1e30))
            S = Hj @ P_pred @ Hj.T + Rm
            K = jnp.linalg.solve(S, Hj @ P_pred).T
            s_new = s_pred + K @ innov
            I_KH = jnp.eye(len(s)) - K @ Hj
            P_new = I_KH @ P_pred @ I_KH.T + K @ Rm @ K.T
            nis = innov @ jnp.linalg.solve(S, innov) / jnp.maximum(jnp.sum(ok), 1)
            return s_new, 0.5 * (P_new + P_new.T), nis

        return step

    def _make_summary(self):
        p = self.params
        eos = self.model.eos
        scale = dict(zip(self.model.state_names, self.scales, strict=True))

        def summary(s, P, x):
            """Estimates and stds of `self.reported` from the filter state `s`, `P` (`x`: a gas
            spring's position now, the input)."""
            std = jnp.sqrt(jnp.diag(P))
            val = lambda n: s[self.i(n)] * scale.get(n, 1.0)  # noqa: E731
            sd = lambda n: std[self.i(n)] * scale.get(n, 1.0)  # noqa: E731
            mass = val("gas_mass")
            peq = lambda m: precharge_equivalent(eos, p, m)  # noqa: E731
            y, params, d = self._unpack(s, -1.0, 0.0, jnp.stack([x, x]), None)
            p_gas = self.model.evaluate(0.0, y, params, d)[1]["p_gas"]
            lost = self.leak_scale * (p_gas - P_OUT)  # d(gas mass rate)/d(leak state)
            if self.spring:
                values = dict(
                    gas_mass=mass,
                    precharge_equivalent=peq(mass),
                    thermal_time_constant=jnp.exp(val("log_tau")),
                    gas_mass_rate=-val("leak") * lost,
                    T_gas=val("T_gas"),
                )
                stds = dict(
                    gas_mass=sd("gas_mass"),
                    precharge_equivalent=jnp.abs(jax.grad(peq)(mass)) * sd("gas_mass"),
                    thermal_time_constant=values["thermal_time_constant"] * sd("log_tau"),
                    gas_mass_rate=sd("leak") * jnp.abs(lost),
                    T_gas=sd("T_gas"),
                )
                return values, stds
            values = dict(
                gas_mass=mass,
                precharge_equivalent=peq(mass),
                coulomb=jnp.exp(val("log_coulomb")),
                static=jnp.exp(val("log_static")),
                thermal_time_constant=jnp.exp(val("log_tau")),
                gas_mass_rate=-val("leak") * lost,
                T_gas=val("T_gas"),
                x=val("x"),
            )
            stds = dict(
                gas_mass=sd("gas_mass"),
                precharge_equivalent=jnp.abs(jax.grad(peq)(mass)) * sd("gas_mass"),
                coulomb=values["coulomb"] * sd("log_coulomb"),
                static=values["static"] * sd("log_static"),
                thermal_time_constant=values["thermal_time_constant"] * sd("log_tau"),
                gas_mass_rate=sd("leak") * jnp.abs(lost),
                T_gas=sd("T_gas"),
                x=sd("x"),
            )
            return values, stds

        return summary

    # --- the incremental API ---------------------------------------------------------------
    def _initial(self, t, u, z, ta, noise=None):
        """Filter state and covariance at the first sample: at rest at the measurements, known
        to their sensor noise (`noise`, default this monitor's)."""
        tn, model = self.tuning, self.model
        noise = self.noise if noise is None else noise
        p = self.params
        g = p.geometry
        meas = dict(zip(self.channels, z, strict=True))
        t_amb = float(ta) if ta is not None else float(p.ambient.temperature)
        if self.spring:
            return self._initial_spring(meas, noise, t_amb)
        if "x" in meas and np.isfinite(meas["x"]):
            x0, sx = float(meas["x"]), float(noise[self.channels.index("x")])
        else:
            x0 = float(p.initial.position) if model.position_given else 0.0
            sx = tn.position_prior * float(g.stroke)
        nu0 = float(g.gas_volume_at(x0)) / self.m0
        p_gas0 = float(model.eos.pressure(t_amb, nu0))
        if "p_hyd" in meas and np.isfinite(meas["p_hyd"]):
            ph, sp = float(meas["p_hyd"]), float(noise[self.channels.index("p_hyd")])
        else:
            ph, sp = p_gas0 + float(g.weight_pressure), tn.mass_prior * p_gas0
        f = p.friction
        scale = dict(zip(model.state_names, self.scales, strict=True))
        mean = dict(
            x=x0,
            v=0.0,
            z=0.0,
            T_gas=t_amb,
            p_hyd=ph,
            T_wall=t_amb,
            gas_mass=self.m0,
            leak=0.0,
            log_coulomb=math.log(float(f.coulomb)),
            log_static=math.log(float(f.static)),
            log_tau=math.log(float(p.gas.thermal_time_constant)),
        )
        std = dict(
            x=sx,
            v=scale["v"],
            z=scale["z"],
            T_gas=tn.temperature_prior,
            p_hyd=sp,
            T_wall=tn.temperature_prior,
            gas_mass=tn.mass_prior * self.m0,
            leak=tn.rate_prior,
            log_coulomb=tn.friction_prior,
            log_static=tn.friction_prior,
            log_tau=tn.tau_prior,
        )
        s0 = np.array([mean[n] / scale.get(n, 1.0) for n in self.names])
        std0 = np.array([std[n] / scale.get(n, 1.0) for n in self.names])
        return jnp.asarray(s0), jnp.diag(jnp.asarray(std0**2))

    def _initial_spring(self, meas, noise, t_amb):
        """`_initial` of a gas spring: the gas at rest at the ambient temperature (at a measured
        T_gas when there is one), the config's charge known to `mass_prior`."""
        tn, scale = self.tuning, dict(zip(self.model.state_names, self.scales, strict=True))
        T0, sT = t_amb, tn.temperature_prior
        if "T_gas" in meas and np.isfinite(meas["T_gas"]):
            T0, sT = float(meas["T_gas"]), float(noise[self.channels.index("T_gas")])
        p = self.params
        mean = dict(
            T_gas=T0,
            T_wall=t_amb,
            gas_mass=self.m0,
            leak=0.0,
            log_tau=math.log(float(p.gas.thermal_time_constant)),
        )
        std = dict(
            T_gas=sT,
            T_wall=tn.temperature_prior,
            gas_mass=tn.mass_prior * self.m0,
            leak=tn.rate_prior,
            log_tau=tn.tau_prior,
        )
        s0 = np.array([mean[n] / scale.get(n, 1.0) for n in self.names])
        std0 = np.array([std[n] / scale.get(n, 1.0) for n in self.names])
        return jnp.asarray(s0), jnp.diag(jnp.asarray(std0**2))

    def update(self, t, u, measurements, T_amb=None):
        """Take one sample: time t [s], input u (q [m^3/s] or p_line [Pa]), `{channel: value}`
        (a missing or NaN channel is skipped), optional ambient temperature [K].

        Returns `(estimate, new_alarms)`: `estimate` a dict of the current values and stds
        (see `ESTIMATES`), `new_alarms` the alarms raised by this sample (see `alarms`).
        """
        z = np.array([float(measurements.get(c, np.nan)) for c in self.channels])
        if self.state is None:
            s, P, out = self._first(*self._initial(t, u, z, T_amb), jnp.asarray(float(u)))
        else:
            s, P, out = self._step(*self.state, *self.step_args(self._last, t, u, T_amb, z))
        out = np.asarray(out)
        if not np.all(np.isfinite(out)):
            raise FilterDivergence(divergence_message(t))
        self.state = (s, P)
        n = len(self.reported)
        self.std = out[2 * n + 1 :]
        if self.prior_std is None:
            self.prior_std = self.std
        self._last = (float(t), float(u), None if T_amb is None else float(T_amb))
        est = {"t": float(t), "nis": float(out[2 * n])}
        for i, k in enumerate(self.reported):
            est[k] = float(out[i])
            est[k + "_std"] = float(out[n + i])
        est["unidentified"] = self.not_estimable()
        return est, self._check_alarms(est)

    def step_args(self, last, t, u, T_amb, z):
        """The compiled step's arguments after the state: the interval from the previous sample
        `last` = (t0, u0, T_amb0) to this one, the input over it, the measurements `z`."""
        t0, u0, ta0 = last
        if not t > t0:
            raise DataError(f"monitor: time {t:g} s does not follow {t0:g} s")
        ta = None if T_amb is None or ta0 is None else np.array([ta0, T_amb], float)
        return float(t0), float(t), np.array([u0, u], float), ta, z, self.noise

    def not_estimable(self):
        """`{quantity: reason}` for the estimates the data have not informed so far: posterior
        std above `IDENTIFIED_RATIO` x prior std (nothing said before the first update)."""
        if self.state is None:
            return {}
        return not_estimable(self, self.std, self.prior_std)

    def _check_alarms(self, est):
        """`precharge_low` when the upper 3-sigma bound of the precharge equivalent falls below
        the threshold (the precharge is low with confidence) and the gas mass is estimable.
        The alarm stays on until the lower 3-sigma bound is back above the threshold (the
        precharge is fine with confidence), so an estimate that hovers at the threshold raises
        it once."""
        p, s = est["precharge_equivalent"], est["precharge_equivalent_std"]
        known = "precharge_equivalent" not in est["unidentified"]
        on, raised = alarm_transition(self._alarm_on, p, s, known, self.alarm_threshold)
        self._alarm_on = bool(on)
        new = [alarm_record(est["t"], p, s, self.alarm_threshold)] if raised else []
        self.alarms += new
        return new


def divergence_message(t):
    """The `FilterDivergence` message of a non-finite update at t [s]."""
    return (
        f"monitor: the filter update at t = {t:g} s is not finite (implicit step failed or the "
        "data are far outside the model); estimates end at the previous sample"
    )


def not_estimable(monitor, std, prior_std):
    """`{quantity: reason}` of `Monitor.not_estimable` for the filter-state stds `std` and their
    priors `prior_std` of a stream monitored by `monitor`'s design."""
    out = {}
    for name, n in monitor.estimates.items():
        ratio = std[monitor.i(n)] / prior_std[monitor.i(n)]
        if ratio > IDENTIFIED_RATIO:
            out[name] = f"posterior std is {ratio:.0%} of the prior std: not informed by the data"
    if not monitor.spring and "x" not in monitor.channels:
        out["x"] = (
            "not measured: the piston position is dead-reckoned from the input, assumed "
            f"exact to {monitor.tuning.input_error:.0%}; an input bias reads as a gas leak"
        )
    return out


def alarm_transition(on, p, s, known, threshold):
    """`precharge_low` logic of `Monitor._check_alarms`, elementwise (scalars or NumPy arrays of
    streams): returns `(on after this sample, raised by this sample)` for the alarm state `on`,
    the precharge equivalent `p` and its std `s`, and whether it is estimable (`known`)."""
    upper, lower = p + 3.0 * s, p - 3.0 * s
    raised = ~np.asarray(on) & np.asarray(known) & (upper < threshold)
    cleared = np.asarray(on) & (lower > threshold)
    return (np.asarray(on) | raised) & ~cleared, raised


def alarm_record(t, p, s, threshold):
    """The alarms.json entry of a `precharge_low` alarm raised at t [s]."""
    return dict(
        t=float(t),
        kind="precharge_low",
        message=(
            f"precharge equivalent {p / 1e6:.4g} MPa (+3 std {(p + 3.0 * s) / 1e6:.4g} MPa) "
            f"is below {threshold / 1e6:.4g} MPa"
        ),
        value=float(p),
        threshold=float(threshold),
    )
