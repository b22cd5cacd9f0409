"""Config validation (`jaxacc.io.config`, docs/config-reference.md): a good file loads to the
values it says,
and each kind of mistake is one `ConfigError`/`DataError` naming the key (or file, row, column).
"""

import math
import re

import numpy as np
import pytest
from helpers import BAD_CONFIGS, BAD_CSVS, BASE_TEXT, CONFIGS, CSV_INPUT, write_config

import jaxacc
from jaxacc.errors import ConfigError, DataError
from jaxacc.physics import parameters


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


# --- one set of rules for configs and batch members --------------------------------------
@pytest.mark.parametrize(
    "key, value, words",
    [
        ("geometry.gas_dead_volume", 3.0e-3, ("geometry.gas_dead_volume", "no stroke")),
        ("geometry.piston_diameter", 0.5, ("initial.position", "beyond the stroke")),
        ("input.frequency", -1.0, ("input.frequency", "must be > 0")),
        ("friction.viscous", -1.0, ("friction.viscous", "must be >= 0")),
    ],
)
def test_member_fails_exactly_the_check_a_config_fails(tmp_path, key, value, words):
    """A parameter set breaks a rule as a batch member iff the same values in a config file
    are refused, and with the same message (config.member_errors and from_dict share it)."""
    from jaxacc.io.schema import member_errors

    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    nominal = float(parameters.get(cfg.params, key))
    member = member_errors(cfg.params, (key,), np.array([[nominal], [value]]))
    assert member[0] == "" and all(w in member[1] for w in words), member
    table, name = key.split(".")
    old = next(ln for ln in BASE_TEXT.splitlines() if ln.startswith(f"{name} ="))
    with pytest.raises(ConfigError) as info:
        jaxacc.load_config(write_config(tmp_path, old, f"{name} = {value!r}"))
    assert str(info.value).endswith(member[1])


def test_member_rules_use_the_other_keys_nominal_values():
    """A rule between keys sees the swept key's value with the config's value of the others:
    a smaller diameter with the same dead volume is fine, the dead volume alone is not."""
    from jaxacc.io.schema import member_errors

    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    keys = ("geometry.gas_volume", "geometry.gas_dead_volume")
    rows = np.array([[2.0e-3, 1.0e-4], [2.0e-3, 2.0e-3], [5.0e-3, 3.0e-3], [1e-4, 1e-4]])
    bad = member_errors(cfg.params, keys, rows)
    assert bad[0] == "" and "no stroke" in bad[1] and bad[2] == "" and "no stroke" in bad[3]


# --- bad numbers and tables ------------------------------------------------------------------
@pytest.mark.parametrize(
    "old, new, words",
    [
        ("gas_volume = 2.0e-3", "gas_volume = " + "4" * 400, ("geometry.gas_volume", "too large")),
        ("sample_rate = 100.0", "sample_rate = 1e7", ("simulation.sample_rate", "samples")),
        ("sample_rate = 100.0", "sample_rate = 1e300", ("simulation.sample_rate", "samples")),
        ("rtol = 1.0e-6", "rtol = 1.0e-6\nmax_steps = " + "9" * 30, ("simulation.max_steps",)),
    ],
)
def test_huge_numbers_are_one_line_errors(tmp_path, old, new, words):
    with pytest.raises(ConfigError) as info:
        jaxacc.load_config(write_config(tmp_path, old, new))
    msg = str(info.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_a_key_that_must_be_a_table_says_so(tmp_path):
    """`input = 5` (a top-level key, before any table) said "[input]: missing required table"."""
    path = tmp_path / "bad.toml"
    without_input = BASE_TEXT.split("[input]")[0] + "[simulation]"
    without_input += BASE_TEXT.split("[simulation]")[1]
    path.write_text("input = 5\n" + without_input)
    with pytest.raises(ConfigError, match=r"input = 5: must be a table \(\[input\]"):
        jaxacc.load_config(path)
    text = "ambient = 293.15\n" + BASE_TEXT.replace("[ambient]\ntemperature = 293.15", "")
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"ambient = 293.15: must be a table"):
        jaxacc.load_config(path)


def test_utf8_bom_is_accepted_in_csv_and_toml(tmp_path):
    (tmp_path / "input.csv").write_text("\ufefft,q\n0.0,0.0\n1.0,1e-4\n2.0,0.0\n", "utf-8")
    path = write_config(tmp_path, *CSV_INPUT)
    path.write_text("\ufeff" + path.read_text(), "utf-8")
    cfg = jaxacc.load_config(path)
    np.testing.assert_allclose(float(cfg.params.input(0.5)), 5e-5, rtol=1e-14)


# --- None for what a config leaves out ---------------------------------------------------------
def test_absent_tables_and_values_are_none_and_set_the_flags(tmp_path):
    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    p, m = cfg.params, cfg.model
    assert p.wall is None and p.leakage is None and not m.wall and not m.leakage
    assert p.gas.mass is None and not m.mass_given
    assert p.initial.gas_temperature is None and not m.gas_temperature_given
    assert float(p.initial.position) == 0.0242 and m.position_given
    keys = parameters.keys(p)
    assert "wall.heat_capacity" not in keys and "gas.mass" not in keys
    assert "initial.position" in keys and "orifice.area" in keys  # given, though bypassed
    # the reasons a key has no effect follow from the None values
    for key, why in [
        ("wall.heat_capacity", "[wall] is off"),
        ("gas.mass", "precharge"),
        ("orifice.area", "bypasses the orifice"),
        ("initial.gas_temperature", "not set"),
    ]:
        with pytest.raises(
            ConfigError, match=rf"--set {re.escape(repr(key))}: has no effect .*{re.escape(why)}"
        ):
            cfg.require_active(key, "--set")
    no_orifice = BASE_TEXT.split("[orifice]")[0] + "[ambient]" + BASE_TEXT.split("[ambient]")[1]
    path = tmp_path / "no_orifice.toml"
    path.write_text(no_orifice)
    assert jaxacc.load_config(path).params.orifice is None
    mass_text = BASE_TEXT.split("[uncertainty]")[0].replace("precharge_pressure = 5.0e6\n", "")
    path.write_text(mass_text.replace("precharge_temperature = 293.15", "mass = 0.11"))
    gm = jaxacc.load_config(path)
    assert gm.model.mass_given and gm.params.gas.precharge_pressure is None
    assert float(gm.params.gas.mass) == 0.11


def test_model_flags_must_match_the_parameters():
    import dataclasses

    cfg = jaxacc.load_config(CONFIGS / "piston_100mm.toml")
    model = dataclasses.replace(cfg.model, wall=True)  # [wall] on, but no wall parameters
    with pytest.raises(ValueError, match="for_parameters"):
        model.derived(cfg.params)
    assert jaxacc.Accumulator.for_parameters(cfg.model.eos, cfg.params) == cfg.model
