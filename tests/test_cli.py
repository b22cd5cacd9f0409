"""The `jaxacc` command (`jaxacc.apps.cli`, docs/simulate.md): user errors are one line on stderr
with
exit code 2 and no traceback; a simulation that fails (cavitation, step limit) says so in
summary.json and on stderr, with exit code 1."""

import json
import os
import subprocess
import sys

import pytest
from helpers import BAD_CONFIGS, BAD_CSVS, BASE_TEXT, CONFIGS, CSV_INPUT, write_config

from jaxacc.apps import cli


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
        [sys.executable, "-m", "jaxacc.apps.cli", "simulate", str(path)],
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


# --- one line, exit 2, no traceback, nothing left in --out ---------------
BAD_INPUTS = {
    "400_digit_integer": (
        ["simulate"],
        ("gas_volume = 2.0e-3", "gas_volume = " + "7" * 400),
        ("geometry.gas_volume", "too large"),
    ),
    "output_too_large": (
        ["simulate"],
        ("sample_rate = 100.0", "sample_rate = 1e7"),
        ("simulation.sample_rate", "6.25e+08 saved samples"),
    ),
    "input_not_a_table": (
        ["simulate"],
        ("[input]\nkind", "[inputs]\nkind"),  # replaced below by a top-level `input = 5`
        ("input = 5", "must be a table"),
    ),
    "seed_overflow": (
        ["montecarlo", "--samples", "4", "--seed", "1180591620717411303424"],
        None,
        ("--seed", "1180591620717411303424"),
    ),
    "chunk_zero": (["montecarlo", "--samples", "4", "--chunk", "0"], None, ("--chunk", ">= 1")),
    "frequency_negative": (
        ["sweep", "--set", "input.frequency=-1"],
        None,
        ("input.frequency", "must be > 0"),
    ),
    # bad inputs of the adversarial sweep
    "sweep_chunk_zero": (
        ["sweep", "--set", "friction.coulomb=1,2", "--chunk", "0"],
        None,
        ("--chunk", ">= 1"),
    ),
    "set_empty_item": (
        ["sweep", "--set", "friction.coulomb=100,,200"],
        None,
        ("friction.coulomb", "empty item"),
    ),
    "samples_too_many": (["montecarlo", "--samples", "1000000000"], None, ("--samples", "1e+06")),
    "atol_one": (["simulate"], ("atol = 1.0e-9", "atol = 1.0"), ("simulation.atol", "< 1")),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_and_leaves_nothing(tmp_path, capsys, case):
    command, edit, words = BAD_INPUTS[case]
    path = tmp_path / "case.toml"
    text = BASE_TEXT if edit is None else BASE_TEXT.replace(*edit)
    if case == "input_not_a_table":
        text = "input = 5\n" + text.split("[inputs]")[0] + "[simulation]"
        text += BASE_TEXT.split("[simulation]")[1]
    path.write_text(text)
    out = tmp_path / "out"
    _one_line_error(capsys, [command[0], str(path), *command[1:], "--out", str(out)], *words)
    assert not out.exists()  # no empty folder, no checkpoint/


def test_import_changes_no_process_setting_and_the_cli_makes_them(tmp_path):
    """`import jaxacc` leaves EQX_ON_ERROR, float64 and the compilation cache alone (and does
    not import equinox); loading a config then names the fix; `jaxacc.apps.cli.main` sets all three
    (EQX_ON_ERROR before equinox is imported). Two fresh processes."""
    library = f"""
import os, sys, jax
import jaxacc
assert "EQX_ON_ERROR" not in os.environ and "equinox" not in sys.modules
assert not jax.config.jax_enable_x64 and not jax.config.jax_compilation_cache_dir
try:
    jaxacc.load_config({str(CONFIGS / "piston_100mm.toml")!r})
    raise SystemExit("float32 accepted")
except RuntimeError as e:
    assert "jaxacc.enable_float64()" in str(e), e
print("ok")
"""
    command = f"""
import os, sys, jax
from jaxacc.apps import cli
assert cli.main(["simulate", "missing.toml"]) == 2
assert os.environ["EQX_ON_ERROR"] == "nan" and "equinox" in sys.modules
import equinox._config
assert equinox._config.EQX_ON_ERROR == "nan" and jax.config.jax_enable_x64
assert jax.config.jax_compilation_cache_dir == {str(tmp_path / "cache")!r}
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k not in ("EQX_ON_ERROR",)}
    env["JAXACC_CACHE_DIR"] = str(tmp_path / "cache")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    for script in (library, command):
        res = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120
        )
        assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr


def test_enable_compilation_cache_is_the_opt_in(tmp_path):
    script = f"""
import jax, jaxacc
assert jaxacc.enable_compilation_cache({str(tmp_path)!r}) == {str(tmp_path)!r}
assert jax.config.jax_compilation_cache_dir == {str(tmp_path)!r}
assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
jaxacc.enable_float64()
assert jax.config.jax_enable_x64
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    res = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120
    )
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr
