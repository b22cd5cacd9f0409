"""Process-wide settings, switched on by the caller, never by `import jaxacc`.

A library must not change how the rest of a program computes or reports errors, so importing
jaxacc sets nothing. The `jaxacc` command (`jaxacc.apps.cli.main`) and the test suite
(`tests/conftest.py`) call `configure_process()`; API users call it too, or the pieces they want:

- `enable_float64()`: JAX computes in float32 unless told otherwise; the model needs float64
  (pressures of 1e7 Pa next to fluid compressions of 1e-3 Pa per step). `simulate` and
  `config.load` check it (`require_float64`) and raise with this fix in the message.
- `enable_compilation_cache(path=None)`: JAX's persistent compilation cache in `path`
  (default `$JAXACC_CACHE_DIR`, else `~/.cache/jaxacc/jax`), so a new process skips the XLA
  compile of a solve it compiled before (and `jaxacc.solve.compiled` can also skip the tracing).
  The solve only enters the cache when equinox was imported with `EQX_ON_ERROR=nan`: diffrax
  checks its save times with `eqx.error_if`, which by default lowers to a host callback, and
  JAX never writes an executable with host callbacks to the persistent cache. Setting that
  variable changes how *all* equinox code in the process reports runtime errors (NaN instead
  of an exception), so it is the caller's choice: the CLI and the tests make it, before
  equinox is imported.
- `enable_small_loop_kernels()`: lets XLA:CPU compile each solver loop into one kernel. XLA:CPU
  runs a program as a sequence of kernels, one per fused operation; a step of this 5-state
  model is ~5600 of them under vmap, each ~0.45 us of dispatch and call overhead for a few
  nanoseconds of arithmetic (measured with `jax.profiler` on the batched solve). XLA's
  `SmallWhileLoopHoistingPass` compiles a while loop whose body has no custom call, dot or
  scatter into a single kernel, but only below `xla_cpu_small_while_loop_byte_threshold`
  bytes accessed (default 1024): this raises the threshold through `XLA_FLAGS`, which XLA
  reads once, when JAX first initialises its CPU backend. The solver is written to qualify
  (`jaxacc.solve.linalg`). Measured on the 100 mm flow sine, 62.5 s at rtol 1e-5: one simulation
  ~7x faster (docs/performance.md). No effect on GPU.
- `enable_fast_cpu_compile()`: XLA:CPU emits its fused kernels with its classic elemental
  emitter instead of the newer MLIR fusion emitters (`xla_cpu_use_fusion_emitters=false`, also
  through `XLA_FLAGS`; only for the jaxlib release it was measured on, `FAST_COMPILE_JAXLIB`).
  Measured on `configs/piston_100mm.toml`: the simulation programs compute the same samples to
  the last bit (tests/test_setup.py) in the same run time; the forward-mode sensitivities and
  the fit's Jacobians differ at round-off; XLA's compile takes 21-36 % less CPU (one
  simulation's 8.0 -> 5.5 s; docs/performance.md, "Session 8"). No effect on GPU.
"""

import logging
import os
import sys

import jax

_FIX = (
    "call jaxacc.enable_float64() (or jax.config.update('jax_enable_x64', True)) "
    "before loading a config or simulating"
)


def enable_float64() -> None:
    """Switch JAX to float64 for the whole process (`jax_enable_x64`); jaxacc needs it."""
    jax.config.update("jax_enable_x64", True)


def require_float64(what: str) -> None:
    """Raise a RuntimeError naming the fix unless float64 is on (`what` names the caller)."""
    if not jax.config.read("jax_enable_x64"):
        raise RuntimeError(f"{what} needs float64, which is off in this process: {_FIX}")


def default_cache_dir():
    """`$JAXACC_CACHE_DIR` if set ("" means no cache: returns None), else
    `~/.cache/jaxacc/jax`."""
    path = os.environ.get(
        "JAXACC_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxacc", "jax")
    )
    return path or None


def enable_compilation_cache(path: str | os.PathLike[str] | None = None) -> str | None:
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


SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
FUSION_EMITTERS_OPTION = "xla_cpu_use_fusion_emitters"
# XLA aborts the process on a flag name it does not know, and `xla_cpu_use_fusion_emitters`
# lives only while XLA:CPU moves to its new emitters (the classic runtime's switch was removed
# in jax 0.7): it is set only for the jaxlib release it was measured on
FAST_COMPILE_JAXLIB = (0, 10)


def _backends_initialized():
    try:
        from jax._src import xla_bridge

        return xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):  # a JAX without it: assume the worst
        return True


def _xla_option(flags, name):
    """The value that the last `--name=value` of `flags` (an `XLA_FLAGS` string) sets, "true"
    for a bare `--name`, or None when it sets none (XLA takes the last of repeated flags)."""
    value = None
    for token in flags.split():
        key, sep, rest = token.lstrip("-").partition("=")
        if key == name:
            value = rest if sep else "true"
    return value


def _add_xla_flag(name, value, in_force, too_late, unknown=None):
    """Append `--name=value` to `XLA_FLAGS` and return True, unless the variable already sets
    `name` (the caller's choice wins: returns `in_force(its value)`), or `unknown` is given
    (a note why this XLA may not know the flag: logged, returns False), or JAX's backends are
    initialised (XLA has read its flags: logs the note `too_late`, returns False)."""
    flags = os.environ.get("XLA_FLAGS", "")
    given = _xla_option(flags, name)
    if given is not None:
        return in_force(given)
    if unknown is not None:
        logging.getLogger(__name__).info("%s", unknown)
        return False
    if _backends_initialized():
        logging.getLogger(__name__).info(
            "JAX's backends are initialised: XLA has read XLA_FLAGS, so %s", too_late
        )
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --{name}={value}".strip()
    return True


def enable_small_loop_kernels(byte_threshold: int = 1 << 30) -> bool:
    """Raise XLA:CPU's size limit for compiling a while loop into one kernel to
    `byte_threshold` bytes (module docstring), through `XLA_FLAGS`. Returns True when the flag
    is in force for this process's CPU backend. Does nothing (and returns False) when
    `XLA_FLAGS` already sets `xla_backend_extra_options` (the caller's choice wins) or when JAX
    has already initialised its backends (XLA has read its flags; a note is logged)."""
    return _add_xla_flag(
        "xla_backend_extra_options",
        f"{SMALL_LOOP_OPTION}={int(byte_threshold)}",
        lambda given: SMALL_LOOP_OPTION in given,
        "the solver loops run kernel by kernel in this process (call "
        "enable_small_loop_kernels() first)",
    )


def enable_fast_cpu_compile() -> bool:
    """XLA:CPU's classic kernel emitter instead of its MLIR fusion emitters (module docstring),
    through `XLA_FLAGS`: the same results (to round-off), compiled with 21-36 % less CPU.
    Returns True when the flag is in force for this process's CPU backend. Does nothing (and
    returns False) when `XLA_FLAGS` already sets `xla_cpu_use_fusion_emitters` (the caller's
    choice wins: True if it is false), when JAX has already initialised its backends, or with
    a jaxlib other than the `FAST_COMPILE_JAXLIB` release, which may not know the flag (a note
    is logged)."""
    from importlib.metadata import version

    jaxlib = version("jaxlib")
    measured = tuple(int(part) for part in jaxlib.split(".")[:2]) == FAST_COMPILE_JAXLIB
    return _add_xla_flag(
        FUSION_EMITTERS_OPTION,
        "false",
        lambda given: given.lower() in ("false", "0"),
        "XLA compiles with its default emitters in this process (call "
        "enable_fast_cpu_compile() first)",
        unknown=None
        if measured
        else f"jaxlib {jaxlib}: {FUSION_EMITTERS_OPTION} is set only for jaxlib "
        f"{'.'.join(map(str, FAST_COMPILE_JAXLIB))}.x (an unknown flag would abort XLA)",
    )


def configure_process() -> str | None:
    """What the `jaxacc` command and the tests do at start-up: `EQX_ON_ERROR=nan` (unless the
    environment sets it; effective only before equinox is imported), single-kernel solver
    loops and XLA:CPU's faster-compiling emitter (both effective only before JAX initialises
    its backends), float64, and the compilation cache of `default_cache_dir()`. Returns the
    cache folder (None: no cache)."""
    if "equinox" not in sys.modules:  # afterwards the variable would claim what is not so
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    enable_small_loop_kernels()
    enable_fast_cpu_compile()
    enable_float64()
    return enable_compilation_cache()
