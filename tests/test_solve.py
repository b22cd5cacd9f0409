"""`jaxacc.simulate` against the reference solutions of an independent implementation (scipy Radau,
rtol 1e-10; shared/reference/cases) and against itself at a much tighter tolerance.

The accuracy target is < 1e-3 relative in pressure and a few mK; we assert 1e-5 and 1 mK (measured
~1e-8
and ~1e-6 K, see the printed numbers).
"""

import numpy as np
import pytest
from helpers import CONFIGS, REFERENCE_CASES, short

CASES = ("flow_sine_100mm", "pressure_step_80mm")


@pytest.mark.parametrize("name", CASES)
def test_reproduces_reference_case(reference_case, name):
    cfg, sol, ref = reference_case(name)
    assert int(sol.status) == 0
    np.testing.assert_allclose(np.asarray(sol.ts), ref["t"], rtol=0, atol=1e-12)
    err = {}
    for col in ("p_gas", "p_hyd"):
        err[col] = np.max(np.abs(np.asarray(sol.series(col)) / ref[col] - 1.0))
    err["T_gas"] = np.max(np.abs(np.asarray(sol.states["T_gas"]) - ref["T_gas"]))
    err["x"] = np.max(np.abs(np.asarray(sol.states["x"]) - ref["x"]))
    print(
        f"\n{name}: max rel p_gas {err['p_gas']:.2e}, p_hyd {err['p_hyd']:.2e}, "
        f"max |dT| {err['T_gas']:.2e} K, max |dx| {err['x']:.2e} m, steps {int(sol.steps)}"
    )
    assert err["p_gas"] < 1e-5
    assert err["p_hyd"] < 1e-5
    assert err["T_gas"] < 1e-3
    assert err["x"] < 1e-6 * float(cfg.params.geometry.stroke)


def test_shipped_tolerance_against_tight_solve(simulate_jit, cycle_100mm):
    """piston_100mm at its rtol 1e-6 vs the same run at rtol 1e-10 over one input period."""
    cfg, settings, sol = cycle_100mm
    assert settings.rtol == 1e-6 and int(sol.status) == 0
    tight = simulate_jit(
        cfg.model, cfg.params, short(cfg, settings.duration, rtol=1e-10, atol=1e-13)
    )
    assert int(tight.status) == 0
    rel = np.max(np.abs(np.asarray(sol.outputs["p_gas"]) / np.asarray(tight.outputs["p_gas"]) - 1))
    rel_h = np.max(np.abs(np.asarray(sol.states["p_hyd"]) / np.asarray(tight.states["p_hyd"]) - 1))
    dT = np.max(np.abs(np.asarray(sol.states["T_gas"]) - np.asarray(tight.states["T_gas"])))
    print(
        f"\nrtol 1e-6 vs 1e-10: max rel p_gas {rel:.2e}, p_hyd {rel_h:.2e}, |dT| {dT:.2e} K; "
        f"steps {int(sol.steps)} vs {int(tight.steps)}"
    )
    assert rel < 1e-4
    assert rel_h < 1e-4


def test_implicit_solver_root_finders():
    """`implicit_solver` builds Newton (the default) or Chord stage solves and refuses others."""
    import optimistix as optx

    from jaxacc import solve

    assert isinstance(solve.implicit_solver("Kvaerno5", 1e-6, 8).root_finder, optx.Newton)
    chord = solve.implicit_solver("Kvaerno5", 1e-6, 8, root_finder="chord")
    assert isinstance(chord.root_finder, optx.Chord)
    with pytest.raises(ValueError, match="root finder"):
        solve.implicit_solver("Kvaerno5", 1e-6, 8, root_finder="broyden")


# --- status codes (one enumeration, messages, causes before the first step) -------------------
def test_status_enum_is_the_one_source_of_codes_and_messages():
    from jaxacc.solve import STATUS, Status

    assert [int(s) for s in Status] == list(range(10))  # the codes stay what files recorded
    assert len({s.message for s in Status}) == len(Status) and Status.OK.message == "ok"
    assert STATUS == {int(s): s.message for s in Status}  # the derived integer view
    assert Status(3) is Status.CAVITATION and Status(3).message.startswith("cavitation")


@pytest.fixture(scope="module")
def horizon_settings():
    """1 s at 0.7 Hz: not a whole number of sample intervals, so the samples are t = 0 and,
    by the horizon rule, t = 1 s (no sample at 1/0.7 s would fall inside the run)."""
    import jaxacc

    return jaxacc.Settings(duration=1.0, sample_rate=0.7, max_steps=2000)


def test_horizon_ends_at_the_duration():
    import jaxacc

    for duration, rate, expect in [
        (3.0, 0.7, [0.0, 1 / 0.7, 2 / 0.7, 3.0]),  # issue: the run ended at 2.857 s
        (3.0, 0.1, [0.0, 3.0]),  # issue: one row at t = 0
        (2.0, 4.0, [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0]),  # whole: unchanged
    ]:
        s = jaxacc.Settings(duration=duration, sample_rate=rate)
        np.testing.assert_allclose(np.asarray(s.ts), expect, rtol=0, atol=1e-15)
        assert s.n_samples == len(expect) and float(s.ts[-1]) == duration
    # whole horizons: k / sample_rate, correctly rounded (numpy division; XLA divides by a
    # reciprocal, 1 ulp off in some entries, which the grid had before the dense-output change)
    whole = jaxacc.Settings(duration=62.5, sample_rate=100.0)
    assert np.array_equal(np.asarray(whole.ts), np.arange(6251) / 100.0)


def test_last_sample_is_the_state_at_the_duration(simulate_jit, cycle_100mm, horizon_settings):
    """The extra sample at t = duration is the solution there: it matches the 100 Hz run of the
    same config at t = 1 s (a saved sample of that run) to the solver tolerance."""
    cfg, settings, ref = cycle_100mm
    sol = simulate_jit(cfg.model, cfg.params, horizon_settings)
    assert int(sol.status) == 0 and np.asarray(sol.ts).tolist() == [0.0, 1.0]
    i = int(round(1.0 * settings.sample_rate))
    assert float(ref.ts[i]) == pytest.approx(1.0, abs=1e-12)
    for name in ("p_gas", "x", "T_gas"):
        a, b = float(sol.series(name)[-1]), float(ref.series(name)[i])
        assert a == pytest.approx(b, rel=1e-5, abs=1e-9), name


@pytest.mark.parametrize(
    "key, value, status",
    [
        # issue: "step limit reached" with 0 steps; the precharge root find has no solution
        ("gas.precharge_temperature", 1.0, "PRECHARGE"),
        # issue: "cavitation" with 0 steps; initial.position 24.2 mm > the 9.7 mm stroke
        ("geometry.piston_diameter", 0.5, "INITIAL_STATE"),
        # a bristle stiffness of 1e300 N/m: every Newton solve of the first step fails
        ("friction.stiffness", 1e300, "FIRST_NEWTON"),
    ],
)
def test_failure_before_the_first_step_names_its_cause(
    simulate_jit, config_100mm, horizon_settings, key, value, status
):
    from jaxacc.physics import parameters
    from jaxacc.solve import Status

    cfg = config_100mm
    sol = simulate_jit(cfg.model, parameters.set(cfg.params, key, value), horizon_settings)
    assert Status(int(sol.status)) is Status[status]
    assert int(sol.steps) == 0
    assert not np.all(np.isfinite(np.asarray(sol.series("p_hyd"))[1:]))  # nothing claimed


def test_series_reads_states_outputs_and_time(cycle_100mm):
    _, _, sol = cycle_100mm
    assert sol.series("t") is sol.ts
    assert sol.series("x") is sol.states["x"] and sol.series("p_gas") is sol.outputs["p_gas"]
    assert set(sol.names) == {"t", *sol.states, *sol.outputs}
    with pytest.raises(KeyError, match="p_gass.*known: t, "):
        sol.series("p_gass")


@pytest.mark.parametrize(
    "solver, dense_output, primal",
    [("Kvaerno5", "projected", False), ("Rodas4", "hermite", True)],
)
def test_a_solve_traces_its_step_and_its_model_once(
    monkeypatch, config_100mm, solver, dense_output, primal
):
    """diffrax traces a solver's step four times per solve (its shapes for the dense output
    and the loop, then the loop's body), the reverse-safe masking twice in each, and a step
    calls the model at every stage, Newton iteration and projection: all of them reuse one
    trace of the step and one of the model (`implicit.traced_once`, `implicit.with_scan_kind`),
    for either adjoint and either dense output. Counted at the solver class's own `step` and
    the model's `__call__` (before: 8 and 11 for Kvaerno5 projected with the default adjoint,
    4 and 17 for Rodas4 with PRIMAL)."""
    import diffrax
    import equinox as eqx

    from jaxacc import solve
    from jaxacc.physics.accumulator import Accumulator
    from jaxacc.solve.rosenbrock import Rodas4

    cls = Rodas4 if solver == "Rodas4" else getattr(diffrax, solver)
    traces = []

    def counting(owner, name):
        original = getattr(owner, name)

        def counted(self, *inputs):
            traces.append(f"{type(self).__name__}.{name}")
            return original(self, *inputs)

        monkeypatch.setattr(owner, name, counted)

    counting(cls, "step")
    counting(Accumulator, "__call__")
    cfg = config_100mm
    settings = short(cfg, 1.0, solver=solver, dense_output=dense_output)
    adjoint = solve.PRIMAL if primal else None
    eqx.filter_eval_shape(solve.simulate, cfg.model, cfg.params, settings, adjoint)
    assert sorted(traces) == sorted([f"{cls.__name__}.step", "Accumulator.__call__"])


@pytest.mark.parametrize(
    "config, horizon, duration",
    [("piston_100mm", 1.2, 2.0), ("pressure_step_80mm", 1.5, 3.0)],  # flow sine; step at 1 s
)
def test_a_run_stopped_at_a_horizon_is_the_run_of_that_length(
    simulate_jit, config, horizon, duration
):
    """`simulate(..., horizon=h)` on a longer grid: up to h the samples of a run of length h
    of the same config (the solver steps to h as to a jump, after the input's own step in
    the second case; at rtol 1e-9 the two agree to 1e-7 of each state's range: their steps
    differ by round-off), after it the state at h, held; the status is a run's. What lets a
    fit stack runs of different lengths into one program (`fitting.loss`)."""
    import jax.numpy as jnp

    import jaxacc

    folder = CONFIGS if config.startswith("piston") else REFERENCE_CASES
    cfg = jaxacc.load_config(folder / f"{config}.toml")
    whole = short(cfg, duration, sample_rate=50.0, rtol=1e-9, atol=1e-12)
    part = short(cfg, horizon, sample_rate=50.0, rtol=1e-9, atol=1e-12)
    stopped = simulate_jit(cfg.model, cfg.params, whole, horizon=jnp.asarray(horizon))
    ref = simulate_jit(cfg.model, cfg.params, part)
    assert int(stopped.status) == 0 and int(ref.status) == 0
    n = part.n_samples
    assert np.array_equal(np.asarray(stopped.ts[:n]), np.asarray(ref.ts))
    for name, y in ref.states.items():
        a, b = np.asarray(stopped.states[name]), np.asarray(y)
        scale = max(np.ptp(b), 1e-12 * np.max(np.abs(b)), 1e-300)
        np.testing.assert_allclose(a[:n], b, rtol=0, atol=1e-7 * scale, err_msg=name)
        np.testing.assert_allclose(a[n:], a[n - 1], rtol=1e-14, err_msg=name)  # held after it
    # not a run to the end of the grid: measured 658 against 621 steps on the first case
    # (growing steps after the horizon, where the field is zero, and a different sequence
    # before it: 668 against 643 steps with the horizon at the end of the grid)
    assert int(stopped.steps) <= 1.1 * int(ref.steps)
