"""An FMI 2.0 co-simulation FMU of a configured accumulator (SPEC section 6, `jaxacc export-fmu`).

Two parts:

- `Stepper`: the co-simulation itself, independent of any FMI library. It compiles one solve of
  the accumulator over a communication step when it is created, keeps the state between steps,
  and integrates each step with the same implicit solver and tolerances as `jaxacc simulate`
  (`[simulation]` solver, rtol, atol, max_steps) on the same vector field (`Component`, which
  calls `Accumulator.evaluate_port`), with the inputs held over the step (zero-order hold, the
  usual co-simulation semantics; the FMU does not interpolate inputs).
- `export_fmu`: packs the config and `fmu_slave.py` (a `pythonfmu.Fmi2Slave` that drives a
  `Stepper`) into an FMU with pythonfmu's binaries.

The FMU embeds Python: the machine that runs it needs a Python with jaxacc (and its
dependencies) importable, the same Python whose shared library the FMI tool loads. pythonfmu ships
the FMI wrapper binaries for linux64 and win64. The compile at instantiation takes seconds; with
JAX's persistent compilation cache (see `jaxacc/__init__.py`) a second instantiation is faster.
"""

import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, JaxaccError
from ..solve import implicit_solver
from ..solve.component import Component

CONFIG_RESOURCE = "jaxacc_config.json"  # the config inside the FMU's resources folder
OUTPUTS = ("p_hyd", "q", "x", "v", "p_gas", "T_gas", "F_friction")


def port_name(quantity):
    """The FMU's port input: `p_line` [Pa] for a pressure-input config, `q` [m^3/s] for a flow
    input (then `q` is an input, not an output)."""
    return "p_line" if quantity == "pressure" else "q"


def _advance(acc: Component, y, t0, t1, u, t_amb, solver, controller, max_steps):
    """Integrate the scaled state `y` from t0 to t1 with the port input `u` and ambient
    temperature `t_amb` held. Returns (y at t1, ok)."""

    def rhs(t, y, args):
        return acc(y * acc.scales, u, t_amb).rates / acc.scales

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        solver,
        t0,
        t1,
        t1 - t0,
        y,
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
    )
    y1 = sol.ys[-1]
    p_hyd = y1[acc.model.index("p_hyd")] * acc.scales[acc.model.index("p_hyd")]
    ok = (sol.result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(y1)) & (p_hyd >= 0.0)
    return y1, ok


def _outputs(acc: Component, y, u, t_amb):
    """The FMU's outputs at the scaled state `y` and the current inputs."""
    phys = y * acc.scales
    res = acc(phys, u, t_amb)
    s = dict(zip(acc.state_names, phys, strict=True))
    return jnp.stack(
        [
            s["p_hyd"],
            res.q,
            s["x"],
            s["v"],
            res.outputs["p_gas"],
            s["T_gas"],
            res.outputs["F_friction"],
        ]
    )


class Stepper:
    """Co-simulation of one configured accumulator: `reset(u0, T_amb0)` sets the initial state
    (piston at rest, SPEC section 1), `step(t, dt)` advances it by one communication step with
    the current inputs `u` (line pressure or flow, `quantity`) and `t_amb` held, `outputs()`
    gives `OUTPUTS` at the current state and inputs. Both compiled functions are compiled here,
    once, so that no step pays a compile."""

    def __init__(self, cfg):
        self.quantity = cfg.params.input.quantity
        model = replace(cfg.model, energy=False)  # the FMU's outputs need no energy integrals
        self.component = Component(model, cfg.params, self.quantity)
        s = cfg.settings
        solver = implicit_solver(s.solver, s.rtol)
        controller = diffrax.PIDController(rtol=s.rtol, atol=s.atol)
        p = cfg.params
        self.u = float(p.input(0.0))
        self.t_amb = float(p.input.ambient_temperature(0.0, p.ambient))
        self.time = 0.0
        self.failed = None  # the time of a failed step, once one fails
        f = jnp.float64
        y = jnp.zeros(len(model.state_names), f)

        def advance(acc, y, t0, t1, u, t_amb):
            return _advance(acc, y, t0, t1, u, t_amb, solver, controller, s.max_steps)

        def initial(acc, u, t_amb):
            return acc.initial_state(u, t_amb) / acc.scales

        acc, u, t_amb = self.component, f(self.u), f(self.t_amb)
        self._advance = jax.jit(advance).lower(acc, y, f(0.0), f(1e-3), u, t_amb).compile()
        self._outputs = jax.jit(_outputs).lower(acc, y, u, t_amb).compile()
        self._initial = jax.jit(initial).lower(acc, u, t_amb).compile()
        self.reset()

    def reset(self, time=0.0):
        """Initial state for the current inputs, at `time` [s]."""
        f = jnp.float64
        self.y = self._initial(self.component, f(self.u), f(self.t_amb))
        self.time = float(time)
        self.failed = None

    def step(self, t, dt):
        """Advance from t to t + dt; False (and the state kept at t) when the solve fails
        (step limit, Newton divergence, non-finite state or cavitation: p_hyd < 0)."""
        f = jnp.float64
        y1, ok = self._advance(self.component, self.y, f(t), f(t + dt), f(self.u), f(self.t_amb))
        if not bool(ok):
            self.failed = t
            return False
        self.y, self.time = y1, t + dt
        return True

    def outputs(self):
        """`{name: value}` of `OUTPUTS` at the current state and inputs (SI)."""
        f = jnp.float64
        values = np.asarray(self._outputs(self.component, self.y, f(self.u), f(self.t_amb)))
        return dict(zip(OUTPUTS, values.tolist(), strict=True))


def fmu_config(cfg):
    """The config as the FMU carries it: the raw TOML tables with `[input]` replaced by a
    constant of the same quantity at the input's value at t = 0 (the FMU's inputs take the
    signal's place; a `csv` input's file is not needed), `[uncertainty]` dropped."""
    raw = {k: v for k, v in cfg.raw.items() if k not in ("input", "uncertainty")}
    p = cfg.params
    kind = "pressure_step" if p.input.quantity == "pressure" else "flow_step"
    u0 = float(p.input(0.0))
    raw["input"] = {"kind": kind, "initial": u0, "final": u0, "time": 0.0}
    raw["ambient"] = {"temperature": float(p.input.ambient_temperature(0.0, p.ambient))}
    return raw


def export_fmu(config_path, out=None) -> Path:
    """Write the FMU of the config at `config_path` to `out` (default `<config name>.fmu` in the
    current folder) and return its path. Needs pythonfmu (`pip install jaxacc[fmi]`)."""
    from ..io.config import from_dict, load

    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError:
        raise JaxaccError(
            "export-fmu needs pythonfmu: pip install 'jaxacc[fmi]' (or pip install pythonfmu)"
        ) from None
    config_path = Path(config_path)
    cfg = load(config_path)
    raw = fmu_config(cfg)
    try:
        from_dict(raw, config_path.parent)  # what the FMU will load must load
    except ConfigError as e:
        raise ConfigError(f"{config_path}: {e}") from None
    out = Path(out) if out is not None else Path(f"{config_path.stem}.fmu")
    if out.suffix != ".fmu":
        raise JaxaccError(f"--out {out}: the FMU's file name must end in .fmu")
    out.parent.mkdir(parents=True, exist_ok=True)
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
    return Path(built)
