"""Exported programs (`jaxacc.solve.compiled.filter_cached`): a later process loads the traced
program instead of tracing, with the same results; static leaves and array shapes name the file;
a program that cannot be exported runs as plain `eqx.filter_jit`; a prepared program
(`compiled.prepare`) is traced in the caller's thread, compiled in a background thread and
then used."""

import subprocess
import sys
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxacc.solve import compiled


class _Out(eqx.Module):
    y: jax.Array
    parts: dict


traced = []
threads = []


def _fn(scale, x, power):
    """`power` is a static (non-array) leaf, `x` an array, `scale` a tuple of both kinds."""
    traced.append(power)
    threads.append(threading.current_thread().name)
    a, b = scale
    return _Out(y=a * x**power + b, parts={"sum": jnp.sum(x), "n": jnp.asarray(x.shape[0])})


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(compiled, "_folder", lambda: tmp_path)
    monkeypatch.setattr(compiled, "_LOADED", {})
    monkeypatch.setattr(compiled, "_PENDING", {})
    traced.clear()
    threads.clear()
    return tmp_path


def _files(folder, name):
    return sorted(p.name for p in folder.glob(f"{name}-*.pkl"))


def test_a_fresh_process_loads_the_program_without_tracing(folder, monkeypatch):
    x = jnp.linspace(0.0, 1.0, 5)
    scale = (jnp.asarray(2.0), 0.5)
    first = compiled.filter_cached("t", _fn, scale, x, 3)
    assert traced == [3] and len(_files(folder, "t")) == 1
    expected = eqx.filter_jit(_fn)(scale, x, 3)
    np.testing.assert_array_equal(first.y, expected.y)
    np.testing.assert_array_equal(first.parts["sum"], expected.parts["sum"])
    assert int(first.parts["n"]) == 5

    monkeypatch.setattr(compiled, "_LOADED", {})  # what a new process starts with
    traced.clear()
    again = compiled.filter_cached("t", _fn, (jnp.asarray(4.0), 0.5), x, 3)  # new array value
    assert traced == [], "the program was traced again instead of loaded"
    np.testing.assert_array_equal(again.y, 4.0 * x**3 + 0.5)
    assert isinstance(again, _Out) and set(again.parts) == {"sum", "n"}


def test_static_leaves_and_shapes_name_the_program(folder):
    x = jnp.linspace(0.0, 1.0, 5)
    a = compiled.filter_cached("t", _fn, (jnp.asarray(2.0), 0.5), x, 2)
    b = compiled.filter_cached("t", _fn, (jnp.asarray(2.0), 0.5), x, 3)  # another static value
    c = compiled.filter_cached("t", _fn, (jnp.asarray(2.0), 1.5), x, 3)  # static float
    d = compiled.filter_cached("t", _fn, (jnp.asarray(2.0), 1.5), jnp.ones(7), 3)  # shape
    assert len(_files(folder, "t")) == 4
    np.testing.assert_allclose(a.y, 2 * x**2 + 0.5, rtol=1e-15)
    np.testing.assert_allclose(b.y, 2 * x**3 + 0.5, rtol=1e-15)
    np.testing.assert_allclose(c.y, 2 * x**3 + 1.5, rtol=1e-15)
    assert int(d.parts["n"]) == 7


def _with_callback(x):
    jax.debug.callback(lambda v: None, x)  # a host callback: jax.export refuses it
    return 2.0 * x


def test_a_program_that_cannot_be_exported_still_runs(folder):
    x = jnp.arange(3.0)
    out = compiled.filter_cached("cb", _with_callback, x)
    np.testing.assert_array_equal(out, 2.0 * x)
    assert _files(folder, "cb") == [] and list(compiled._LOADED.values()) == [None]


def test_without_a_cache_folder_nothing_is_written(tmp_path, monkeypatch):
    monkeypatch.setattr(compiled, "_folder", lambda: None)
    monkeypatch.setattr(compiled, "_LOADED", {})
    seen = []
    out = compiled.filter_cached(
        "t", _fn, (jnp.asarray(1.0), 0.0), jnp.ones(2), 1, announce=seen.append, what="it"
    )
    np.testing.assert_array_equal(out.y, np.ones(2))
    assert seen == [compiled.compiling("it")] and not list(tmp_path.iterdir())


def test_a_prepared_program_compiles_in_the_background_and_is_used(folder, monkeypatch):
    compiles = []

    def recorded(name, lowered, extra):
        compiles.append(threading.current_thread().name)
        return compiled_now(name, lowered, extra)

    compiled_now = compiled._compile
    monkeypatch.setattr(compiled, "_compile", recorded)
    x = jnp.linspace(0.0, 1.0, 5)
    scale = (jnp.asarray(2.0), 0.5)
    said = []
    compiled.prepare("t", _fn, scale, x, 3, announce=said.append, what="it")
    assert traced == [3] and threads == [threading.current_thread().name], "traced here"
    assert said == [compiled.compiling("it")], "a trace from scratch is announced"
    compiled.prepare("t", _fn, scale, x, 3, announce=said.append)  # prepared: nothing more
    assert len(compiled._PENDING) == 1 and len(said) == 1
    seen = []
    out = compiled.filter_cached("t", _fn, (jnp.asarray(4.0), 0.5), x, 3, announce=seen.append)
    assert traced == [3], "traced once, by prepare, not again by the call"
    assert len(compiles) == 1 and compiles[0].startswith("jaxacc-compile"), compiles
    assert compiled._PENDING == {} and len(_files(folder, "t")) == 1
    assert seen in ([], [compiled.compiling("t")])  # announced only if still compiling
    np.testing.assert_array_equal(out.y, 4.0 * x**3 + 0.5)
    again = compiled.filter_cached("t", _fn, scale, x, 3)
    np.testing.assert_array_equal(again.y, 2.0 * x**3 + 0.5)
    assert traced == [3] and int(again.parts["n"]) == 5


def test_prepare_without_a_cache_folder_does_nothing(monkeypatch):
    monkeypatch.setattr(compiled, "_folder", lambda: None)
    monkeypatch.setattr(compiled, "_PENDING", {})
    traced.clear()
    compiled.prepare("t", _fn, (jnp.asarray(1.0), 0.0), jnp.ones(2), 1)
    assert compiled._PENDING == {} and traced == []


def test_a_failed_prepared_program_is_announced_and_still_runs(folder):
    x = jnp.arange(3.0)
    compiled.prepare("cb", _with_callback, x)
    assert compiled._PENDING[next(iter(compiled._PENDING))].result() is None  # no export
    seen = []
    out = compiled.filter_cached("cb", _with_callback, x, announce=seen.append, what="it")
    np.testing.assert_array_equal(out, 2.0 * x)
    assert seen == [compiled.compiling("it")], "the compile from scratch was not announced"


def test_a_failed_background_compile_falls_back_to_a_plain_compile(folder, monkeypatch):
    class Failing:  # a lowered program whose XLA compile raises
        def compile(self):
            raise RuntimeError("no memory")

    plain = compiled._compile
    monkeypatch.setattr(
        compiled, "_compile", lambda name, lowered, extra: plain(name, Failing(), extra)
    )
    x = jnp.linspace(0.0, 1.0, 4)
    compiled.prepare("t", _fn, (jnp.asarray(2.0), 0.5), x, 2)
    assert compiled._PENDING[next(iter(compiled._PENDING))].result() is None
    seen = []
    out = compiled.filter_cached("t", _fn, (jnp.asarray(2.0), 0.5), x, 2, announce=seen.append)
    np.testing.assert_array_equal(out.y, 2.0 * x**2 + 0.5)
    assert seen == [compiled.compiling("t")], "the compile from scratch was not announced"


_EXIT_SCRIPT = """
import sys, time
from pathlib import Path
import jax
from jaxacc.solve import compiled
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
plain = compiled._compile
def compile_(name, lowered, extra):
    if name.startswith("slow"):  # a running compile: still compiling when the process exits
        time.sleep(1.0)
    else:  # queued behind them: must not run once the process is exiting
        Path(sys.argv[1], "queued-compiled").touch()
    return plain(name, lowered, extra)
compiled._compile = compile_
for i in range(compiled.compile_threads()):  # every compile thread busy
    compiled.prepare(f"slow{i}", lambda x, i=i: x + i, jax.numpy.ones(2))
compiled.prepare("queued", lambda x: x - 1.0, jax.numpy.ones(2))
sys.exit(3)
"""


def test_an_exiting_process_drops_the_prepared_programs_not_started(tmp_path):
    """An error or an interrupt after `prepare` must not wait for every queued compile."""
    run = subprocess.run(
        [sys.executable, "-c", _EXIT_SCRIPT, str(tmp_path)], capture_output=True, text=True
    )
    assert run.returncode == 3, run.stderr
    assert not (tmp_path / "queued-compiled").exists()


def _compile_options(call, *arrays):
    """The XLA compile options of the jitted `call` (JAX keeps them on its lowering)."""
    return dict(call.lower(*arrays)._lowering._compiler_options_kvs)  # private: jax 0.10


def test_compile_options_reach_the_compiled_program(folder):
    x = jnp.linspace(0.0, 1.0, 5)
    scale = (jnp.asarray(2.0), 0.5)
    plain = compiled.filter_cached("t", _fn, scale, x, 3)
    quick = compiled.filter_cached("t", _fn, scale, x, 3, options=compiled.QUICK)
    # the same program, compiled two ways: one exported program, two compiled ones
    assert len(_files(folder, "t")) == 1 and len(compiled._LOADED) == 2
    np.testing.assert_array_equal(quick.y, plain.y)
    options = [_compile_options(call, scale[0], x) for call, _ in compiled._LOADED.values()]
    assert sorted(options, key=len) == [{}, compiled.QUICK]


def test_a_short_simulation_compiles_quick_with_the_callers_work_meanwhile(
    folder, monkeypatch, cycle_100mm
):
    """`jaxacc simulate`'s solve (`simulate_cached`): prepared, the caller's `meanwhile` run
    while it compiles, compiled `QUICK` for a short horizon, and the same samples as the
    optimised program of the session's shared solve to the solver's accuracy."""
    cfg, settings, reference = cycle_100mm
    asked = []
    prepare = compiled.prepare
    monkeypatch.setattr(
        compiled, "prepare", lambda *a, **kw: asked.append(kw["options"]) or prepare(*a, **kw)
    )
    meanwhile, said = [], []
    sol = compiled.simulate_cached(
        cfg.model,
        cfg.params,
        settings,
        announce=said.append,
        meanwhile=lambda: meanwhile.append(len(compiled._PENDING)),
    )
    assert asked == [compiled.QUICK] and meanwhile == [1]  # run while the compile was pending
    assert not compiled._PENDING and len(compiled._LOADED) == 1  # the prepared program used
    assert len(said) == 1  # the compile from scratch, announced once
    monkeypatch.setattr(compiled, "_LOADED", {})  # a later process: loads, announces nothing
    again = compiled.simulate_cached(
        cfg.model, cfg.params, settings, announce=said.append, meanwhile=lambda: None
    )
    assert len(said) == 1 and int(again.steps) == int(sol.steps)
    assert settings.duration <= compiled.QUICK_MAX_DURATION
    assert int(sol.status) == 0 and int(sol.steps) > 100
    # the samples of the two programs differ where the adaptive steps fall a little apart:
    # at most 1.2e-5 of a series' range (E_fluid; v, z, F_friction 4e-6 to 7e-6), 1.2e-7
    # for the pressures (measured); the config's rtol is 1e-6
    for name in reference.names:
        ref = np.asarray(reference.series(name))
        tol = (1e-6 if name.startswith("p_") else 5e-5) * np.ptp(ref)
        np.testing.assert_allclose(sol.series(name), ref, rtol=0, atol=tol, err_msg=name)
