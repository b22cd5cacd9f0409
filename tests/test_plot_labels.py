"""Sweep plots label a swept key with its unit (`plots.axis_label`), and draw without error."""

import numpy as np

from jaxacc.io import plots
from jaxacc.solve import metrics as M


def test_axis_label_has_the_unit():
    assert plots.axis_label("friction.coulomb") == "friction.coulomb [N]"
    assert plots.axis_label("gas.precharge_pressure") == "gas.precharge_pressure [Pa]"
    assert plots.axis_label("gas.model") == "gas.model"  # no unit to show


def test_sweep_plots_draw(tmp_path):
    keys = ("geometry.piston_diameter", "gas.precharge_pressure")
    rows = np.array([[d, p] for d in (0.08, 0.1) for p in (4e6, 5e6)])
    mat = np.random.default_rng(0).uniform(1.0, 2.0, (len(rows), len(M.NAMES))) * 1e6
    paths = plots.sweep(tmp_path, keys, rows, mat, np.ones(len(rows), bool))
    assert len(paths) == len(M.DESIGN) and all(p.stat().st_size > 5000 for p in paths)
