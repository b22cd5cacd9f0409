"""jaxacc.setup: the XLA flags `configure_process` adds, and what the faster-compiling emitter
does to a solve (nothing but its compile time)."""

import logging
import os

import jax
import numpy as np
import pytest
from helpers import short

import jaxacc
from jaxacc import setup

SMALL = f"--xla_backend_extra_options={setup.SMALL_LOOP_OPTION}=1073741824"
FAST = f"--{setup.FUSION_EMITTERS_OPTION}=false"


@pytest.mark.parametrize(
    "flags, small, fast, after",
    [
        ("", True, True, f"{SMALL} {FAST}"),
        ("--xla_dump_to=/tmp/x", True, True, f"--xla_dump_to=/tmp/x {SMALL} {FAST}"),
        # the caller's own setting wins, in any spelling XLA takes; the last of repeated flags
        (f"--{setup.FUSION_EMITTERS_OPTION}=0", True, True, None),
        (f"--{setup.FUSION_EMITTERS_OPTION}=true", True, False, None),
        (f"{FAST} --{setup.FUSION_EMITTERS_OPTION}=true", True, False, None),
        ("--xla_backend_extra_options=xla_cpu_foo=1", False, True, None),
    ],
)
def test_flags_are_added_unless_the_caller_set_them(monkeypatch, flags, small, fast, after):
    monkeypatch.setenv("XLA_FLAGS", flags)
    monkeypatch.setattr(setup, "_backends_initialized", lambda: False)
    assert setup.enable_small_loop_kernels() is small
    assert setup.enable_fast_cpu_compile() is fast
    if after is not None:
        assert os.environ["XLA_FLAGS"] == after
    else:  # only what the caller did not set was added
        assert os.environ["XLA_FLAGS"].startswith(flags)


def test_flags_are_not_added_once_xla_has_read_them(monkeypatch, caplog):
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setattr(setup, "_backends_initialized", lambda: True)
    with caplog.at_level(logging.INFO, logger="jaxacc.setup"):
        assert not setup.enable_small_loop_kernels()
        assert not setup.enable_fast_cpu_compile()
    assert os.environ["XLA_FLAGS"] == ""
    assert caplog.text.count("XLA has read XLA_FLAGS") == 2


def test_the_emitter_flag_waits_for_a_jaxlib_it_was_measured_on(monkeypatch, caplog):
    """XLA aborts on a flag name it does not know: another jaxlib release gets no flag."""
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setattr(setup, "_backends_initialized", lambda: False)
    monkeypatch.setattr(setup, "FAST_COMPILE_JAXLIB", (0, 99))
    with caplog.at_level(logging.INFO, logger="jaxacc.setup"):
        assert not setup.enable_fast_cpu_compile()
    assert os.environ["XLA_FLAGS"] == ""
    assert "an unknown flag would abort XLA" in caplog.text


def test_fast_compile_emitter_computes_the_same_samples(config_100mm):
    """conftest calls `configure_process`, which compiles with XLA:CPU's classic emitter
    (`setup.enable_fast_cpu_compile`, for its shorter compile). One lowering of a solve,
    compiled with each emitter, computes every sample to the last bit. (The forward-mode
    sensitivities and a fit's Jacobians differ at round-off: docs/performance.md.)"""
    assert FAST in os.environ.get("XLA_FLAGS", "")
    settings = short(config_100mm, 0.5)
    lowered = jax.jit(
        lambda p: jaxacc.simulate(config_100mm.model, p, settings, jaxacc.solve.PRIMAL).states
    ).lower(config_100mm.params)
    classic = lowered.compile({setup.FUSION_EMITTERS_OPTION: False})(config_100mm.params)
    default = lowered.compile({setup.FUSION_EMITTERS_OPTION: True})(config_100mm.params)
    assert np.isfinite(classic["p_hyd"]).all() and len(classic["p_hyd"]) > 10
    for name in classic:
        np.testing.assert_array_equal(np.asarray(classic[name]), np.asarray(default[name]), name)
