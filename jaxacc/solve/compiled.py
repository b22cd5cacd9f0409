"""`simulate` for a fresh process: the traced program kept on disk, so start-up skips tracing.

JAX's persistent compilation cache (`jaxacc.enable_compilation_cache`, which the `jaxacc`
command switches on) saves the XLA compile, but a new process must still trace and lower
diffrax's solve to compute the cache key, about 2 s on a 2-core machine -- most of a warm
`jaxacc simulate`. `jax.export` serialises the lowered
program; `simulate_cached` writes it next to the compilation cache on first use and loads it
afterwards, and compiling the loaded program then hits the persistent cache (no tracing, no
XLA compile). The file name hashes everything the program depends on: the static structure of
model, parameters and settings, the shapes of the parameter arrays, the jaxacc sources and the
versions of JAX and its libraries. Without a cache folder, without `flatbuffers` (needed by
`jax.export` serialisation) or when exporting fails, it is plain `eqx.filter_jit(simulate)`.
Exporting fails when the program holds host callbacks, i.e. with `EQX_ON_ERROR=raise`, which
is equinox's default unless the process sets `EQX_ON_ERROR=nan` before importing it (the
`jaxacc` command does; see `jaxacc/setup.py`).
"""

import hashlib
import logging
import os
import pickle
from importlib import metadata
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from .solution import Solution
from .solver import simulate

_LIBRARIES = ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax")


def compiling(what):
    """The progress line every command shows before a compile that may take minutes (`what`
    is being compiled), through the `announce` callback the commands pass down."""
    return f"compiling {what} (a first run takes up to minutes; the compilation cache keeps it)..."


def _folder():
    """`<compilation cache folder>/exported`, or None when the cache is switched off."""
    cache = jax.config.jax_compilation_cache_dir
    return Path(cache) / "exported" if cache else None


def _source_hash():
    """Hash of every module of the jaxacc package (its subpackages included), so that an exported
    program never outlives a change of the code that traced it."""
    h = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]
    for f in sorted(package.rglob("*.py")):
        h.update(f.relative_to(package).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _versions():
    out = []
    for name in _LIBRARIES:
        try:
            out.append(f"{name}={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            out.append(f"{name}=?")
    return out


def _split(model, params, settings):
    """Flat leaves of `(model, params, settings)`: the arrays (inputs of the program) and the
    key of everything else (tree structure, non-array leaves, array shapes and dtypes)."""
    leaves, treedef = jax.tree.flatten((model, params, settings))
    is_array = [isinstance(leaf, (jax.Array, np.ndarray)) for leaf in leaves]
    arrays = [leaf for leaf, a in zip(leaves, is_array, strict=True) if a]
    desc = [
        f"{leaf.shape}{leaf.dtype}" if a else repr(leaf)
        for leaf, a in zip(leaves, is_array, strict=True)
    ]
    return leaves, treedef, is_array, arrays, _key([repr(treedef), *desc])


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
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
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
        try:
            from jax import export

            def export_fn():
                return export.export(jax.jit(fn))(*args).serialize(), None

            blob, _ = _load_or_export(path, export_fn)
            program = export.deserialize(bytearray(blob))
            return _compiled_now(jax.jit(program.call), args)
        except Exception as e:  # noqa: BLE001 - any failure of the cache falls back
            logging.getLogger(__name__).info(
                "exported-program cache not used for %s (%s: %s)", name, type(e).__name__, e
            )
    return _compiled_now(jax.jit(fn), args)


def _compiled_now(jitted, args):
    """`jitted`, called once on `args` so that it compiles here rather than at its first use."""
    jax.block_until_ready(jitted(*args))
    return jitted


def _flatten(sol: Solution):
    """A `Solution` as a flat list of arrays and its (state names, output names)."""
    names = (tuple(sol.states), tuple(sol.outputs))
    arrays = [
        sol.ts,
        *sol.states.values(),
        *sol.outputs.values(),
        sol.status,
        sol.steps,
        sol.rejected_steps,
    ]
    return arrays, names


def _unflatten(arrays, names) -> Solution:
    states, outputs = names
    ts, rest = arrays[0], arrays[1:]
    s, rest = rest[: len(states)], rest[len(states) :]
    o, (status, steps, rejected) = rest[: len(outputs)], rest[len(outputs) :]
    return Solution(
        ts=ts,
        states=dict(zip(states, s, strict=True)),
        outputs=dict(zip(outputs, o, strict=True)),
        status=status,
        steps=steps,
        rejected_steps=rejected,
    )


def _export(leaves, treedef, is_array, arrays):
    """Trace and serialise `simulate` with the arrays as inputs; returns (bytes, output names)."""
    from jax import export

    out_names = []

    def flat(*arrs):
        it = iter(arrs)
        full = [next(it) if a else leaf for leaf, a in zip(leaves, is_array, strict=True)]
        model, params, settings = jax.tree.unflatten(treedef, full)
        out, names = _flatten(simulate(model, params, settings))
        out_names.append(names)
        return out

    exported = export.export(jax.jit(flat))(*arrays)
    return exported.serialize(), out_names[0]


def simulate_cached(model, params, settings, announce=None) -> Solution:
    """`simulate(model, params, settings)`, compiled, with the traced program cached on disk.
    `announce(message)`, if given, is called before a compile from scratch (no traced program
    on disk), so that a command can say why the next minute is silent."""
    folder = _folder()
    path = None
    if folder is not None:
        leaves, treedef, is_array, arrays, key = _split(model, params, settings)
        path = folder / f"simulate-{key}.pkl"
    if announce is not None and (path is None or not path.exists()):
        announce(compiling("the solve for this model and settings"))
    if folder is None:
        return eqx.filter_jit(simulate)(model, params, settings)
    try:
        from jax import export

        blob, names = _load_or_export(path, lambda: _export(leaves, treedef, is_array, arrays))
        program = export.deserialize(bytearray(blob))
        out = jax.jit(program.call)(*arrays)
    except Exception as e:  # noqa: BLE001 - any failure of the cache falls back to the plain path
        logging.getLogger(__name__).info(
            "exported-program cache not used (%s: %s); compiling directly", type(e).__name__, e
        )
        return eqx.filter_jit(simulate)(model, params, settings)
    return _unflatten(out, names)
