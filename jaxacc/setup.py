"""Process-wide settings, switched on by the caller, never by `import jaxacc`.

A library must not change how the rest of a program computes or reports errors, so importing
jaxacc sets nothing. The `jaxacc` command (`jaxacc.cli.main`) and the test suite
(`tests/conftest.py`) call `configure_process()`; API users call the pieces they want:

- `enable_float64()`: JAX computes in float32 unless told otherwise; the model needs float64
  (pressures of 1e7 Pa next to fluid compressions of 1e-3 Pa per step). `simulate` and
  `config.load` check it (`require_float64`) and raise with this fix in the message.
- `enable_compilation_cache(path=None)`: JAX's persistent compilation cache in `path`
  (default `$JAXACC_CACHE_DIR`, else `~/.cache/jaxacc/jax`), so a new process skips the XLA
  compile of a solve it compiled before (and `jaxacc.compiled` can also skip the tracing).
  The solve only enters the cache when equinox was imported with `EQX_ON_ERROR=nan`: diffrax
  checks its save times with `eqx.error_if`, which by default lowers to a host callback, and
  JAX never writes an executable with host callbacks to the persistent cache. Setting that
  variable changes how *all* equinox code in the process reports runtime errors (NaN instead
  of an exception), so it is the caller's choice: the CLI and the tests make it, before
  equinox is imported.
"""

import logging
import os
import sys

import jax

_FIX = (
    "call jaxacc.enable_float64() (or jax.config.update('jax_enable_x64', True)) "
    "before loading a config or simulating"
)


def enable_float64():
    """Switch JAX to float64 for the whole process (`jax_enable_x64`); jaxacc needs it."""
    jax.config.update("jax_enable_x64", True)


def require_float64(what):
    """Raise a RuntimeError naming the fix unless float64 is on (`what` names the caller)."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(f"{what} needs float64, which is off in this process: {_FIX}")


def default_cache_dir():
    """`$JAXACC_CACHE_DIR` if set ("" means no cache: returns None), else
    `~/.cache/jaxacc/jax`."""
    path = os.environ.get(
        "JAXACC_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxacc", "jax")
    )
    return path or None


def enable_compilation_cache(path=None):
    """Switch on JAX's persistent compilation cache in `path` (default `default_cache_dir()`)
    for every compile (no minimum compile time); returns the folder, or None when switched off
    (`JAXACC_CACHE_DIR=""`). `JAX_COMPILATION_CACHE_DIR`, JAX's own variable, wins when set.

    The solve itself is cached only under `EQX_ON_ERROR=nan` (module docstring); without it a
    note is logged and every process compiles the solve again.
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    path = default_cache_dir() if path is None else os.fspath(path)
    if not path:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if os.environ.get("EQX_ON_ERROR") != "nan":
        logging.getLogger(__name__).info(
            "EQX_ON_ERROR is not 'nan': compiled solves hold host callbacks and are not "
            "written to the persistent cache (set it before importing equinox)"
        )
    return path


def configure_process():
    """What the `jaxacc` command and the tests do at start-up: `EQX_ON_ERROR=nan` (unless the
    environment sets it; effective only before equinox is imported), float64, and the
    compilation cache of `default_cache_dir()`."""
    if "equinox" not in sys.modules:  # afterwards the variable would claim what is not so
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    enable_float64()
    return enable_compilation_cache()
