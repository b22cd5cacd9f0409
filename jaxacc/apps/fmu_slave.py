"""The FMU's Python side: copied by `jaxacc.apps.fmu.export_fmu` into the FMU's resources as
`jaxacc_accumulator.py`, next to the config (`jaxacc_config.json`). pythonfmu's wrapper binary
imports it in the Python that the FMI tool embeds, which must have jaxacc installed.

Not imported by jaxacc itself (it needs pythonfmu at import).
"""

import json
import os
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

# The FMU is an application: it chooses the process-wide JAX settings jaxacc needs, as the CLI
# does (`jaxacc.setup.configure_process`: failed checks in compiled code as NaN, so that a failed
# step is a status and the compiled step can enter JAX's persistent cache; single-kernel solver
# loops; float64; the compilation cache), and runs CPU programs synchronously: a step is ~50 us
# of work, and handing it to JAX's dispatch thread and waiting for it costs more than that on a
# loaded machine (measured: ~170 us instead of ~60 us of CPU per step). JAX reads that setting
# when it creates its CPU client: a Python master that has used JAX before instantiating the FMU
# sets it itself (experiments/bench_fmu.py does).
os.environ.setdefault("EQX_ON_ERROR", "nan")

DESCRIPTIONS = {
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


class JaxaccAccumulator(Fmi2Slave):
    author = "jaxacc"
    description = "Piston-type hydro-pneumatic accumulator (jaxacc, Kinnunen et al. model)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        import jax

        from jaxacc.setup import configure_process

        configure_process()
        jax.config.update("jax_cpu_enable_async_dispatch", False)
        from jaxacc.apps.fmu import CONFIG_RESOURCE, OUTPUTS, Stepper, port_name
        from jaxacc.io.config import from_dict

        resources = Path(self.resources)
        text = (resources / CONFIG_RESOURCE).read_text()
        cfg = from_dict(json.loads(text), resources)
        self._port = port_name(cfg.params.input.quantity)
        p = cfg.params
        self._start = {
            self._port: float(p.input(0.0)),
            "T_amb": float(p.input.ambient_temperature(0.0, p.ambient)),
        }
        # pythonfmu instantiates the class once while building the FMU, to write
        # modelDescription.xml; only a real instance compiles (once, here) and simulates.
        self._stepper = None if self.instance_name == "dummyInstance" else Stepper(cfg, key=text)
        self._values = None
        for name in (self._port, "T_amb"):
            self.register_variable(
                Real(
                    name,
                    causality=Fmi2Causality.input,
                    variability=Fmi2Variability.continuous,
                    description=DESCRIPTIONS[name],
                    getter=lambda n=name: self._get_input(n),
                    setter=lambda value, n=name: self._set_input(n, value),
                )
            )
        for name in OUTPUTS:
            if name == self._port:
                continue  # a flow-input FMU takes q as its input
            self.register_variable(
                Real(
                    name,
                    causality=Fmi2Causality.output,
                    variability=Fmi2Variability.continuous,
                    description=DESCRIPTIONS[name],
                    getter=lambda n=name: self._get_output(n),
                )
            )

    def _get_input(self, name):
        if self._stepper is None:
            return self._start[name]
        return self._stepper.u if name == self._port else self._stepper.t_amb

    def _set_input(self, name, value):
        if self._stepper is None:
            self._start[name] = float(value)
            return
        if name == self._port:
            self._stepper.u = float(value)
        else:
            self._stepper.t_amb = float(value)
        self._values = None  # q and the friction force feed through from the inputs

    def _get_output(self, name):
        if self._stepper is None:
            return 0.0
        if self._values is None:
            self._values = self._stepper.outputs()
        return self._values[name]

    def exit_initialization_mode(self):
        # The initial state follows from the inputs the master has set by now (docs/model.md).
        self._stepper.reset(self._stepper.time)
        self._values = None

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._stepper is not None:
            self._stepper.time = float(start_time)

    def do_step(self, current_time, step_size):
        ok = self._stepper.step(current_time, step_size)
        self._values = None
        return ok
