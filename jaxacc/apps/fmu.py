"""An FMI 2.0 co-simulation FMU of a configured accumulator (docs/system.md, `jaxacc export-fmu`).

Two parts:

- `Stepper`: the co-simulation itself, independent of any FMI library. It compiles one program
  per communication step when it is created and keeps the state between steps. A step is the
  accumulator's vector field (`Component`, which calls `Accumulator.evaluate_port`, the physics
  of `jaxacc simulate`) integrated with the fixed-step L-stable Kvaerno3 of the monitor
  (`jaxacc.solve.implicit.fixed_steps`) at internal steps of at most 1 ms, with the inputs held
  over the step (zero-order hold, the usual co-simulation semantics; the FMU does not
  interpolate inputs), and the outputs evaluated in the same compiled call (the cost per step:
  docs/system.md, "The FMU").
- `export_fmu`: packs the config and `fmu_slave.py` (a `pythonfmu.Fmi2Slave` that drives a
  `Stepper`) into an FMU with pythonfmu's binaries, the Linux one with its faulty exit hook
  switched off (`fmu_binary`: pythonfmu 0.7.0 frees its state twice when the host exits).

The FMU embeds Python: the machine that runs it needs a Python with jaxacc (and its
dependencies) importable, the same Python whose shared library the FMI tool loads. pythonfmu ships
the FMI wrapper binaries for linux64 and win64. The compile at instantiation takes seconds; with
JAX's persistent compilation cache (`jaxacc.setup`, which the FMU switches on) a later
instantiation of the same config skips it.
"""

import functools
import json
import math
import sys
import tempfile
import time
import warnings
from dataclasses import replace
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, JaxaccError
from ..solve.compiled import compile_cached
from ..solve.component import Component
from ..solve.implicit import FIXED_STEP_SOLVER, fixed_steps, implicit_solver

CONFIG_RESOURCE = "jaxacc_config.json"  # the config inside the FMU's resources folder
OUTPUTS = ("p_hyd", "q", "x", "v", "p_gas", "T_gas", "F_friction")
DESCRIPTIONS = {  # of the FMU's variables, in its modelDescription.xml
    "p_line": "line pressure before the orifice [Pa]",
    "q": "flow into the accumulator [m3/s]",
    "T_amb": "ambient temperature [K]",
    "p_hyd": "fluid pressure in the accumulator [Pa]",
    "x": "piston position, 0 at the fluid end [m]",
    "v": "piston velocity [m/s]",
    "p_gas": "gas pressure [Pa]",
    "T_gas": "gas temperature [K]",
    "F_friction": "seal friction force (LuGre) [N]",
}
INTERNAL_STEP = 1e-3  # [s] longest internal step of the FMU's fixed-step solver
MAX_SUBSTEPS = 2**31 - 1  # internal steps of one communication step (an int32 in the program)
# The FMU's fixed-step method: the monitor's Kvaerno3 (`solve.implicit.FIXED_STEP_SOLVER`).
# The linearly implicit Rodas4 (`jaxacc.solve.rosenbrock`: one Jacobian and LU per step, no
# Newton loop) costs ~13 us less per step (`Stepper.step` 76.5-78.6 against 89.4-92.9 us thread
# CPU median, one process, interleaved, session 7) but gives wrong states where the step cannot
# be taken: with no convergence test, and its error estimate unused by fixed steps, a 1 ms step
# in which the piston hits the fluid-end stop under a flow input returns "ok" with x inside the
# stop, and every later step fails, where Kvaerno3's Newton reports that step as failed and
# recovers when the inflow starts (tests/test_fmu.py, docs/system.md "The FMU"). Kvaerno3 stays.
FMU_SOLVER = FIXED_STEP_SOLVER
NEWTON_RTOL = 1e-8  # the rtol that sets the stage equations' Newton tolerance (as the monitor)


def cpu_dispatch_is_synchronous(work=50):
    """Whether this process's JAX CPU client runs a program in the calling thread and returns
    when it is done (`jax_cpu_enable_async_dispatch` off when the client was created), rather
    than handing it to a worker thread and returning at once. Found by running `work` passes
    of a loop over 2048 numbers (a few ms of CPU) and measuring
    the calling thread's CPU time during the call: the whole program's when synchronous, tens
    of microseconds when handed off. Thread CPU time does not count time the thread waits for
    a core, so the answer holds on a loaded machine (whether the result is ready when the call
    returns does not: a thread descheduled for longer than the program runs finds it done).

    Why it matters (docs/system.md, "The FMU"): a `Stepper.step` is one call of a ~30-40 us
    program; handing it to a worker thread and waiting for it about doubles the process CPU
    per step (`experiments/bench_fmu.py --async-dispatch`). Even with async dispatch the client
    runs a program inline when XLA's cost analysis counts fewer than 1000 flops in it (a
    trivial program; the FMU's step counts more), hence the probe's 2048-wide loop body. The
    setting is process-wide and read once, when the client starts: the FMU's slave
    (`fmu_slave.py`) sets it and logs a warning when the client had started without it."""
    spin = _spin()
    spin(1).block_until_ready()  # compiled (and the CPU client started) before the probe
    start = time.thread_time()
    out = spin(work)
    in_call = time.thread_time() - start
    out.block_until_ready()
    return in_call > 5e-4  # [s] handing a program off costs ~20-50 us of the caller's CPU


@functools.cache
def _spin():
    def passes(n):
        body = lambda k, x: jnp.sin(x) * 0.5 + 1.0  # noqa: E731
        return jax.lax.fori_loop(0, n, body, jnp.zeros(2048))

    return jax.jit(passes)


def port_name(quantity):
    """The FMU's port input: `p_line` [Pa] for a pressure-input config, `q` [m^3/s] for a flow
    input (then `q` is an input, not an output)."""
    return "p_line" if quantity == "pressure" else "q"


def fmu_variables(quantity):
    """The FMU's variables in value-reference order, (name, causality), for both kinds of FMU:
    the port input and T_amb, then the `OUTPUTS` but the port."""
    port = port_name(quantity)
    outputs = [n for n in OUTPUTS if n != port]
    return [(port, "input"), ("T_amb", "input")] + [(n, "output") for n in outputs]


def _port_outputs(acc: Component, y, u, t_amb):
    """The FMU's outputs (`OUTPUTS`) at the scaled state `y` and the inputs held."""
    phys = y * acc.scales
    res = acc(phys, u, t_amb)
    s = dict(zip(acc.state_names, phys, strict=True))
    values = dict(s, q=res.q, p_gas=res.outputs["p_gas"], F_friction=res.outputs["F_friction"])
    return jnp.stack([values[n] for n in OUTPUTS])


def start_values(cfg):
    """The FMU's inputs at t = 0: (port input, ambient temperature) of the config [SI]."""
    p = cfg.params
    return float(p.input(0.0)), float(p.input.ambient_temperature(0.0, p.ambient))


def start_inputs(cfg):
    """`start_values` by the inputs' names: {port input: value, "T_amb": value}."""
    return dict(
        zip((port_name(cfg.params.input.quantity), "T_amb"), start_values(cfg), strict=True)
    )


def fmu_model(cfg):
    """The config's model without the energy integrals (the FMU's outputs need none)."""
    return replace(cfg.model, energy=False)


def fmu_component(cfg):
    """The accumulator of the FMU's step: the `Component` of `fmu_model`, its derived
    parameters computed now, also while a program is being traced."""
    with jax.ensure_compile_time_eval():
        return Component(fmu_model(cfg), cfg.params, cfg.params.input.quantity)


def fmu_solver():
    """The FMU's fixed-step method with its Newton tolerance (`FMU_SOLVER`, `NEWTON_RTOL`)."""
    return implicit_solver(FMU_SOLVER, NEWTON_RTOL)


def _initial(acc: Component, u, t_amb):
    """The scaled initial state for the inputs `u` and `t_amb` (piston at rest)."""
    return acc.initial_state(u, t_amb) / acc.scales


def _advance(acc: Component, solver, packed):
    """One communication step, all of it compiled: `packed` is (y, t, dt, u, T_amb, substeps),
    `y` the scaled state at t; returns (y at t + dt, `OUTPUTS` there, ok) as one array. The
    inputs are held over the step; `substeps` fixed steps of `solver` (a float, cast here, so
    that one program serves every step size); `dt = 0` gives the outputs at y for new inputs."""
    n = len(acc.state_names)
    y, (t, dt, u, t_amb, substeps) = packed[:n], packed[n:]

    def rhs(t, y, args):
        return acc(y * acc.scales, u, t_amb).rates / acc.scales

    y1, ok, out = fixed_steps(
        solver,
        diffrax.ODETerm(rhs),
        t,
        t + dt,
        y,
        None,
        substeps.astype(jnp.int32),
        lambda y: _port_outputs(acc, y, u, t_amb),
    )
    ok = ok & (out[OUTPUTS.index("p_hyd")] >= 0.0)
    return jnp.concatenate([y1, out, ok.astype(y1.dtype)[None]])


class Stepper:
    """Co-simulation of one configured accumulator: `reset(time)` sets the initial state for
    the current inputs (piston at rest, docs/model.md), `step(t, dt)` advances it by one
    communication step with the current inputs `u` (line pressure or flow, `quantity`) and
    `t_amb` held, `outputs()` gives `OUTPUTS` at the current state and inputs.

    `key`: the config as text (the FMU's JSON), which keys the traced programs on disk so that
    a new process skips the tracing (`jaxacc.solve.compiled.compile_cached`); without it they
    are traced here.

    A step is one call of one compiled program (`_advance`), compiled here, once: the fixed-step
    L-stable `FMU_SOLVER` (Kvaerno3, as the monitor's transition) at internal steps of at
    most `internal_step` [s] (default `INTERNAL_STEP`), the outputs evaluated in the same call;
    the state stays a list of floats between calls. On the 6 +- 1 MPa line-pressure test case the
    FMU's p_hyd is within 2e-4 of the maximum pressure of `jaxacc simulate` at 1 ms steps
    (tests/test_fmu.py). Adaptive steps would resolve the ~2 kHz piston-on-oil mode (~15
    internal steps per 1 ms, measured) for accuracy that the held inputs do not have anyway."""

    def __init__(self, cfg, internal_step=None, key=None):
        self.quantity = cfg.params.input.quantity
        self._cfg = cfg
        self.internal_step = INTERNAL_STEP if internal_step is None else float(internal_step)
        solver = fmu_solver()
        self.u, self.t_amb = start_values(cfg)
        self.time = 0.0
        self.failed = None  # the time of a failed step, once one fails
        self._n = n = len(fmu_model(cfg).state_names)
        f = jnp.float64
        packed = np.zeros(n + 5)
        # the programs depend on the config (closed over) and the solver settings: with `key`
        # (the config as text) a fresh process loads them traced (`compile_cached`)
        key = None if key is None else f"{key}\n{self.quantity} {FMU_SOLVER} {NEWTON_RTOL}"

        def compile_(name, fn, *args):
            return compile_cached(f"fmu-{name}", fn, args, key)

        initial = lambda u, t_amb: _initial(self.component, u, t_amb)  # noqa: E731
        advance = lambda q: _advance(self.component, solver, q)  # noqa: E731
        self._advance = compile_("advance", advance, packed)
        self._initial = compile_("initial", initial, f(self.u), f(self.t_amb))
        self._state = [0.0] * n  # the scaled state at `time`, as floats
        self._out = None  # (u, T_amb, output values) at the current state, once known
        self._dt = self._substeps = None  # the last step size and its internal steps
        self.reset()

    @functools.cached_property
    def component(self):
        """The accumulator's `Component` (`fmu_component`): built only when a program is
        traced, so that an instance whose programs come from the cache skips it (about 1 s,
        mostly the gas mass)."""
        return fmu_component(self._cfg)

    def reset(self, time=0.0):
        """Initial state for the current inputs, at `time` [s]."""
        f = jnp.float64
        self._state = np.asarray(self._initial(f(self.u), f(self.t_amb))).tolist()
        self.time = float(time)
        self.failed = None
        self._out = None

    def _call(self, t, dt, substeps):
        """One call of the compiled step: the packed vector in (built from a list of floats), a
        list of floats out: fewer NumPy operations than writing into a kept buffer (0.4-0.6 us
        less per step of ~55 us, the same outputs; measured interleaved in one process)."""
        packed = np.array(self._state + [t, dt, self.u, self.t_amb, substeps])
        return np.asarray(self._advance(packed)).tolist()

    def step(self, t, dt):
        """Advance from t to t + dt; False (and the state kept at t) when the solve fails
        (Newton divergence, non-finite state or cavitation: p_hyd < 0) or when `dt` is
        negative or needs more internal steps than the program's int32 count holds."""
        if dt != self._dt:  # the internal steps of this step size, worked out once
            steps = dt / self.internal_step - 1e-9  # (NaN and inf fail the test below)
            if not (dt >= 0.0 and steps <= MAX_SUBSTEPS):  # ceil(steps) > MAX_SUBSTEPS
                self.failed = t
                return False
            self._dt, self._substeps = dt, max(1, math.ceil(steps))
        out = self._call(t, dt, self._substeps)
        n = self._n
        if not out[-1]:
            self.failed = t
            self._out = None
            return False
        self._state = out[:n]
        self._out = (self.u, self.t_amb, out[n:-1])
        self.time = t + dt
        return True

    def output_values(self):
        """`OUTPUTS` at the current state and inputs as a list of floats (SI), in that order:
        those of the last step while the inputs are the step's, else one call (`dt = 0`)."""
        out = self._out
        if out is None or out[0] != self.u or out[1] != self.t_amb:
            values = self._call(self.time, 0.0, 1)[self._n : -1]
            self._out = out = (self.u, self.t_amb, values)
        return out[2]

    def outputs(self):
        """`{name: value}` of `OUTPUTS` at the current state and inputs (SI)."""
        return dict(zip(OUTPUTS, self.output_values(), strict=True))


def fmu_config(cfg):
    """The config as the FMU carries it: the raw TOML tables with `[input]` replaced by a
    constant of the same quantity at the input's value at t = 0 (the FMU's inputs take the
    signal's place; a `csv` input's file is not needed), `[uncertainty]` dropped."""
    raw = {k: v for k, v in cfg.raw.items() if k not in ("input", "uncertainty")}
    kind = "pressure_step" if cfg.params.input.quantity == "pressure" else "flow_step"
    u0, t_amb = start_values(cfg)
    raw["input"] = {"kind": kind, "initial": u0, "final": u0, "time": 0.0}
    raw["ambient"] = {"temperature": t_amb}
    return raw


def _checked(config_path, out):
    """What both kinds of FMU start from: the FMU's config (`fmu_config`) as raw tables and
    loaded, and the FMU's path (default `<config name>.fmu`), its folder made."""
    from ..io.config import from_dict, load

    config_path = Path(config_path)
    raw = fmu_config(load(config_path))
    try:
        cfg = from_dict(raw, config_path.parent)  # what the FMU will load must load
    except ConfigError as e:
        raise ConfigError(f"{config_path}: {e}") from None
    out = Path(out) if out is not None else Path(f"{config_path.stem}.fmu")
    if out.suffix != ".fmu":
        raise JaxaccError(f"--out {out}: the FMU's file name must end in .fmu")
    out.parent.mkdir(parents=True, exist_ok=True)
    return raw, cfg, out


def export_fmu(config_path, out=None, native=False) -> Path:
    """Write the FMU of the config at `config_path` to `out` (default `<config name>.fmu` in the
    current folder) and return its path. `native`: the step as C code compiled into the FMU
    (`fmu_native`, needs a C compiler; the FMU runs without Python); otherwise pythonfmu's FMU
    that embeds Python (`pip install jaxacc[fmi]`)."""
    if native:
        from .fmu_native import build_native_fmu

        _, cfg, out = _checked(config_path, out)
        return build_native_fmu(cfg, out)
    try:
        from pythonfmu.builder import FmuBuilder

        from .fmu_binary import patch_fmu
    except ImportError:
        raise JaxaccError(
            "export-fmu needs pythonfmu and pyelftools: pip install 'jaxacc[fmi]' "
            "(or --native, with a C compiler)"
        ) from None
    raw, _, out = _checked(config_path, out)
    with tempfile.TemporaryDirectory(prefix="jaxacc_fmu_") as tmp:
        tmp = Path(tmp)
        script = tmp / "jaxacc_accumulator.py"
        script.write_text(Path(__file__).with_name("fmu_slave.py").read_text())
        (tmp / CONFIG_RESOURCE).write_text(json.dumps(raw, indent=1))
        path_before = list(sys.path)
        try:
            built = FmuBuilder.build_FMU(
                script, dest=out.resolve(), project_files=[tmp / CONFIG_RESOURCE]
            )
        finally:
            sys.path[:] = path_before  # the builder puts the script's folder on sys.path
            sys.modules.pop(script.stem, None)
    for name in patch_fmu(built):
        warnings.warn(
            f"{name}: not pythonfmu 0.7.0's Linux wrapper, whose exit crash export-fmu fixes "
            '(docs/system.md, "The host\'s exit"); left as it is',
            stacklevel=2,
        )
    return Path(built)
