"""The FMU's Python side: copied by `jaxacc.apps.fmu.export_fmu` into the FMU's resources as
`jaxacc_accumulator.py`, next to the config (`jaxacc_config.json`). pythonfmu's wrapper binary
imports it in the Python that the FMI tool embeds, which must have jaxacc installed.

Not imported by jaxacc itself (it needs pythonfmu at import).
"""

import ctypes
import json
import threading
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

ASYNC_WARNING = (
    "JAX's CPU client in this process was started with async dispatch (before the FMU was "
    "instantiated): each doStep costs about twice the CPU. Call "
    "jax.config.update('jax_cpu_enable_async_dispatch', False) before the master's first use "
    "of JAX"
)


def configure_process():
    """The process-wide settings of an instantiated FMU, which is an application inside its
    host's process: those of the `jaxacc` command (`jaxacc.setup.configure_process`: failed
    checks in compiled code as NaN, so that a failed step is a status and the compiled step can
    enter JAX's persistent cache; single-kernel solver loops; the faster-compiling emitter;
    float64; the compilation cache),
    and JAX's CPU programs run in the calling thread (`jax_cpu_enable_async_dispatch` off): a
    step is ~30 us of compiled work, and handing it to a worker thread and waiting for it
    doubles the CPU per step (docs/system.md, "The FMU"). JAX reads that setting, and XLA its
    flags, once, when its CPU client starts: in a host that used JAX before (a Python master)
    they are the host's own. Not done by pythonfmu's build-time instance (`export_fmu`), which
    runs in the exporting process."""
    import jax

    from jaxacc.setup import configure_process as jaxacc_process

    jaxacc_process()
    jax.config.update("jax_cpu_enable_async_dispatch", False)


_KEPT = threading.local()  # `kept` is set in a thread state that `keep_thread_state` kept


def keep_thread_state():
    """Keep the calling thread's Python thread state for the rest of the process.

    pythonfmu's wrapper runs every FMI call (setReal, doStep, getReal) inside
    `PyGILState_Ensure()` ... `PyGILState_Release()`. In a thread that Python did not start (a
    C or C++ master's thread: an HIL rig, a co-simulation tool) that pair creates a new thread
    state at each call and deletes it at its end, and what Python and the libraries keep per
    thread state is built again every time: measured in a minimal C master
    (`experiments/bench_fmu.py --c-master`), a step (setReal + doStep + getReal) then costs
    1.7-3x the thread CPU (docs/system.md, "The FMU"). One extra `PyGILState_Ensure()`,
    never released, keeps the thread state: pythonfmu's `Release` no longer reaches the count
    that deletes it. In a thread Python started (fmpy's master) the state is kept anyway and
    this only raises the count. The FMU's effect on its host: each thread that calls the FMU
    keeps a Python thread state (some 20 kB with its frame stack) until the process ends, also
    after the FMU is freed.
    Whether it was kept is a `threading.local` flag, which lives and dies with the thread state."""
    if not getattr(_KEPT, "kept", False):
        ctypes.pythonapi.PyGILState_Ensure()
        _KEPT.kept = True


class JaxaccAccumulator(Fmi2Slave):
    author = "jaxacc"
    description = "Piston-type hydro-pneumatic accumulator (jaxacc, Kinnunen et al. model)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu instantiates the class once while building the FMU, to write
        # modelDescription.xml; only a real instance sets up the process, compiles (once, here)
        # and simulates.
        real = self.instance_name != "dummyInstance"
        if real:
            keep_thread_state()
            configure_process()
        from jaxacc.apps.fmu import (  # after configure_process, which precedes JAX's start
            CONFIG_RESOURCE,
            DESCRIPTIONS,
            OUTPUTS,
            Stepper,
            cpu_dispatch_is_synchronous,
            fmu_variables,
            port_name,
            start_inputs,
        )
        from jaxacc.io.config import from_dict

        resources = Path(self.resources)
        text = (resources / CONFIG_RESOURCE).read_text()
        cfg = from_dict(json.loads(text), resources)
        self._port = port_name(cfg.params.input.quantity)
        self._start = start_inputs(cfg)
        self._stepper = Stepper(cfg, key=text) if real else None
        self.synchronous = cpu_dispatch_is_synchronous() if real else None
        if self.synchronous is False:
            self.log(ASYNC_WARNING, Fmi2Status.warning)
        for name, causality in fmu_variables(cfg.params.input.quantity):
            if causality == "input":
                variable = Real(
                    name,
                    causality=Fmi2Causality.input,
                    variability=Fmi2Variability.continuous,
                    description=DESCRIPTIONS[name],
                    getter=lambda n=name: self._get_input(n),
                    setter=lambda value, n=name: self._set_input(n, value),
                )
            else:
                i = OUTPUTS.index(name)
                variable = Real(
                    name,
                    causality=Fmi2Causality.output,
                    variability=Fmi2Variability.continuous,
                    description=DESCRIPTIONS[name],
                    getter=lambda i=i: self._get_output(i),
                )
            self.register_variable(variable)
        # value reference -> index into `Stepper.output_values()`, for get_real
        self._slot = {
            vr: OUTPUTS.index(v.name)
            for vr, v in self.vars.items()
            if v.causality == Fmi2Causality.output
        }

    def _get_input(self, name):
        if self._stepper is None:
            return self._start[name]
        return self._stepper.u if name == self._port else self._stepper.t_amb

    def _set_input(self, name, value):
        if self._stepper is None:
            self._start[name] = float(value)
        elif name == self._port:
            self._stepper.u = float(value)
        else:
            self._stepper.t_amb = float(value)

    def _get_output(self, i):
        return 0.0 if self._stepper is None else self._stepper.output_values()[i]

    def get_real(self, vrs):
        """pythonfmu's `get_real` without a Python getter per output: the outputs come from the
        one list of the last step (`Stepper.output_values`; q and the friction force feed
        through from the inputs, so new inputs give one call at `dt = 0`)."""
        if self._stepper is None:
            return super().get_real(vrs)
        values = None
        refs = []
        for vr in vrs:
            i = self._slot.get(vr)
            if i is None:
                refs.append(float(self.vars[vr].getter()))  # an input
            else:
                if values is None:
                    values = self._stepper.output_values()
                refs.append(values[i])
        return refs

    def exit_initialization_mode(self):
        # The initial state follows from the inputs the master has set by now (docs/model.md).
        keep_thread_state()
        self._stepper.reset(self._stepper.time)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._stepper is not None:
            self._stepper.time = float(start_time)

    def do_step(self, current_time, step_size):
        keep_thread_state()  # a master may step from another thread than it instantiated in
        return self._stepper.step(current_time, step_size)
