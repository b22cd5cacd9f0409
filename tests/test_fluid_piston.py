"""End stops (`jaxacc.physics.piston.EndStops`) in full simulations of the 100 mm accumulator on a
line pressure through its orifice (shipped stops: Hunt-Crossley, k = 1e9 N/m, beta = 5 s/m).

- Draining: the line steps from 8 MPa to 1 MPa, well below the 5 MPa precharge; the piston
  is pushed to x = 0 and parks there.
- Over-filling: precharge 1 MPa, the line steps from 2 MPa (piston near mid-stroke) to 30 MPa.
  (From 1 MPa, with the piston on the x = 0 stop and only the 20 mL port volume of oil, the
  ideal 29 MPa step rings the oil column below zero pressure: the run is correctly reported as
  cavitated.) The gas at the dead volume
  (V_g0 / 20) is ~21 MPa once it has cooled (tau shortened to 0.5 s so that this happens within
  the run), below the line pressure, so the piston parks at x = L.
At rest on a stop the spring carries the pressure difference: penetration = (p_hyd - p_gas) A / k
(friction, below F_S = 200 N, shifts it by < F_S / k = 0.2 um).
"""

import numpy as np
import pytest
from helpers import CONFIGS, config_with

BASE = CONFIGS / "piston_100mm.toml"
SIM = dict(duration=4.0, sample_rate=50.0)
TOL = 1e-4  # [m]: the piston may not pass a stop by more than 0.1 mm


@pytest.fixture(scope="module")
def run(simulate_jit):
    def go(precharge, p0, p1, tau):
        cfg = config_with(
            BASE,
            gas=dict(precharge_pressure=precharge, thermal_time_constant=tau),
            initial=dict(position=None),
            input=dict(kind="pressure_step", initial=p0, final=p1, time=0.1),
            simulation=SIM,
        )
        sol = simulate_jit(cfg.model, cfg.params, cfg.settings)
        assert int(sol.status) == 0
        g = cfg.params.geometry
        return (
            np.asarray(sol.states["x"]),
            float(g.stroke),
            float(g.area),
            float(cfg.params.stops.stiffness),
            sol,
        )

    return go


def _parked_penetration(sol, area, k, sign):
    dp = float(sol.states["p_hyd"][-1] - sol.outputs["p_gas"][-1])
    return sign * dp * area / k


def test_draining_parks_piston_at_zero(run):
    x, L, area, k, sol = run(5.0e6, 8.0e6, 1.0e6, 10.0)
    assert x[0] > 0.3 * L  # starts well inside the stroke
    print(f"\ndrain: min x {x.min() * 1e3:.4f} mm, final x {x[-1] * 1e3:.4f} mm")
    assert x.min() > -TOL
    assert abs(x[-1]) < TOL and abs(float(sol.states["v"][-1])) < 1e-4
    pen = _parked_penetration(sol, area, k, -1.0)
    assert pen > 0.0 and abs(-x[-1] - pen) < 0.01 * pen + 200.0 / k


def test_overfilling_parks_piston_at_stroke_end(run):
    x, L, area, k, sol = run(1.0e6, 2.0e6, 30.0e6, 0.5)
    assert x[0] < 0.6 * L  # starts well inside the stroke
    print(f"\noverfill: max x - L {(x.max() - L) * 1e3:.4f} mm, final {(x[-1] - L) * 1e3:.4f} mm")
    assert x.max() < L + TOL
    assert abs(x[-1] - L) < TOL and abs(float(sol.states["v"][-1])) < 1e-4
    pen = _parked_penetration(sol, area, k, 1.0)
    assert pen > 0.0 and abs(x[-1] - L - pen) < 0.01 * pen + 200.0 / k
