"""`jaxacc.simulate` against the reference solutions of an independent implementation (scipy Radau,
rtol 1e-10; shared/reference/cases) and against itself at a much tighter tolerance.

SPEC asks for < 1e-3 relative in pressure and a few mK; we assert 1e-5 and 1 mK (measured ~1e-8
and ~1e-6 K, see the printed numbers).
"""

import numpy as np
import pytest
from helpers import short

CASES = ("flow_sine_100mm", "pressure_step_80mm")


@pytest.mark.parametrize("name", CASES)
def test_reproduces_reference_case(reference_case, name):
    cfg, sol, ref = reference_case(name)
    assert int(sol.status) == 0
    np.testing.assert_allclose(np.asarray(sol.ts), ref["t"], rtol=0, atol=1e-12)
    err = {}
    for col in ("p_gas", "p_hyd"):
        err[col] = np.max(
            np.abs(
                np.asarray(sol.outputs[col] if col == "p_gas" else sol.states[col]) / ref[col] - 1.0
            )
        )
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
    """`implicit_solver` builds Chord (the default) or Newton stage solves and refuses others."""
    import optimistix as optx

    from jaxacc import solve

    assert isinstance(solve.implicit_solver("Kvaerno5", 1e-6, 8).root_finder, optx.Chord)
    newton = solve.implicit_solver("Kvaerno5", 1e-6, 8, root_finder="newton")
    assert isinstance(newton.root_finder, optx.Newton)
    with pytest.raises(ValueError, match="root finder"):
        solve.implicit_solver("Kvaerno5", 1e-6, 8, root_finder="broyden")
