"""Sweep plots label a swept key with its unit (`plots.axis_label`; tests/test_sweep draws them)."""

from jaxacc.io import plots


def test_axis_label_has_the_unit():
    assert plots.axis_label("friction.coulomb") == "friction.coulomb [N]"
    assert plots.axis_label("gas.precharge_pressure") == "gas.precharge_pressure [Pa]"
    assert plots.axis_label("gas.model") == "gas.model"  # no unit to show
