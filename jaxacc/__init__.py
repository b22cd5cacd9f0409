"""jaxacc: a differentiable, batched simulator of piston-type hydro-pneumatic accumulators.

The model of Kinnunen et al. (piston accumulator: real-gas nitrogen, LuGre seal friction,
compressible fluid, two-regime orifice) on JAX, diffrax and equinox. float64 is switched on
when jaxacc is imported.
"""

import os

# diffrax checks its save times with `eqx.error_if`, which by default lowers to a host callback,
# and JAX never writes an executable with host callbacks to the persistent cache: the solve would
# recompile in every process. "nan" turns those checks into NaN poisoning (no callback). Set
# before equinox is imported; a value the user chose wins.
os.environ.setdefault("EQX_ON_ERROR", "nan")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
# JAX's persistent compilation cache, on by default in a user cache folder (JAXACC_CACHE_DIR to
# move it, JAXACC_CACHE_DIR="" to switch it off; JAX's own JAX_COMPILATION_CACHE_DIR wins).
_cache = os.environ.get(
    "JAXACC_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxacc", "jax")
)
if _cache and not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

from . import parameters as parameters  # noqa: E402
from .accumulator import Accumulator as Accumulator  # noqa: E402
from .component import Component as Component  # noqa: E402
from .component import PortResult as PortResult  # noqa: E402
from .config import Config as Config  # noqa: E402
from .config import load as load_config  # noqa: E402, F401 (public name)
from .errors import ConfigError as ConfigError  # noqa: E402
from .errors import DataError as DataError  # noqa: E402
from .errors import JaxaccError as JaxaccError  # noqa: E402
from .gas import BWR as BWR  # noqa: E402
from .gas import AbstractEquationOfState as AbstractEquationOfState  # noqa: E402
from .gas import IdealGas as IdealGas  # noqa: E402
from .parameters import Parameters as Parameters  # noqa: E402
from .solve import STATUS as STATUS  # noqa: E402
from .solve import Settings as Settings  # noqa: E402
from .solve import Solution as Solution  # noqa: E402
from .solve import energy_balance as energy_balance  # noqa: E402
from .solve import simulate as simulate  # noqa: E402
