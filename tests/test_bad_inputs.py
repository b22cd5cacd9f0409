"""The second adversarial sweep of bad inputs (issue 25): odd CSV encodings and layouts, TOML
values of the wrong kind, non-finite and absurd sizes, unicode names, non-numeric `--set`
values, huge fit counts. Each one is refused before anything is compiled or written: one line
`jaxacc: error: ...` naming the file / row / column / key, exit 2, no traceback, no folder."""

import numpy as np
import pytest
from helpers import BASE_TEXT, CSV_INPUT

from jaxacc.apps import cli

GOOD_INPUT = "t,q\n0.0,0.0\n1.0,1e-4\n2.0,0.0\n"
INPUT_CSVS = {  # the config's input table (kind = "csv"): bytes written, words of the error
    "utf16": (GOOD_INPUT.encode("utf-16"), ("not a readable CSV text file",)),
    "latin1_header": ("t,q\u00b5\n0,0\n1,0\n2,0\n".encode("latin-1"), ("not a readable CSV",)),
    "semicolons": (GOOD_INPUT.replace(",", ";").encode(), ("row 1", "'t;q'")),
    "empty": (b"", ("needs a header row and at least two data rows",)),
    "header_only": (b"t,q\n", ("needs a header row",)),
    "extra_cell": (b"t,q\n0.0,0.0\n1.0,1e-4,5\n2.0,0.0\n", ("row 3", "3 values for 2 columns")),
    "decimal_comma": (b"t,q\n0,0,0\n1,0,0.0001\n2,0,0\n", ("row 2", "3 values for 2 columns")),
    "time_decreasing": (b"t,q\n2.0,0.0\n1.0,1e-4\n0.0,0.0\n", ("row 3", "'t'", "increasing")),
    "inf_cell": (b"t,q\n0.0,0.0\n1.0,inf\n2.0,0.0\n", ("row 3", "'q'", "not finite")),
    "hex_cell": (b"t,q\n0.0,0.0\n1.0,0x10\n2.0,0.0\n", ("row 3", "'0x10'", "not a number")),
}

CONFIG_EDITS = {  # (this text of piston_100mm.toml, replaced by this): words of the error
    "unicode_key": (
        ("piston_mass = 2.0", 'piston_mass = 2.0\n"piston_m\u00e4ss" = 2.0'),
        ("geometry.piston_m\u00e4ss", "unknown key"),
    ),
    "unicode_table": (
        ("[ambient]", '["g\u00e9ometry"]\nx = 1\n\n[ambient]'),
        ("[g\u00e9ometry]", "unknown table"),
    ),
    "duration_negative": (
        ("duration = 62.5", "duration = -2.0"),
        ("simulation.duration", "must be > 0"),
    ),
    "duration_minus_inf": (
        ("duration = 62.5", "duration = -inf"),
        ("simulation.duration", "not finite"),
    ),
    "precharge_nan": (
        ("precharge_pressure = 5.0e6", "precharge_pressure = nan"),
        ("gas.precharge_pressure", "not finite"),
    ),
    "sample_rate_inf": (
        ("sample_rate = 100.0", "sample_rate = inf"),
        ("simulation.sample_rate", "not finite"),
    ),
    "duration_1e300": (
        ("duration = 62.5", "duration = 1e300"),
        ("simulation.duration", "saved samples"),
    ),
    "max_steps_1e12": (
        ("atol = 1.0e-9", "atol = 1.0e-9\nmax_steps = 1000000000000"),
        ("simulation.max_steps", "must be <="),
    ),
    "bool_for_number": (
        ("piston_mass = 2.0", "piston_mass = true"),
        ("geometry.piston_mass", "expected a number, got bool"),
    ),
    "array_for_number": (
        ("piston_mass = 2.0", "piston_mass = [2.0]"),
        ("geometry.piston_mass", "got list"),
    ),
    "date_for_number": (
        ("piston_mass = 2.0", "piston_mass = 1979-05-27"),
        ("geometry.piston_mass", "got date"),
    ),
    "toml_syntax_error": (("[ambient]", "[ambient"), ("not valid TOML", "line")),
    "uncertainty_unknown_dist": (
        (
            '"gas.precharge_pressure" = { dist = "uniform", low = 4.9e6, high = 5.1e6 }',
            '"gas.precharge_pressure" = { dist = "cauchy", scale = 1.0 }',
        ),
        ("gas.precharge_pressure", "needs dist = one of"),
    ),
    "uncertainty_string_key": (
        (
            '"gas.precharge_pressure" = { dist = "uniform", low = 4.9e6, high = 5.1e6 }',
            '"gas.model" = { dist = "normal", std = 1.0 }',
        ),
        ("'gas.model'", "not a numeric parameter"),
    ),
}

SETS = {  # sweep --set: words of the error
    "friction.coulomb=abc": ("friction.coulomb", "'abc' is not a comma-separated list"),
    "friction.coulomb=true": ("friction.coulomb", "'true' is not"),
    "geometry.piston_diameter=inf": ("geometry.piston_diameter", "finite"),
    "friction.c\u00f6ulomb=1,2": ("friction.c\u00f6ulomb", "not a numeric parameter"),
}

FIT_COUNTS = {  # fit options: words of the error
    ("--iterations", "1000000000"): ("--iterations", "more than 10000"),
    ("--adam", "1000000000"): ("--adam", "more than 10000"),
    ("--starts", "1000000000"): ("--starts", "more than 4096"),
}


def _refused(capsys, argv, words, out):
    assert cli.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("jaxacc: compiling")]
    assert len(lines) == 1 and lines[0].startswith("jaxacc: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()


@pytest.mark.parametrize("case", sorted(INPUT_CSVS))
def test_bad_input_table(tmp_path, capsys, case):
    data, words = INPUT_CSVS[case]
    (tmp_path / "input.csv").write_bytes(data)
    (tmp_path / "c.toml").write_text(BASE_TEXT.replace(*CSV_INPUT))
    words = (str(tmp_path / "input.csv"), *words)
    _refused(capsys, ["simulate", str(tmp_path / "c.toml")], words, tmp_path / "out")


@pytest.mark.parametrize("case", sorted(CONFIG_EDITS))
def test_bad_config_value(tmp_path, capsys, case):
    (old, new), words = CONFIG_EDITS[case]
    assert old in BASE_TEXT
    path = tmp_path / "c.toml"
    path.write_text(BASE_TEXT.replace(old, new, 1))
    command = "montecarlo" if case.startswith("uncertainty") else "simulate"
    argv = [command, str(path), *(["--samples", "4"] if command == "montecarlo" else [])]
    _refused(capsys, argv, (str(path), *words), tmp_path / "out")


@pytest.mark.parametrize("item", sorted(SETS))
def test_bad_set_value(tmp_path, capsys, item):
    path = tmp_path / "c.toml"
    path.write_text(BASE_TEXT)
    _refused(capsys, ["sweep", str(path), "--set", item], SETS[item], tmp_path / "out")


def _stream(path, n=300, duplicate_row=None):
    """A measurement CSV of n rows at 100 Hz (t, q, p_gas, x), row `duplicate_row` doubled."""
    rng = np.random.default_rng(0)
    t = np.arange(n) / 100.0
    q, p_gas = 1e-4 * np.sin(np.pi * t), 5.6e6 + 1e4 * rng.standard_normal(n)
    x = 0.03 + 2e-5 * rng.standard_normal(n)
    rows = [f"{t[i]:.10g},{q[i]:.10g},{p_gas[i]:.10g},{x[i]:.10g}" for i in range(n)]
    if duplicate_row is not None:
        rows.insert(duplicate_row, rows[duplicate_row - 1])
    path.write_text("t,q,p_gas,x\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("option", sorted(FIT_COUNTS))
def test_fit_counts_beyond_reason(tmp_path, capsys, option):
    """A count of 1e9 (a typo for 1e3?) would run for days or not fit in memory: refused."""
    data = _stream(tmp_path / "m.csv")
    argv = ["fit", str(_config(tmp_path)), "--data", str(data)]
    argv += ["--free", "friction.coulomb", *option]
    _refused(capsys, argv, FIT_COUNTS[option], tmp_path / "out")


def _config(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(BASE_TEXT)
    return path


def test_measurement_with_a_repeated_time_row(tmp_path, capsys):
    data = _stream(tmp_path / "m.csv", duplicate_row=50)
    argv = ["fit", str(_config(tmp_path)), "--data", str(data), "--free", "friction.coulomb"]
    _refused(capsys, argv, (str(data), "row 52", "'t'", "increasing"), tmp_path / "out")


def test_measurement_with_a_unicode_column(tmp_path, capsys):
    data = _stream(tmp_path / "m.csv")
    data.write_text(data.read_text().replace("p_gas", "p_gas\u00b2", 1))
    argv = ["monitor", str(_config(tmp_path)), "--data", str(data)]
    _refused(capsys, argv, (str(data), "row 1", "'p_gas\u00b2'"), tmp_path / "out")


def test_precharge_alarm_nan(tmp_path, capsys):
    data = _stream(tmp_path / "m.csv")
    argv = ["monitor", str(_config(tmp_path)), "--data", str(data), "--precharge-alarm", "nan"]
    _refused(capsys, argv, ("--precharge-alarm", "nan"), tmp_path / "out")
