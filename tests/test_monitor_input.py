"""`jaxacc monitor` refuses streams it cannot vouch for, in one line before anything
is compiled: a stuck sensor (a constant channel, whose noise estimate would be the floor and
outweigh every other channel) and a stream whose pressures are orders of magnitude from the
config's precharge (a stream in MPa, not Pa); and what `fit` refuses (implausible magnitudes,
x outside the stroke, too few rows for a noise estimate)."""

import numpy as np
import pytest
from helpers import CONFIGS

from jaxacc.apps import cli
from jaxacc.io.report import write_trajectory

BASE = CONFIGS / "piston_100mm.toml"  # precharge 5 MPa


def _stream(path, p_gas, n=300, mm=False):
    rng = np.random.default_rng(1)
    t = np.arange(n) / 100.0
    cols = dict(
        t=t,
        q=1e-4 * np.sin(2 * np.pi * 0.5 * t),
        p_gas=p_gas(rng, n),
        p_hyd=5.6e6 + 1e4 * rng.standard_normal(n),
        x=0.03 + 2e-5 * rng.standard_normal(n),
    )
    if mm:
        cols["x"] = cols["x"] * 1e3
    write_trajectory(path, cols)
    return path


CASES = {
    "stuck_sensor": (lambda rng, n: np.full(n, 5.6e6), ("'p_gas'", "constant", "stuck sensor")),
    "in_MPa": (lambda rng, n: 5.6 + 0.01 * rng.standard_normal(n), ("'p_gas'", "is it in MPa?")),
    "in_kPa_scaled": (lambda rng, n: 5.6e3 + 10 * rng.standard_normal(n), ("'p_gas'", "in MPa?")),
    "in_mPa": (lambda rng, n: 5.6e9 + 1e7 * rng.standard_normal(n), ("'p_gas'", "SI units")),
    "x_in_mm": (lambda rng, n: 5.6e6 + 1e4 * rng.standard_normal(n), ("'x'", "stroke")),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_stream_refused_in_one_line(tmp_path, capsys, case):
    p_gas, words = CASES[case]
    data = _stream(tmp_path / "stream.csv", p_gas, mm=case == "x_in_mm")
    out = tmp_path / "out"
    assert cli.main(["monitor", str(BASE), "--data", str(data), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxacc: error: ") and str(data) in err[0], err
    for w in words:
        assert w in err[0], (w, err)
    assert not out.exists()


def _fake_run_stream(first_sample_seconds=0.0):
    """`files.run_stream` without a filter: constant estimates, the first sample taking
    `first_sample_seconds` (a "compilation")."""
    import time

    from jaxacc.monitor import files

    def fake(cfg, m, alarm, noise=None, tuning=None, progress=None):
        keys = [k for _, k in files.COLUMNS]
        rows = []
        for k, t in enumerate(m.t):
            if k == 0:
                time.sleep(first_sample_seconds)
            rows.append(
                dict(t=float(t), nis=1.0, unidentified={})
                | {key: 1.0 for key in keys}
                | {f"{key}_std": 0.1 for key in keys}
            )
            if progress is not None:
                progress(k)
        mon = type("Mon", (), dict(alarms=[], channels=tuple(m.channels), alarm_threshold=4e6))
        return rows, mon, {c: 1.0 for c in m.channels}

    return fake


def test_throughput_excludes_the_first_sample(tmp_path, monkeypatch):
    """The speed in monitor.json counts the samples after the first, whose update compiles the
    filter: a stream whose first sample takes 0.5 s and the rest ~nothing reports > 1000
    samples/s (counting the first would give < 600)."""
    import json

    from jaxacc.monitor import files

    monkeypatch.setattr(files, "run_stream", _fake_run_stream(0.5))
    data = _stream(tmp_path / "stream.csv", lambda rng, n: 5.6e6 + 1e4 * rng.standard_normal(n))
    summary, _ = files.run_files(BASE, data, tmp_path / "out")
    assert summary["first_sample_time"] >= 0.5
    assert summary["sample_rate_sustained"] > 1000.0, summary
    assert json.loads((tmp_path / "out" / "monitor.json").read_text())["samples"] == 300


def _interrupt_in_plot(monkeypatch, out, staged, after=1):
    """Replace `files.plot_monitor` by a check that nothing is in `out` yet while the run's
    files are in its `.partial-<pid>/` folder (what a killed run leaves: a folder that says it
    did not finish), then Ctrl-C at the `after`-th plot."""
    from jaxacc.monitor import files

    calls = []

    def plot(path, *args, **kwargs):
        calls.append(path)
        (partial,) = out.glob(".partial-*")
        assert sorted(str(p.relative_to(partial)) for p in partial.rglob("*.*")) == staged(calls)
        assert not any(
            p.name.endswith((".csv", ".json")) for p in out.rglob("*") if partial not in p.parents
        )
        if len(calls) == after:
            raise KeyboardInterrupt
        path.write_text("png")
        return path

    monkeypatch.setattr(files, "plot_monitor", plot)
    return calls


def test_interrupted_monitor_leaves_no_results(tmp_path, monkeypatch, capsys):
    """The files are staged: during the run they are in DIR/.partial-<pid>/ only; Ctrl-C (or
    SIGTERM) before the last one leaves DIR without results, lock or staging folder."""
    from jaxacc.monitor import files

    monkeypatch.setattr(files, "run_stream", _fake_run_stream())
    data = _stream(tmp_path / "stream.csv", lambda rng, n: 5.6e6 + 1e4 * rng.standard_normal(n))
    out = tmp_path / "out"
    staged = lambda calls: ["alarms.json", "estimates.csv", "monitor.json"]  # noqa: E731
    calls = _interrupt_in_plot(monkeypatch, out, staged)
    assert cli.main(["monitor", str(BASE), "--data", str(data), "--out", str(out)]) == 130
    assert len(calls) == 1 and capsys.readouterr().err.strip().endswith("jaxacc: interrupted")
    assert list(out.iterdir()) == []


def test_interrupted_fleet_leaves_no_results(tmp_path, monkeypatch, capsys):
    """The fleet's DIR/<stream>/ folders and fleet.json are staged together: Ctrl-C while the
    second stream's plot is drawn leaves no stream folder (the first one's complete files
    included); a run that finishes has them all and no staging folder."""
    from jaxacc.monitor import files

    def fake_fleet(cfg, measurements, alarm=0.95, tuning=None):
        fleet = type(
            "FakeFleet",
            (),
            dict(
                channels=("p_gas",),
                alarm_threshold=4e6,
                alarms=[[], []],
                failed=np.full(2, np.inf),
                errors=["", ""],
                not_estimable=lambda self, i: {},
            ),
        )()
        keys = [k + s for _, k in files.COLUMNS for s in ("", "_std")] + ["nis"]
        cols = {"t": np.arange(3.0)} | {k: np.ones(3) for k in keys}
        return {n: (cols, fleet, i, {"p_gas": 1.0}) for i, n in enumerate(measurements)}

    monkeypatch.setattr(files, "run_fleet", fake_fleet)
    data = _stream(tmp_path / "stream.csv", lambda rng, n: 5.6e6 + 1e4 * rng.standard_normal(n))
    out = tmp_path / "fleet"
    per_stream = ["alarms.json", "estimates.csv", "monitor.json"]

    def staged(calls):
        done = [f"stream/{f}" for f in per_stream + ["monitor.png"]] if len(calls) > 1 else []
        return sorted(done + [f"{calls[-1].parent.name}/{f}" for f in per_stream])

    argv = ["monitor", str(BASE), "--data", str(data), "--data", str(data), "--out", str(out)]
    _interrupt_in_plot(monkeypatch, out, staged, after=2)
    assert cli.main(argv) == 130
    assert capsys.readouterr().err.strip().endswith("jaxacc: interrupted")
    assert list(out.iterdir()) == []
    _interrupt_in_plot(monkeypatch, out, staged, after=3)  # no interruption
    assert cli.main(argv) == 0
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    streams = [f"{s}/{f}" for s in ("stream", "stream_2") for f in per_stream + ["monitor.png"]]
    assert written == sorted([".outputs", "fleet.json", *streams])
