"""Programs for a fresh process: the traced program kept on disk, so start-up skips tracing.

JAX's persistent compilation cache (`jaxacc.enable_compilation_cache`, which the `jaxacc`
command switches on) saves the XLA compile, but a new process must still trace and lower
diffrax's solve to compute the cache key: 3-4 s for one simulation, 10-25 s for a batched solve
or its forward-mode sensitivities on a 2-core machine (measured), most of a warm command.
`jax.export` serialises the lowered program; `filter_cached` (one simulation, `simulate_cached`;
a sweep or Monte Carlo block, `jaxacc.studies.batch`; the sensitivities) and `compile_cached`
(the FMU's programs) write it next to the compilation cache on first use and load it
afterwards, and compiling the loaded program then hits the persistent cache (no tracing, no
XLA compile). The file name hashes everything the program depends on: the static structure of
its arguments, the shapes of their arrays, the jaxacc sources and the versions of JAX and its
libraries. Without a cache folder, without `flatbuffers` (needed by `jax.export`
serialisation) or when exporting fails, it is plain `eqx.filter_jit`. Exporting fails when the
program holds host callbacks, i.e. with `EQX_ON_ERROR=raise`, which is equinox's default unless
the process sets `EQX_ON_ERROR=nan` before importing it (the `jaxacc` command does; see
`jaxacc/setup.py`).
"""

import functools
import hashlib
import logging
import os
import pickle
import sys
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from importlib import metadata
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
from jax import export

from .solution import Solution
from .solver import PRIMAL, simulate

_LIBRARIES = ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax")


def compiling(what):
    """The progress line every command shows before a compile that may take minutes (`what`
    is being compiled), through the `announce` callback the commands pass down."""
    return f"compiling {what} (a first run takes up to minutes; the compilation cache keeps it)..."


def _folder():
    """`<compilation cache folder>/exported`, or None when the cache is switched off."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache) / "exported" if cache else None


@functools.cache
def _source_hash(package=None):
    """Hash of every module of the package folder `package` (default: jaxacc's; its
    subpackages included; a one-file module's path: that file), so that an exported program
    never outlives a change of the code that traced it."""
    h = hashlib.sha256()
    package = Path(__file__).resolve().parents[1] if package is None else package
    if package.is_file():
        return hashlib.sha256(package.read_bytes()).hexdigest()
    for f in sorted(package.rglob("*.py")):
        h.update(f.relative_to(package).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _caller_hash(fn):
    """`_source_hash` of the top-level package that defines `fn` when that is not jaxacc (the
    fit's programs live in `fitting`), "" otherwise: its sources key the program too."""
    top = sys.modules.get(getattr(fn, "__module__", "").partition(".")[0])
    path = getattr(top, "__file__", None)
    if top is None or top is sys.modules[__name__.partition(".")[0]] or path is None:
        return ""
    path = Path(path).resolve()
    return _source_hash(path.parent if path.name == "__init__.py" else path)


@functools.cache
def _versions():
    out = []
    for name in _LIBRARIES:
        try:
            out.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name}=?")
    return out


def _key(parts):
    """Hash of `parts` (strings) and of everything else a traced program depends on: the
    library versions, the jaxacc sources, the backend and the process settings."""
    key = "\n".join(
        [
            *parts,
            *_versions(),
            _source_hash(),
            jax.default_backend(),
            str(jax.config.jax_enable_x64),
            os.environ.get("EQX_ON_ERROR", ""),
        ]
    )
    return hashlib.sha256(key.encode()).hexdigest()[:32]


def _load_or_export(path, export_fn):
    """The pickled `(serialised program, extra)` at `path`, written by `export_fn()` first when
    it is not there (atomically: a concurrent reader never sees half a file)."""
    if path.exists():
        with open(path, "rb") as f:
            return pickle.load(f)
    record = export_fn()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
    with open(tmp, "wb") as f:
        pickle.dump(record, f)
    os.replace(tmp, path)
    return record


def compile_cached(name, fn, args, key):
    """`jax.jit(fn)`, compiled now for `args`' shapes, for a function of arrays `fn` whose
    program depends on nothing but those shapes and the string `key` (what `fn` closes over,
    e.g. a config), with the traced program kept on disk like `simulate_cached`'s: a fresh
    process then skips the tracing, and the XLA compile hits the persistent compilation cache.

    A jitted function, not `.lower().compile()`'s executable: calling an executable goes
    through Python (~42 us per call, measured), the jitted function's C++ fast path costs ~15 us
    (thread CPU, loaded 2-core machine, 18 float64 in and out): the per-call floor of a
    real-time caller (`jaxacc.apps.fmu.Stepper`, one call per communication step).
    `key = None`: nothing kept on disk (traced here)."""
    folder = None if key is None else _folder()
    if folder is not None:
        shapes = [f"{np.shape(a)}{np.asarray(a).dtype}" for a in args]
        path = folder / f"{name}-{_key([name, key, *shapes])}.pkl"

        def export_fn():
            return export.export(jax.jit(fn))(*args).serialize(), None

        loaded = _exported(name, path, export_fn, lambda call: _compiled_now(call, args))
        if loaded is not None:
            return loaded[0]
    return _compiled_now(jax.jit(fn), args)


def _compiled_now(jitted, args):
    """`jitted`, called once on `args` so that it compiles here rather than at its first use."""
    jax.block_until_ready(jitted(*args))
    return jitted


_LOADED = {}  # program key -> (callable, output skeleton) or None: each loaded once per process
_PENDING = {}  # program key -> Future of `_compile`, started by `prepare`


# Background threads that compile prepared programs: one per core beyond the caller's own, at
# most `COMPILE_THREADS`, so that two programs prepared one after the other (a fit's per-group
# Jacobians, `fitting.loss`) compile at once where the cores are there; XLA releases Python's
# lock while it compiles. Measured on the 125 mm rig case's two Jacobian programs (scratch, one
# process, no cache, 2-core AMD EPYC, nothing else running): both compiled 12.8-13.7 s after
# the start in two threads against 17.1-18.3 s for one program of both. In a cold fit on 2 cores
# the main thread traces and solves meanwhile, and two compile threads beside it gained nothing
# beyond the spread (docs/performance.md, session 15): there one thread compiles.
COMPILE_THREADS = 2


def compile_threads():
    """How many background threads compile prepared programs: the cores this process may run
    on (its CPU affinity, e.g. a container's share of a larger host) less one."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(COMPILE_THREADS, (cores or 1) - 1))


@functools.cache
def _pool():
    """The background threads that compile prepared programs (made on first use)."""
    threads = compile_threads()
    pool = ThreadPoolExecutor(threads, thread_name_prefix="jaxacc-compile")
    # Python joins the pool's threads at exit after running its queue; drop the queue first
    # (the hook `concurrent.futures` itself uses, run before that join)
    threading._register_atexit(lambda: pool.shutdown(wait=False, cancel_futures=True))
    return pool


def _describe(name, fn, args, options=None):
    """(key, path, leaves, treedef, is_array, arrays) of the program `fn(*args)` compiled with
    the XLA options `options`: the arrays among the leaves of `args` are its inputs, every
    other leaf is static; key (of `_LOADED`, `_PENDING`) and path (of the exported program,
    which the options do not change) are None without a cache folder."""
    folder = _folder()
    leaves, treedef = jax.tree.flatten(args)
    is_array = [isinstance(leaf, (jax.Array, np.ndarray)) for leaf in leaves]
    arrays = [leaf for leaf, a in zip(leaves, is_array, strict=True) if a]
    key = path = None
    if folder is not None:
        desc = [
            f"{leaf.shape}{leaf.dtype}" if a else repr(leaf)
            for leaf, a in zip(leaves, is_array, strict=True)
        ]
        where = f"{getattr(fn, '__module__', '')}.{getattr(fn, '__qualname__', repr(fn))}"
        program = _key([name, where, _caller_hash(fn), repr(treedef), *desc])
        path = folder / f"{name}-{program}.pkl"
        key = f"{program} {options!r}"
    return key, path, leaves, treedef, is_array, arrays


def filter_cached(name, fn, *args, announce=None, what=None, options=None):
    """`eqx.filter_jit(fn)(*args)` with the traced program kept on disk: the arrays among the
    leaves of `args` are the program's inputs, every other leaf is static (as for
    `eqx.filter_jit`) and, with the tree structure, the arrays' shapes and dtypes, `name`, the
    function's qualified name, the jaxacc sources and the library versions, names the file
    (`_key`). The first process that
    meets a program traces and exports it; a later one loads it, so it skips the tracing (10-25 s
    for a batched solve with its sensitivities, measured) and its XLA compile hits the
    persistent compilation cache. A process loads each program once (`_LOADED`); one that
    `prepare` started is waited for.
    `announce(message)`, if given, is called before a compile from scratch (`what` is being
    compiled). `options`: XLA's compile options for the program (`jax.jit`'s
    `compiler_options`, e.g. `QUICK`). Without a cache folder, or when exporting fails (a host
    callback), it is plain `eqx.filter_jit(fn)`."""
    key, path, leaves, treedef, is_array, arrays = _describe(name, fn, args, options)
    if key not in _LOADED:  # nothing loaded in this process (no folder: never)
        say = announce or (lambda message: None)
        pending = _PENDING.pop(key, None)
        if pending is not None:
            waiting = not pending.done()
            if waiting:
                say(compiling(what or name))
            _LOADED[key] = pending.result()
            if _LOADED[key] is None and not waiting:  # it failed: compiled below, from scratch
                say(compiling(what or name))
        elif key is not None:
            if not path.exists():
                say(compiling(what or name))
            _LOADED[key] = _load(name, path, fn, leaves, treedef, is_array, arrays, options)
        else:
            say(compiling(what or name))
    if _LOADED.get(key) is None:
        return eqx.filter_jit(fn, compiler_options=options)(*args)
    call, skeleton = _LOADED[key]
    out = call(*arrays)
    return jax.tree.map(lambda i: out[i], skeleton)


def prepare(name, fn, *args, announce=None, what=None, options=None) -> bool:
    """Make the program of `filter_cached(name, fn, *args)` ready for that later call, which
    waits for it: trace and lower it here (or load it from the cache folder), then compile it in
    a background thread, and return. XLA releases Python's lock while it compiles, so the
    compile overlaps the caller's own work (measured on 2 cores, two simulations: 5.5 s for both
    compiled in two threads against 8.8-9.4 s one after the other); tracing cannot (it holds
    the lock), and tracing here, first, gives the caller's later programs that solve the same
    model its trace (`jaxacc.solve.shared_simulate`). A command that will need several
    programs prepares its later ones first. `compile_threads()` threads compile the prepared
    programs in the order they were prepared, for the default device. Does nothing without a
    cache folder, or when the program is loaded or prepared already. `announce(message)`, if
    given, is called before a trace from scratch (`what` is being compiled); the later
    `filter_cached` call then needs none (given one, it also says so while the compile is
    still running). A process that ends (an error, an
    interrupt) before it uses them drops the prepared compiles not yet started and waits for
    those running. `options`: as `filter_cached`'s (the same for both calls). Returns
    False without a cache folder (nothing prepared), else True."""
    key, path, leaves, treedef, is_array, arrays = _describe(name, fn, args, options)
    if key is None:
        return False
    if key in _LOADED or key in _PENDING:
        return True
    if announce is not None and not path.exists():
        announce(compiling(what or name))
    lowered = _load(name, path, fn, leaves, treedef, is_array, arrays, options, lower_now=True)
    if lowered is None:  # exporting or loading failed: `filter_cached` compiles from scratch
        _PENDING[key] = Future()
        _PENDING[key].set_result(None)
    else:
        _PENDING[key] = _pool().submit(_compile, name, *lowered)
    return True


def in_background(fn, *args):
    """A Future of `fn(*args)`, run by a thread that compiles the prepared programs, once the
    compiles queued before it have started: the first call of a prepared program whose result
    the caller needs only later (it waits for that program's compile; its XLA run, like the
    compile, releases Python's lock, so it overlaps the caller's own work). Dropped, like a
    queued compile, by a process that ends before it starts. `fn` must not wait for anything
    queued after it (a program prepared later): with every thread so waiting, it would wait
    for ever."""
    return _pool().submit(fn, *args)


def _compile(name, lowered, extra):
    """(`lowered` compiled, extra), or None when the compile fails (logged): the job `prepare`
    gives the background threads."""
    try:
        return lowered.compile(), extra
    except Exception as e:  # noqa: BLE001 - the caller's `filter_cached` compiles directly
        _not_used(name, e)
        return None


def _load(name, path, fn, leaves, treedef, is_array, arrays, options=None, lower_now=False):
    """(jitted call of the program at `path`, compiled with the XLA options `options`, its
    output skeleton), exported there first when it is not; None when exporting or loading
    fails (logged). The skeleton is the output with each array replaced by its index among the
    program's outputs: a plain object that pickles (a tree definition holding equinox modules
    does not survive pickling). `lower_now`: the call is the program lowered here for
    `arrays`' shapes, to be compiled (`prepare`)."""

    def export_fn():
        skeletons = []

        def flat(*arrs):
            it = iter(arrs)
            full = [next(it) if a else leaf for leaf, a in zip(leaves, is_array, strict=True)]
            out, out_tree = jax.tree.flatten(fn(*jax.tree.unflatten(treedef, full)))
            skeletons.append(jax.tree.unflatten(out_tree, range(len(out))))
            return out

        return export.export(jax.jit(flat))(*arrays).serialize(), skeletons[0]

    finish = (lambda call: call.lower(*arrays)) if lower_now else None
    return _exported(name, path, export_fn, finish, options)


def _exported(name, path, export_fn, finish=None, options=None):
    """(`finish(call)`, extra), where call is the jitted call (with XLA's compile options
    `options`) of the program serialised at `path` (exported there by `export_fn() ->
    (serialised program, extra)` first when it is not) and `finish` defaults to nothing; None
    when exporting, loading or `finish` fails (logged: the caller compiles the function
    directly). The one place that turns a cached program into a callable, for
    `compile_cached` and `filter_cached`."""
    try:
        blob, extra = _load_or_export(path, export_fn)
        call = jax.jit(export.deserialize(bytearray(blob)).call, compiler_options=options)
        return (call if finish is None else finish(call)), extra
    except Exception as e:  # noqa: BLE001 - any failure of the cache falls back to the plain path
        _not_used(name, e)
        return None


def _not_used(name, e):
    logging.getLogger(__name__).info(
        "exported-program cache not used for %s (%s: %s); compiling directly",
        name,
        type(e).__name__,
        e,
    )


def _primal_simulate(model, params, settings):
    return simulate(model, params, settings, PRIMAL)


# XLA compile options of a program that runs once and briefly: LLVM without its optimisation
# passes. Measured on configs/piston_100mm.toml (one simulation, 2-core AMD EPYC, scratch, one
# process each): XLA's compile 1.9-2.7 s against 3.2-4.9 s, the solve median 72-121 ms
# against 15-27 ms; the samples differ where the adaptive steps fall a little apart, by at
# most 1.2e-5 of a series' range and 1.2e-7 for the pressures at rtol 1e-6
# (tests/test_compiled.py).
QUICK = {"xla_backend_optimization_level": 0}
# `simulate_cached` compiles QUICK up to this horizon. On that config's input (8 steps per
# second) 120 s run ~0.1 s longer than optimised, against 1.3-2.2 s of compile saved; an input
# with ten times the steps would lose ~1 s per run from a warm cache.
QUICK_MAX_DURATION = 120.0  # [s]


def simulate_cached(model, params, settings, announce=None, meanwhile=None) -> Solution:
    """`simulate(model, params, settings)`, compiled, not differentiated (`solver.PRIMAL`), with
    the traced program cached on disk (`filter_cached`), compiled `QUICK` up to a horizon of
    `QUICK_MAX_DURATION` (a command's one solve). `announce(message)`, if given, is called
    before a compile from scratch, so that a command can say why the next minute is silent;
    with `meanwhile`, only before a trace from scratch (not before an XLA compile of a program
    loaded from the cache folder that misses the persistent cache, nor before the fallback
    compile of one whose load or background compile fails). `meanwhile()`, if given, is
    called once the program is traced, while XLA compiles it in the background (`prepare`),
    before this waits for it: the caller starts its own work that needs no solution there
    (the command, a thread importing its plotting library)."""
    program = ("simulate", _primal_simulate, model, params, settings)
    how = dict(
        what="the solve for this model and settings",
        options=QUICK if settings.duration <= QUICK_MAX_DURATION else None,
    )
    if meanwhile is not None:
        # `prepare` announces a compile from scratch; `filter_cached` would also announce the
        # wait for a compile that hits the persistent cache. Not announced: a program whose
        # load or background compile fails and is compiled from scratch (logged, INFO)
        if prepare(*program, announce=announce, **how):
            announce = None
        meanwhile()
    return filter_cached(*program, announce=announce, **how)
