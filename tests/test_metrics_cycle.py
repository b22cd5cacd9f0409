"""Per-cycle metrics on the last full input period (`jaxacc.solve.metrics.last_cycle`), on
running integrals with a known answer: a steady loss per period plus a start-up transient
that the old definition (whole run / cycles) averaged in."""

import math
from types import SimpleNamespace

import jax.numpy as jnp
import numpy as np
import pytest

from jaxacc.physics.inputs import Sine, Step
from jaxacc.solve.metrics import last_cycle

F, LOSS, START, TAU = 0.032, 1356.0, 1384.0, 5.0  # [Hz], J per period, J of start-up, s
P = 1.0 / F


def integral(t):
    """Q(t): LOSS per period at a steady rate, plus START J released with time constant TAU."""
    return LOSS * F * t + START * (1.0 - np.exp(-t / TAU))


def params(inp):
    return SimpleNamespace(input=inp)


def sine():
    a = jnp.asarray
    return Sine(a(1e-4), a(F), a(0.0), quantity="flow")


def test_last_full_period_of_a_sine_run():
    ts = np.arange(0, 2 * P * 100 + 1) / 100.0  # two periods, 100 Hz
    got = float(last_cycle(params(sine()), jnp.asarray(ts), jnp.asarray(integral(ts))))
    expect = integral(ts[-1]) - integral(ts[-1] - P)
    assert got == pytest.approx(expect, rel=1e-6)
    assert got == pytest.approx(LOSS, rel=3e-3)  # the start-up has died away (2.7 J left)
    whole = integral(ts[-1]) / 2  # the old definition: 2064 J where the steady loss is 1356 J
    assert whole / LOSS - 1 > 0.4


def test_not_a_whole_number_of_samples_per_period():
    ts = np.linspace(0.0, 2.3 * P, 777)
    got = float(last_cycle(params(sine()), jnp.asarray(ts), jnp.asarray(integral(ts))))
    expect = integral(ts[-1]) - integral(ts[-1] - P)
    assert got == pytest.approx(expect, rel=1e-4)  # linear between samples


def test_shorter_than_a_period_and_other_inputs():
    ts = np.linspace(0.0, 0.5 * P, 101)
    q = integral(ts)
    got = float(last_cycle(params(sine()), jnp.asarray(ts), jnp.asarray(q)))
    assert got == pytest.approx(q[-1] / 0.5, rel=1e-9)  # scaled to a period
    a = jnp.asarray
    step = Step(a(0.0), a(1e-4), a(1.0), quantity="flow")
    got = float(last_cycle(params(step), jnp.asarray(ts), jnp.asarray(q)))
    assert got == pytest.approx(q[-1] - q[0], rel=1e-12)
    assert math.isfinite(got)
