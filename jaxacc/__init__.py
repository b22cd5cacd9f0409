"""jaxacc: a differentiable, batched simulator of piston-type hydro-pneumatic accumulators.

The model of Kinnunen et al. (piston accumulator: real-gas nitrogen, LuGre seal friction,
compressible fluid, two-regime orifice) on JAX, diffrax and equinox.

Importing jaxacc changes no process-wide setting. It needs float64: call
`jaxacc.enable_float64()` first (`simulate` and `load_config` raise with this fix otherwise);
`jaxacc.enable_compilation_cache()` opts in to the persistent compilation cache;
`jaxacc.configure_process()`, called before anything else runs on JAX, does what the `jaxacc`
command does: float64, the cache, `EQX_ON_ERROR=nan`, single-kernel solver loops on the CPU
(~7x faster simulations) and XLA:CPU's faster-compiling emitter (see `jaxacc.setup` for each and
why).

The public names below are imported on first use (PEP 562), so that `jaxacc.apps.cli` can set
`EQX_ON_ERROR` before anything imports equinox: `import jaxacc` alone imports only `jax`.
"""

import importlib
from typing import TYPE_CHECKING

from .setup import configure_process as configure_process
from .setup import enable_compilation_cache as enable_compilation_cache
from .setup import enable_float64 as enable_float64

# public name -> (module, attribute); the module of a submodule name is itself
_PUBLIC = {
    "parameters": (".physics.parameters", None),
    "Accumulator": (".physics.accumulator", "Accumulator"),
    "Component": (".solve.component", "Component"),
    "PortResult": (".solve.component", "PortResult"),
    "Config": (".io.config", "Config"),
    "load_config": (".io.config", "load"),
    "ConfigError": (".errors", "ConfigError"),
    "DataError": (".errors", "DataError"),
    "JaxaccError": (".errors", "JaxaccError"),
    "BWR": (".physics.gas", "BWR"),
    "AbstractEquationOfState": (".physics.gas", "AbstractEquationOfState"),
    "IdealGas": (".physics.gas", "IdealGas"),
    "Parameters": (".physics.parameters", "Parameters"),
    "STATUS": (".solve", "STATUS"),
    "Status": (".solve", "Status"),
    "Settings": (".solve", "Settings"),
    "Solution": (".solve", "Solution"),
    "energy_balance": (".solve", "energy_balance"),
    "simulate": (".solve", "simulate"),
}

# a literal list, so that static analysers read it (tests/test_layers.py checks it)
__all__ = [
    "configure_process",
    "enable_compilation_cache",
    "enable_float64",
    "parameters",
    "Accumulator",
    "Component",
    "PortResult",
    "Config",
    "load_config",
    "ConfigError",
    "DataError",
    "JaxaccError",
    "BWR",
    "AbstractEquationOfState",
    "IdealGas",
    "Parameters",
    "STATUS",
    "Status",
    "Settings",
    "Solution",
    "energy_balance",
    "simulate",
]


def __getattr__(name):
    if name not in _PUBLIC:
        raise AttributeError(f"module 'jaxacc' has no attribute {name!r}")
    module, attr = _PUBLIC[name]
    mod = importlib.import_module(module, __name__)
    value = mod if attr is None else getattr(mod, attr)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))


if TYPE_CHECKING:  # static analysers see the names as plain imports
    from .errors import ConfigError as ConfigError
    from .errors import DataError as DataError
    from .errors import JaxaccError as JaxaccError
    from .io.config import Config as Config
    from .io.config import load as load_config
    from .physics import parameters as parameters
    from .physics.accumulator import Accumulator as Accumulator
    from .physics.gas import BWR as BWR
    from .physics.gas import AbstractEquationOfState as AbstractEquationOfState
    from .physics.gas import IdealGas as IdealGas
    from .physics.parameters import Parameters as Parameters
    from .solve import STATUS as STATUS
    from .solve import Settings as Settings
    from .solve import Solution as Solution
    from .solve import Status as Status
    from .solve import energy_balance as energy_balance
    from .solve import simulate as simulate
    from .solve.component import Component as Component
    from .solve.component import PortResult as PortResult
