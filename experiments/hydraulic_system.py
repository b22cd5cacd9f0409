"""The accumulator in a hydraulic circuit: one diffrax ODE, a design sweep and a gradient design.

Circuit (all values illustrative, SI):

    pump (fixed displacement, constant speed, Q_p) -> relief valve to tank (cracking p_cr)
         -> check valve (cracking dp_ck) -> line node (volume V_L, bulk modulus B)
    line node <-> accumulator (`jaxacc.Component`: its orifice, fluid, piston, gas)
    line node -> proportional valve (opening u(t), the load duty cycle) -> load at p_load

States: the accumulator's five (x, v, z, T_gas, p_hyd), the line pressure p_L, and two integrals:
the pump's energy E_p = ∫ p_pump Q_p dt and the pressure-deficit penalty ∫ relu(p_min - p_L)² dt.
Pump outlet pressure p_pump = p_L + dp_ck while the check valve is open; the pump runs at
constant speed throughout this duty cycle, so the check valve stays open and enters as its
cracking drop (it would hold the line if the pump stopped). Relief valve: it passes the share of
Q_p that would push p_pump above p_cr, q_r = Q_p sigmoid((p_pump - p_cr) / w), a smooth
pressure-limiting characteristic of width w. Proportional valve: q_L = K_v u(t) sqrt(p_L - p_load)
(turbulent orifice), u(t) a trapezoidal duty cycle (low draw, then a peak above the pump flow).

The duty cycle repeats with period T; the run covers two cycles from the accumulator charged to
p_cr with the piston at rest, and the design metrics are those of the second cycle (closer to
the periodic regime).

Design: (1) a sweep under `jax.vmap` over the five piston diameters (configs/piston_060mm ...
140mm: diameter, piston mass and seal friction change together; gas volume 2 L) and several
precharges; (2) gradient-based design through the whole system with optax (Adam): the precharge
of the 100 mm accumulator for the least pump energy per duty cycle subject to p_L >= p_min, for
each of three sizes (nominal gas volume 1.5, 2, 3 L; one compiled gradient serves all). The
constraint is a quadratic exterior penalty, so the optimum violates it slightly: the script
prints min p_L at the optimum. The precharge and the size are optimised one at a time (the
precharge by gradient, the size by comparing the three optima) because jointly they are
degenerate: while the line pressure stays above the precharge, the gas does not know V0, only
its mass (about p0 V0 / (R T)), so every size with the matching precharge gives the same
pressure swing and energy, and a joint descent drifts along that valley (seen in a first try
with both in the gradient). The three optima show it: p0 V0 is about 10 MPa L at each size.

    python experiments/hydraulic_system.py [--quick] [--steps N] [--out docs/img]

Writes docs/img/system_traces.png, system_sweep.png, system_design.png, prints the results and
records them in experiments/results/hydraulic_system.json.
"""

import argparse
import time
from dataclasses import replace
from pathlib import Path

from common import begin, write_results

# The CLI's process settings. Among them EQX_ON_ERROR=nan: failed checks inside compiled code
# (e.g. the implicit-function linear solve of a Newton iteration that diverged in a step the
# controller then rejects) give NaN instead of raising; `solve` uses `ReverseSafe` so that such
# a rejected step does not reach the gradient, and `optimise` stops on a non-finite gradient.
MACHINE = begin()

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxacc  # noqa: E402
from jaxacc.io import plots  # noqa: E402
from jaxacc.physics import parameters as P  # noqa: E402
from jaxacc.physics.accumulator import balanced_start  # noqa: E402
from jaxacc.solve import ReverseSafe, implicit_solver  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DIAMETERS_MM = (60, 80, 100, 125, 140)

P_SCALE = 1e7  # [Pa], scale of the line pressure state
E_SCALE = 1e5  # [J], scale of the pump energy integral
PEN_SCALE = 1e12  # [Pa^2 s], scale of the penalty integral
MU = 1.0e4  # weight of the pressure-deficit penalty in the design objective


class Circuit(eqx.Module):
    """The circuit around the accumulator (leaves: differentiable, vmappable)."""

    pump_flow: jax.Array = eqx.field(converter=jnp.asarray, default=5.0e-4)  # Q_p [m^3/s]
    relief_pressure: jax.Array = eqx.field(converter=jnp.asarray, default=12.0e6)  # p_cr [Pa]
    relief_width: jax.Array = eqx.field(converter=jnp.asarray, default=0.1e6)  # w [Pa]
    check_drop: jax.Array = eqx.field(converter=jnp.asarray, default=0.2e6)  # dp_ck [Pa]
    line_volume: jax.Array = eqx.field(converter=jnp.asarray, default=1.0e-3)  # V_L [m^3]
    bulk_modulus: jax.Array = eqx.field(converter=jnp.asarray, default=1.5e9)  # B [Pa]
    valve_coefficient: jax.Array = eqx.field(converter=jnp.asarray, default=3.5e-7)  # K_v
    load_pressure: jax.Array = eqx.field(converter=jnp.asarray, default=2.0e6)  # p_load [Pa]
    min_pressure: jax.Array = eqx.field(converter=jnp.asarray, default=8.0e6)  # p_min [Pa]
    ambient: jax.Array = eqx.field(converter=jnp.asarray, default=293.15)  # T_amb [K]
    period: float = eqx.field(static=True, default=4.0)  # T [s] of the duty cycle

    def opening(self, t):
        """u(t) in [0, 1]: 0.25 (low draw), a 1 s peak at 0.8 from 1 s into each cycle, smooth
        ramps of about 0.1 s (tanh)."""
        tau = jnp.mod(t, self.period)
        ramp = 0.05
        peak = 0.5 * (jnp.tanh((tau - 1.0) / ramp) - jnp.tanh((tau - 2.0) / ramp))
        return 0.25 + 0.55 * peak

    def flows(self, t, p_line):
        """Pump outlet pressure, relief flow, flow delivered to the line, load flow."""
        p_pump = p_line + self.check_drop
        q_relief = self.pump_flow * jax.nn.sigmoid(
            (p_pump - self.relief_pressure) / self.relief_width
        )
        dp_load = jnp.maximum(p_line - self.load_pressure, 0.0)
        # sqrt with a finite slope at 0 (regularised below 1 kPa)
        q_load = self.valve_coefficient * self.opening(t) * dp_load / jnp.sqrt(dp_load + 1e3)
        return p_pump, q_relief, self.pump_flow - q_relief, q_load


def accumulator_component(model, params, precharge=None, gas_volume=None):
    """`jaxacc.Component` of a config's model and parameters without energy integrals, starting
    in force balance with the line (the config's `initial.position` ignored), optionally with
    another precharge [Pa] and nominal gas volume [m^3]."""
    model, params = balanced_start(replace(model, energy=False), params)
    if precharge is not None:
        params = P.set(params, "gas.precharge_pressure", precharge)
    if gas_volume is not None:
        params = P.set(params, "geometry.gas_volume", gas_volume)
    return jaxacc.Component(model, params)


def rhs(t, y, args):
    acc, circuit = args
    n = len(acc.state_names)
    ya = y[:n] * acc.scales
    p_line = y[n] * P_SCALE
    out = acc(ya, p_line, circuit.ambient)
    p_pump, _, q_in, q_load = circuit.flows(t, p_line)
    dp_line = circuit.bulk_modulus / circuit.line_volume * (q_in - q_load - out.q)
    deficit = jnp.maximum(circuit.min_pressure - p_line, 0.0)
    return jnp.concatenate(
        [
            out.rates / acc.scales,
            jnp.stack(
                [
                    dp_line / P_SCALE,
                    p_pump * circuit.pump_flow / E_SCALE,
                    deficit**2 / PEN_SCALE,
                ]
            ),
        ]
    )


def solve(acc, circuit, ts, rtol=1e-6, atol=1e-8, max_steps=50_000, dtmax=None):
    """Solve the circuit from rest, accumulator charged to the relief pressure; physical states
    at `ts` as a dict, and the diffrax result code."""
    p0 = circuit.relief_pressure - circuit.check_drop
    y0 = jnp.concatenate(
        [
            acc.initial_state(p0, circuit.ambient) / acc.scales,
            jnp.stack([p0 / P_SCALE, jnp.zeros(()), jnp.zeros(())]),
        ]
    )
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        ReverseSafe(implicit_solver("Kvaerno5", rtol, n_quadratures=2)),
        0.0,
        ts[-1],
        None,
        y0,
        args=(acc, circuit),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, dtmax=dtmax),
        max_steps=max_steps,
        throw=False,
    )
    n = len(acc.state_names)
    ys = sol.ys
    out = {name: ys[:, i] * acc.scales[i] for i, name in enumerate(acc.state_names)}
    out["p_line"] = ys[:, n] * P_SCALE
    out["E_pump"] = ys[:, n + 1] * E_SCALE
    out["penalty"] = ys[:, n + 2] * PEN_SCALE
    return out, sol.result


def metrics(acc, circuit, states, ts):
    """Second-cycle metrics: pump energy [J], penalty integral [Pa^2 s], min line pressure [Pa]
    (over the saved samples of the second cycle)."""
    second = ts >= circuit.period
    i0 = jnp.argmax(second)
    energy = states["E_pump"][-1] - states["E_pump"][i0]
    penalty = states["penalty"][-1] - states["penalty"][i0]
    p_min = jnp.min(jnp.where(second, states["p_line"], jnp.inf))
    return energy, penalty, p_min


def design_ts(circuit, per_cycle=40):
    """Saved times for the design: two cycles, `per_cycle` intervals each (metrics take the
    min p_L over these samples; the penalty integral sees the continuous trajectory)."""
    return jnp.linspace(0.0, 2 * circuit.period, 2 * per_cycle + 1)


def objective(theta, model, params, circuit, ts, gas_volume, dtmax, mu=MU):
    """J = E / E_ref + mu * penalty / (p_min^2 T): the pump energy of the second cycle over the
    energy of pumping Q_p at p_min for one cycle, plus the exterior (quadratic) penalty of the
    line pressure's deficit below p_min, relative to p_min and time-averaged. theta = (log of
    the precharge in MPa,); `gas_volume` [m^3] is the size, fixed per design run; `dtmax` the
    solver's largest step [s]."""
    precharge = 1e6 * jnp.exp(theta[0])
    acc = accumulator_component(model, params, precharge, gas_volume)
    states, result = solve(acc, circuit, ts, dtmax=dtmax)
    energy, penalty, p_min = metrics(acc, circuit, states, ts)
    e_ref = circuit.min_pressure * circuit.pump_flow * circuit.period
    j = energy / e_ref + mu * penalty / (circuit.min_pressure**2 * circuit.period)
    return j, (energy, penalty, p_min, result)


def sweep(circuit, precharges, ts):
    """Second-cycle pump energy and min line pressure for each diameter x precharge, by one
    vmapped solve over the stacked parameters."""
    cfgs = [jaxacc.load_config(ROOT / f"configs/piston_{d:03d}mm.toml") for d in DIAMETERS_MM]
    params = [c.params for c in cfgs]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *params)
    model = cfgs[0].model

    def one(params, precharge):
        acc = accumulator_component(model, params, precharge)
        states, result = solve(acc, circuit, ts)
        energy, _, p_min = metrics(acc, circuit, states, ts)
        return energy, p_min, result == diffrax.RESULTS.successful

    over_pre = jax.vmap(one, in_axes=(None, 0))
    over_both = jax.vmap(over_pre, in_axes=(0, None))
    return eqx.filter_jit(over_both)(stacked, jnp.asarray(precharges))


def optimise(cfg, circuit, gas_volumes, steps, precharge0=5e6, lr=0.05):
    """Adam (cosine-decayed step from `lr`, first-moment decay 0.5: the gradient changes sign
    and shrinks by two orders of magnitude where the penalty stops acting, and a long momentum
    overshoots there) on `objective` over the precharge, one run per size (nominal gas volume);
    one compiled value-and-gradient serves them all. Returns `{gas_volume: [step records]}`."""
    import optax

    ts = design_ts(circuit)
    vg = eqx.filter_jit(jax.value_and_grad(objective, has_aux=True))
    opt = optax.adam(optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.02), b1=0.5)
    runs = {}
    for vol in gas_volumes:
        theta = jnp.log(jnp.array([precharge0 / 1e6]))
        state = opt.init(theta)
        history = runs[vol] = []
        for k in range(steps):
            args = (cfg.model, cfg.params, circuit, ts, jnp.asarray(vol))
            (j, (energy, _, p_min, result)), g = vg(theta, *args, jnp.asarray(1e3))
            history.append(
                dict(
                    step=k,
                    precharge=float(1e6 * jnp.exp(theta[0])),
                    gas_volume=vol,
                    J=float(j),
                    grad=float(g[0]),
                    energy=float(energy),
                    p_min=float(p_min),
                    ok=bool(result == diffrax.RESULTS.successful),
                )
            )
            h = history[-1]
            print(
                f"  V0 {vol * 1e3:.1f} L, step {k:2d}: precharge "
                f"{h['precharge'] / 1e6:.3f} MPa, E {h['energy'] / 1e3:.4f} kJ/cycle, "
                f"min p_L {h['p_min'] / 1e6:.4f} MPa, J {h['J']:.5f}, dJ/dtheta {h['grad']:+.3g}",
                flush=True,
            )
            if not (np.isfinite(h["grad"]) and h["ok"]):
                print(f"  V0 {vol * 1e3:.1f} L: non-finite gradient or failed solve; stopped")
                break
            updates, state = opt.update(g, state)
            theta = optax.apply_updates(theta, updates)
    return runs


def best_of(history, circuit, slack=0.005):
    """The lowest-J step whose min p_L is within `slack` (relative) of p_min and solved ok."""
    near = [
        h for h in history if h["ok"] and h["p_min"] >= (1 - slack) * float(circuit.min_pressure)
    ]
    return min(near or history, key=lambda h: h["J"])


def plot_traces(out, cfg, circuit, designs, record):
    """system_traces.png of each design; its min p_L and energy per cycle go to `record`."""
    ts = jnp.linspace(0.0, 2 * circuit.period, 801)
    fig, axes = plots.figure(3, 1, figsize=(8, 8), sharex=True)
    for label, (pre, vol) in designs.items():
        acc = accumulator_component(cfg.model, cfg.params, pre, vol)
        states, _ = eqx.filter_jit(solve)(acc, circuit, ts)
        energy, _, p_min = metrics(acc, circuit, states, ts)
        print(
            f"  {label}: every 10 ms: min p_L {float(p_min) / 1e6:.4f} MPa, "
            f"E {float(energy) / 1e3:.4f} kJ/cycle"
        )
        record[label] = dict(p_min_mpa=float(p_min) / 1e6, energy_kj=float(energy) / 1e3)
        _, _, q_in, q_load = jax.vmap(circuit.flows)(ts, states["p_line"])
        axes[0].plot(ts, states["p_line"] / 1e6, label=label)
        axes[1].plot(ts, (q_in - q_load) * 6e4, label=label)
        axes[2].plot(ts, states["x"] * 1e3, label=label)
    axes[0].axhline(circuit.min_pressure / 1e6, color="k", ls="--", lw=0.8, label="p_min")
    axes[0].set_ylabel("line pressure [MPa]")
    axes[1].set_ylabel("pump after relief - load [L/min]")
    axes[2].set_ylabel("piston position x [mm]")
    axes[2].set_xlabel("t [s]")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Pump, relief and check valve, accumulator, proportional-valve load")
    return plots.save(fig, out / "system_traces.png", dpi=110)


def plot_sweep(out, precharges, energy, p_min, ok, circuit):
    fig, axes = plots.figure(1, 2, figsize=(10, 4))
    for i, d in enumerate(DIAMETERS_MM):
        feasible = np.asarray(ok[i]) & (np.asarray(p_min[i]) >= float(circuit.min_pressure))
        axes[0].plot(precharges / 1e6, energy[i] / 1e3, "-o", ms=3, label=f"D = {d} mm")
        axes[0].plot(precharges[~feasible] / 1e6, energy[i][~feasible] / 1e3, "x", color="k", ms=6)
        axes[1].plot(precharges / 1e6, p_min[i] / 1e6, "-o", ms=3, label=f"D = {d} mm")
    axes[1].axhline(float(circuit.min_pressure) / 1e6, color="k", ls="--", lw=0.8, label="p_min")
    axes[0].set_xlabel("precharge [MPa]")
    axes[0].set_ylabel("pump energy per cycle [kJ] (x: min p_L < p_min)")
    axes[1].set_xlabel("precharge [MPa]")
    axes[1].set_ylabel("min line pressure, 2nd cycle [MPa]")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return plots.save(fig, out / "system_sweep.png", dpi=110)


def plot_design(out, runs, circuit):
    fig, axes = plots.figure(1, 3, figsize=(12, 3.5))
    for vol, history in runs.items():
        k = [h["step"] for h in history]
        label = f"V0 = {vol * 1e3:.1f} L"
        axes[0].plot(k, [h["precharge"] / 1e6 for h in history], "-o", ms=3, label=label)
        axes[1].plot(k, [h["energy"] / 1e3 for h in history], "-o", ms=3, label=label)
        axes[2].plot(k, [h["p_min"] / 1e6 for h in history], "-o", ms=3, label=label)
    axes[2].axhline(float(circuit.min_pressure) / 1e6, color="k", ls="--", lw=0.8, label="p_min")
    axes[0].set_ylabel("precharge [MPa]")
    axes[1].set_ylabel("pump energy per cycle [kJ]")
    axes[2].set_ylabel("min line pressure [MPa]")
    for a in axes:
        a.set_xlabel("Adam step")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return plots.save(fig, out / "system_design.png", dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 precharges, 3 Adam steps")
    ap.add_argument("--steps", type=int, default=25, help="Adam steps per size")
    ap.add_argument("--out", default=str(ROOT / "docs/img"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    circuit = Circuit()
    cfg = jaxacc.load_config(ROOT / "configs/piston_100mm.toml")

    precharges = np.linspace(3e6, 9e6, 3 if args.quick else 7)
    t0 = time.perf_counter()
    energy, p_min, ok = sweep(circuit, precharges, design_ts(circuit))
    energy, p_min, ok = map(np.asarray, (energy, p_min, ok))
    seconds = time.perf_counter() - t0
    print(
        f"sweep: {len(DIAMETERS_MM)} diameters x {len(precharges)} precharges under vmap, "
        f"{seconds:.1f} s"
    )
    figures = dict(
        sweep=dict(
            seconds=seconds,
            diameters_mm=DIAMETERS_MM,
            precharges_mpa=precharges / 1e6,
            energy_kj=energy / 1e3,
            p_min_mpa=p_min / 1e6,
            ok=ok,
        ),
        design={},
        traces={},
    )
    for i, d in enumerate(DIAMETERS_MM):
        row = ", ".join(
            f"{pc / 1e6:.1f} MPa: {e / 1e3:.2f} kJ/{pm / 1e6:.2f} MPa{'' if o else ' FAILED'}"
            for pc, e, pm, o in zip(precharges, energy[i], p_min[i], ok[i], strict=True)
        )
        print(f"  D = {d} mm: {row}")
    print(f"wrote {plot_sweep(out, precharges, energy, p_min, ok, circuit)}")

    steps = 3 if args.quick else args.steps
    volumes = (2e-3,) if args.quick else (1.5e-3, 2e-3, 3e-3)
    print(f"design (Adam on the precharge, {steps} steps per size, exterior penalty mu = {MU:g}):")
    t0 = time.perf_counter()
    runs = optimise(cfg, circuit, volumes, steps)
    figures["design_seconds"] = time.perf_counter() - t0
    print(f"  {figures['design_seconds']:.1f} s")
    designs = {"config (5 MPa, 2 L)": (5e6, 2e-3)}
    for vol, history in runs.items():
        best = best_of(history, circuit)
        print(
            f"result V0 {vol * 1e3:.1f} L: precharge {best['precharge'] / 1e6:.3f} MPa, "
            f"{best['energy'] / 1e3:.4f} kJ per cycle, min p_L {best['p_min'] / 1e6:.4f} MPa "
            f"(required {float(circuit.min_pressure) / 1e6:.1f} MPa), step {best['step']}"
        )
        figures["design"][f"V0 {vol * 1e3:.1f} L"] = dict(
            precharge_mpa=best["precharge"] / 1e6,
            energy_kj=best["energy"] / 1e3,
            p_min_mpa=best["p_min"] / 1e6,
            step=best["step"],
        )
        designs[f"V0 {vol * 1e3:.1f} L, optimal {best['precharge'] / 1e6:.2f} MPa"] = (
            best["precharge"],
            vol,
        )
    print(f"wrote {plot_design(out, runs, circuit)}")
    print(f"wrote {plot_traces(out, cfg, circuit, designs, figures['traces'])}")
    write_results("hydraulic_system", args, MACHINE, figures)


if __name__ == "__main__":
    main()
