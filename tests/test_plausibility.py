"""Nonsense inputs and faults: values outside the range in which the physics was
checked are warned about by name, a step limit before the first step is reported as such, a
full disk names its file (exit 1), outputs appear all at once or not at all, SIGTERM is Ctrl-C,
every command takes the `--out` lock, and a NaN Jacobian is a rejected step with its cause.

Most cases need no new solve: the CLI's solver is replaced by the solution of the shared
`cycle_100mm` fixture where only the plumbing around it is under test."""

import csv
import errno
import json
import os
import signal
import threading

import numpy as np
import pytest
from helpers import BASE_TEXT, CONFIGS, config_with

import jaxacc
from jaxacc.apps import cli
from jaxacc.errors import ConfigError
from jaxacc.io import plausibility, report
from jaxacc.io.outputs import Outputs, clear
from jaxacc.solve import Status
from jaxacc.studies import montecarlo, sweep

BASE = CONFIGS / "piston_100mm.toml"


def _errors(capsys):
    """The CLI's lines on stderr, without its progress line before a compile."""
    lines = capsys.readouterr().err.splitlines()
    return [
        ln for ln in lines if ln.startswith("jaxacc") and not ln.startswith("jaxacc: compiling")
    ]


def test_range_warnings_name_each_value():
    """The config's pressure and temperature keys and a run's extremes outside the EOS's
    checked range (BWR: 1-40 MPa, 250-400 K) are named; the shipped config gives none; the
    Span (2000) equation was checked to 60 MPa."""
    cfg = jaxacc.load_config(BASE)
    assert plausibility.range_warnings(cfg.model, cfg.params, {"p_gas_max": 20e6}) == []
    hot = config_with(BASE, gas={"precharge_pressure": 1e9}, ambient={"temperature": 450.0})
    said = plausibility.range_warnings(hot.model, hot.params, {"p_gas_max": 50e6})
    assert len(said) == 3, said
    assert said[0].startswith("gas.precharge_pressure = 1000 MPa") and "bwr" in said[0]
    assert said[1].startswith("ambient.temperature = 450 K") and "250-400 K" in said[1]
    assert said[2].startswith("p_gas max = 50 MPa")
    span = config_with(BASE, gas={"model": "span2000"})
    assert plausibility.range_warnings(span.model, span.params, {"p_gas_max": 50e6}) == []


def test_input_table_not_covering_the_run_is_warned(tmp_path):
    (tmp_path / "late.csv").write_text("t,q\n5.0,0.0\n6.0,1e-4\n7.0,0.0\n")
    text = BASE_TEXT.replace(
        'kind = "flow_sine"\namplitude = 1.0e-4\nfrequency = 0.032\noffset = 0.0',
        'kind = "csv"\npath = "late.csv"',
    )
    (tmp_path / "late.toml").write_text(text)
    cfg = jaxacc.load_config(tmp_path / "late.toml")
    (said,) = plausibility.input_warnings(cfg.params, cfg.settings)
    assert "starts at t = 5 s and ends at t = 7 s" in said and "0-62.5 s" in said
    assert plausibility.input_warnings(*_params_settings(BASE)) == []


def _params_settings(path):
    cfg = jaxacc.load_config(path)
    return cfg.params, cfg.settings


def test_simulate_warns_on_stderr_and_in_summary(tmp_path, capsys, solved):
    path = tmp_path / "hot.toml"
    path.write_text(BASE_TEXT.replace("precharge_pressure = 5.0e6", "precharge_pressure = 1.0e9"))
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 0
    warned = [ln for ln in _errors(capsys) if ln.startswith("jaxacc: warning: ")]
    assert len(warned) == 1 and "gas.precharge_pressure = 1000 MPa" in warned[0]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["warnings"] == [warned[0].removeprefix("jaxacc: warning: ")]


def test_full_disk_exits_1_naming_the_file(tmp_path, capsys, solved, monkeypatch):
    """ENOSPC from `write()` knows no file name: the command names trajectory.csv, exits 1 (not
    the user's mistake), and leaves no half set of outputs and no lock."""

    def full(path, cols):
        with open(path, "w") as f:
            f.write("t,x\n")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(report, "write_trajectory", full)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(BASE), "--out", str(out)]) == 1
    said = _errors(capsys)
    assert len(said) == 1 and "No space left on device" in said[0], said
    assert said[0].endswith(str(out / "trajectory.csv"))
    assert sorted(p.name for p in out.iterdir()) == []


def test_sigterm_is_handled_as_ctrl_c(tmp_path, capsys, solved):
    """SIGTERM (a batch system's time limit) while the command runs: exit 130, the lock
    released, none of the outputs written."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers are installed from the main thread only")
    solved.append(lambda: os.kill(os.getpid(), signal.SIGTERM))
    out = tmp_path / "out"
    handler = signal.getsignal(signal.SIGTERM)
    assert cli.main(["simulate", str(BASE), "--out", str(out)]) == 130
    assert _errors(capsys) == ["jaxacc: interrupted"]
    assert list(out.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is handler  # restored


def test_outputs_all_or_none(tmp_path):
    """Staged files appear in the folder only once all are written; an error leaves the
    folder as it was (an earlier file kept), with no staging folder."""
    (tmp_path / "old.csv").write_text("kept")
    with pytest.raises(RuntimeError), Outputs(tmp_path) as stage:
        (stage.dir / "a.csv").write_text("1")
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"]
    with Outputs(tmp_path) as stage:
        (stage.dir / "a.csv").write_text("1")
        (stage.dir / "b.png").write_text("2")
        assert not (tmp_path / "a.csv").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".outputs", "a.csv", "b.png", "old.csv"]
    with Outputs(tmp_path) as stage:  # a later set without b.png: the stale one goes
        (stage.dir / "a.csv").write_text("3")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".outputs", "a.csv", "old.csv"]
    clear(tmp_path)  # starting over: the set goes, a file that is not one of ours stays
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"]


def test_step_limit_before_first_step(tmp_path, capsys):
    """`max_steps = 1`: the cause is the step limit (not "first Newton solve failed"), and
    trajectory.csv holds the t = 0 row, the initial state."""
    text = BASE_TEXT.replace("duration = 62.5", "duration = 0.5")
    text = text.replace("sample_rate = 100.0", "sample_rate = 10.0")
    path = tmp_path / "one_step.toml"
    path.write_text(text.replace("atol = 1.0e-9", "atol = 1.0e-9\nmax_steps = 1"))
    out = tmp_path / "out"
    assert cli.main(["simulate", str(path), "--out", str(out)]) == 1
    said = _errors(capsys)
    assert len(said) == 1 and Status.STEP_LIMIT.message in said[0], said
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status_code"] == Status.STEP_LIMIT
    rows = np.atleast_2d(np.genfromtxt(out / "trajectory.csv", delimiter=",", skip_header=1))
    cfg = jaxacc.load_config(path)
    y0 = cfg.model.initial_state(cfg.params, cfg.model.derived(cfg.params))
    assert rows.shape[0] >= 1 and rows[0, 0] == 0.0
    assert rows[0, 1] == pytest.approx(float(y0[cfg.model.index("x")]), rel=1e-9)


@pytest.mark.parametrize(
    "item, words",
    [
        ("friction.coulomb=100,,200", "empty item"),
        ("friction.coulomb=100,200,", "empty item"),
    ],
)
def test_empty_set_item_refused(item, words):
    with pytest.raises(ConfigError, match=words):
        sweep.parse_sets([item], jaxacc.load_config(BASE))


def test_huge_products_refused_before_anything_is_built(tmp_path):
    cfg = jaxacc.load_config(BASE)
    many = ",".join(str(100.0 + i) for i in range(10_000))
    with pytest.raises(ConfigError, match=r"10000 x 10000 = 1e\+08 cases"):
        sweep.parse_sets([f"friction.coulomb={many}", f"friction.static={many}"], cfg)
    with pytest.raises(ConfigError, match="--samples must be in"):
        montecarlo.run(cfg, 10**8, out=tmp_path / "mc")
    assert not (tmp_path / "mc").exists()


def _measurement(path, p=5.6e6, n=200):
    rng = np.random.default_rng(0)
    t = np.arange(n) / 100.0
    cols = dict(
        t=t,
        q=1e-4 * np.sin(2 * np.pi * 0.5 * t),
        p_gas=p + 1e4 * rng.standard_normal(n),
        x=0.03 + 2e-5 * rng.standard_normal(n),
    )
    report.write_trajectory(path, cols)
    return path


def test_fit_and_monitor_take_the_out_lock(tmp_path, capsys):
    """A folder locked by a live process (this one): `fit` and `monitor` refuse in one line
    (exit 2) before they compute anything."""
    data = _measurement(tmp_path / "m.csv")
    out = tmp_path / "out"
    out.mkdir()
    (out / ".jaxacc.lock").write_text(f"{os.uname().nodename} {os.getpid()}\n")
    argvs = [
        ["fit", str(BASE), "--data", str(data), "--free", "friction.coulomb"],
        ["monitor", str(BASE), "--data", str(data)],
    ]
    for argv in argvs:
        assert cli.main([*argv, "--out", str(out)]) == 2
        said = _errors(capsys)
        assert len(said) == 1 and "in use by another jaxacc run" in said[0], (argv, said)
    assert sorted(p.name for p in out.iterdir()) == [".jaxacc.lock"]


class _NanJacobian:
    """A two-parameter least-squares problem (residuals u - 1) whose Jacobian is NaN at every
    point but the start: what jax.grad through a solve returned now and then."""

    def __init__(self):
        self.free = type("Free", (), {"keys": ["a", "b"]})()
        self.calls = 0

    def u0(self):
        return np.zeros(2)

    def values(self, u):
        return dict(zip(self.free.keys, map(float, u), strict=True))

    def residuals(self, u):
        return np.asarray(u) - 1.0, 0

    def jacobian(self, u):
        self.calls += 1
        J = np.eye(2) if self.calls == 1 else np.full((2, 2), np.nan)
        return (np.asarray(u) - 1.0, 0), J


def test_nan_jacobian_is_a_rejected_step_with_its_cause():
    from fitting import optimize

    res = optimize.fit(_NanJacobian(), iterations=3, progress=False)
    assert np.all(np.isfinite(res["u"])) and np.isfinite(res["loss"])
    assert res["failures"] and set(res["failures"]) == {optimize.NAN_JACOBIAN}
    assert np.all(np.isfinite(res["J"]))  # the last accepted point's, never a NaN one


_IN_RANGE = dict(p_gas_min=5e6, T_gas_min=290.0, T_gas_max=300.0)  # metrics of a plain run


def test_member_warnings_name_each_member_and_key():
    """A batch member's varied pressure/temperature keys and its simulated extremes are
    checked as a config's are; the config's own values once; invalid and failed members
    are left out (an invalid one has its cause, a failed one no extremes)."""
    from jaxacc.solve import metrics as M

    hot = config_with(BASE, ambient={"temperature": 450.0})
    keys = ("gas.precharge_pressure", "friction.coulomb")
    rows = np.array([[5e6, 100.0], [5e7, 100.0], [5e6, 100.0], [9e7, 100.0]])
    metrics = np.array([[_IN_RANGE.get(k, 1.0) for k in M.NAMES]] * 4)
    metrics[:, M.NAMES.index("p_gas_max")] = [45e6, 60e6, 80e6, 20e6]
    ok = np.array([True, True, False, True])
    invalid = np.array(["", "", "", "a config rule"])
    config, members = plausibility.member_warnings(
        hot.model, hot.params, keys, rows, metrics, ok, M.NAMES, invalid
    )
    assert len(config) == 1 and config[0].startswith("ambient.temperature = 450 K")
    assert sorted(members) == [0, 1]
    assert [w.split(" is ")[0] for w in members[0]] == ["p_gas max = 45 MPa"]
    assert [w.split(" is ")[0] for w in members[1]] == [
        "gas.precharge_pressure = 50 MPa",
        "p_gas max = 60 MPa",
    ]


def _fake_chunks(p_gas_max):
    """`chunk_results` without a batch: every member OK with p_gas_max from `p_gas_max(row)`
    (the other metrics plain, trajectories constant)."""
    from jaxacc.solve import metrics as M
    from jaxacc.studies.sketch import TRACKED

    def fake(job, rows, start=0, **kwargs):
        lo, hi = start, len(rows)
        n = hi - lo
        metrics = {k: np.full(n, _IN_RANGE.get(k, 1.0)) for k in M.NAMES}
        metrics["p_gas_max"] = np.array([p_gas_max(r) for r in rows[lo:hi]])
        traj = {k: np.ones((n, len(job.settings.ts))) for k in TRACKED}
        yield lo, hi, dict(metrics=metrics, status=np.zeros(n), steps=np.ones(n), traj=traj)

    return fake


def test_sweep_members_warned_by_index_on_stderr_and_in_warnings_json(
    tmp_path, capsys, monkeypatch
):
    """`--set gas.precharge_pressure=5e6,5e7`: case 1 (50 MPa, above the BWR's 40) is named
    with its key, case 0 for its simulated p_gas max (45 MPa, faked), on stderr and in
    DIR/warnings.json."""
    monkeypatch.setattr(
        sweep, "chunk_results", _fake_chunks(lambda r: 45e6 if r[0] < 1e7 else 20e6)
    )
    out = tmp_path / "out"
    argv = ["sweep", str(BASE), "--set", "gas.precharge_pressure=5e6,5e7", "--out", str(out)]
    assert cli.main(argv) == 0
    warned = [ln for ln in _errors(capsys) if ln.startswith("jaxacc: warning: ")]
    assert [w.split(" is ")[0] for w in warned] == [
        "jaxacc: warning: case 0: p_gas max = 45 MPa",
        "jaxacc: warning: case 1: gas.precharge_pressure = 50 MPa",
    ]
    said = json.loads((out / "warnings.json").read_text())
    assert said["config"] == [] and [c["case"] for c in said["cases"]] == [0, 1]
    assert said["cases"][1]["warnings"] == [warned[1].split("case 1: ")[1]]
    # the same folder again, a sweep without warnings: no warnings.json left from the first
    monkeypatch.setattr(sweep, "chunk_results", _fake_chunks(lambda r: 20e6))
    assert cli.main([*argv[:3], "gas.precharge_pressure=5e6,6e6", *argv[4:]]) == 0
    assert not (out / "warnings.json").exists() and (out / "sweep.csv").exists()


def test_montecarlo_draws_warned_by_sample_index(tmp_path, monkeypatch):
    """Draws of the precharge from 35-45 MPa: each draw above 40 MPa is in warnings.json with
    its sample index (the row of samples.csv), and no other."""
    cfg = config_with(
        BASE, uncertainty={"gas.precharge_pressure": {"dist": "uniform", "low": 35e6, "high": 45e6}}
    )
    monkeypatch.setattr(montecarlo, "chunk_results", _fake_chunks(lambda r: 20e6))
    out = tmp_path / "mc"
    res = montecarlo.run(cfg, 20, out=out, progress=False, sensitivity=False, plots=False)
    with (out / "samples.csv").open() as f:
        rows = list(csv.DictReader(f))
    high = [int(r["sample"]) for r in rows if float(r["gas.precharge_pressure"]) > 40e6]
    said = json.loads((out / "warnings.json").read_text())
    assert 0 < len(high) < 20 and [s["sample"] for s in said["samples"]] == high
    assert sorted(res["warnings"][1]) == high
