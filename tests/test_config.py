"""Config validation (`jaxacc.config`, SPEC section 2): a good file loads to the values it says,
and each kind of mistake is one `ConfigError`/`DataError` naming the key (or file, row, column).
"""

import math

import numpy as np
import pytest
from helpers import BAD_CONFIGS, BAD_CSVS, CONFIGS, CSV_INPUT, write_config

import jaxacc
from jaxacc import parameters
from jaxacc.errors import ConfigError, DataError


def test_shipped_config_loads_its_values():
    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    p = cfg.params
    assert float(parameters.get(p, "friction.coulomb")) == 150.0
    assert float(parameters.get(p, "gas.precharge_pressure")) == 5.0e6
    assert float(p.geometry.area) == pytest.approx(math.pi * 0.1**2 / 4, rel=1e-15)
    assert float(p.geometry.stroke) == pytest.approx((2.0e-3 - 1.0e-4) / (math.pi * 0.1**2 / 4))
    assert cfg.settings.rtol == 1e-6 and cfg.settings.duration == 62.5
    assert not cfg.model.eos.real_cv


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_config_names_the_key(tmp_path, case):
    old, new, words = BAD_CONFIGS[case]
    path = write_config(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        jaxacc.load_config(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_csv_input_loads(tmp_path):
    (tmp_path / "input.csv").write_text("t,q\n0.0,0.0\n1.0,1e-4\n2.0,0.0\n")
    cfg = jaxacc.load_config(write_config(tmp_path, *CSV_INPUT))
    assert cfg.params.input.quantity == "flow"
    np.testing.assert_allclose(float(cfg.params.input(0.5)), 5e-5, rtol=1e-14)


@pytest.mark.parametrize("case", sorted(BAD_CSVS))
def test_bad_csv_input_names_file_row_column(tmp_path, case):
    text, words = BAD_CSVS[case]
    csv = tmp_path / "input.csv"
    csv.write_text(text)
    with pytest.raises(DataError) as info:
        jaxacc.load_config(write_config(tmp_path, *CSV_INPUT))
    msg = str(info.value)
    assert "\n" not in msg and str(csv) in msg
    for w in words:
        assert w in msg, (w, msg)
