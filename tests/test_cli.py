"""The `jaxacc` command (`jaxacc.cli`, SPEC section 4): user errors are one line on stderr with
exit code 2 and no traceback; a simulation that fails (cavitation, step limit) says so in
summary.json and on stderr, with exit code 1."""

import json
import subprocess
import sys

import pytest
from helpers import BAD_CONFIGS, BAD_CSVS, BASE_TEXT, CSV_INPUT, write_config

from jaxacc import cli


def _one_line_error(capsys, argv, *words):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxacc: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, err)


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_config(tmp_path, capsys, case):
    old, new, words = BAD_CONFIGS[case]
    path = write_config(tmp_path, old, new)
    _one_line_error(capsys, ["simulate", str(path), "--out", str(tmp_path / "out")], *words)
    assert not (tmp_path / "out").exists()  # nothing ran


@pytest.mark.parametrize("case", sorted(BAD_CSVS))
def test_bad_csv(tmp_path, capsys, case):
    text, words = BAD_CSVS[case]
    (tmp_path / "input.csv").write_text(text)
    path = write_config(tmp_path, *CSV_INPUT)
    _one_line_error(
        capsys, ["simulate", str(path), "--out", str(tmp_path / "out")], "input.csv", *words
    )


def test_missing_file(tmp_path, capsys):
    _one_line_error(capsys, ["simulate", str(tmp_path / "nope.toml")], "nope.toml")


def test_console_script_prints_no_traceback(tmp_path):
    path = write_config(tmp_path, *BAD_CONFIGS["nan"][:2])
    res = subprocess.run(
        [sys.executable, "-m", "jaxacc.cli", "simulate", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.strip().count("\n") == 0 and "gas.thermal_time_constant" in res.stderr


FAILURES = {
    # The line pressure steps to -0.5 MPa: the piston is pushed to x = 0 and the orifice then
    # drains the fluid until p_hyd < 0. (A flow input that drains more than the fluid volume is
    # not used: past cavitation p_hyd falls at B q / V_f0 ~ 7.5e12 Pa/s, the fluid volume is
    # squeezed to zero by the stop within ~40 us, and the solver grinds to the 200 000-step limit
    # in ~90 s, reported as "step limit", not as cavitation.)
    "cavitation": (
        (
            'kind = "flow_sine"\namplitude = 1.0e-4\nfrequency = 0.032\noffset = 0.0',
            'kind = "pressure_step"\ninitial = 6.0e6\nfinal = -0.5e6\ntime = 0.1',
        ),
        ("position = 0.0242", "# position"),
        ("duration = 62.5", "duration = 2.0"),
        "cavitation",
    ),
    "step_limit": (
        ("rtol = 1.0e-6", "rtol = 1.0e-6\nmax_steps = 10"),
        ("duration = 62.5", "duration = 5.0"),
        "step limit",
    ),
}


@pytest.mark.parametrize("case", sorted(FAILURES))
def test_failed_simulation_is_reported(tmp_path, capsys, case):
    *edits, word = FAILURES[case]
    text = tmp_path / "base.toml"
    body = BASE_TEXT
    for old, new in edits:
        assert old in body
        body = body.replace(old, new, 1)
    text.write_text(body)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(text), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and word in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert word in summary["status"] and summary["status_code"] != 0
