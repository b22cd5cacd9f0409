"""`jaxacc monitor CONFIG --data A.csv --data B.csv ...`: many streams in one process (`Fleet`).

The streams in tests/data/monitor_fleet/ are 4 s virtual-rig runs of configs/piston_100mm.toml
(`jaxacc.monitor.scenarios.monitor_scenario(cfg, kind, 4.0, seed=s)`, columns t, q, p_hyd, x;
healthy_1: "healthy" seed 1, leak_2: "leak" seed 2, healthy_3: "healthy" seed 3), stored so
that the test does not compile the rig. One fleet run takes the three good streams and three
bad ones made from them here (a NaN sample, a 1 s gap, a stuck position sensor); each good
stream's estimates must equal those of its own single-stream `jaxacc monitor` run, and the bad
streams must be flagged in their own files without disturbing the others.
"""

import json

import numpy as np
import pytest
from helpers import CONFIGS, DATA

from jaxacc.apps import cli
from jaxacc.monitor.files import GAP_FACTOR, STUCK_SAMPLES

CONFIG = str(CONFIGS / "piston_100mm.toml")
GOOD = ("healthy_1", "leak_2", "healthy_3")


def _read(path):
    return np.genfromtxt(path, delimiter=",", names=True)


@pytest.fixture(scope="module")
def streams(tmp_path_factory):
    """The good streams and the bad ones: `nan` (a NaN in row 31: unreadable), `gap` (50
    samples dropped: a 1 s hole), `stuck` (x frozen for 60 samples) and `wild` (p_hyd = 900
    MPa in row 102, inside the reader's plausible range: the filter's update diverges)."""
    tmp = tmp_path_factory.mktemp("fleet")
    paths = {n: DATA / "monitor_fleet" / f"{n}.csv" for n in GOOD}
    lines = paths["healthy_1"].read_text().splitlines()
    nan = lines.copy()
    nan[30] = ",".join(nan[30].split(",")[:2] + ["nan"] + nan[30].split(",")[3:])
    gap = lines[:51] + lines[101:]
    stuck = lines[:121] + [
        ",".join(row.split(",")[:3] + [lines[120].split(",")[3]]) for row in lines[121:181]
    ]
    stuck += lines[181:]
    wild = lines.copy()
    wild[101] = ",".join(wild[101].split(",")[:2] + ["9e8"] + wild[101].split(",")[3:])
    for name, text in (("nan", nan), ("gap", gap), ("stuck", stuck), ("wild", wild)):
        paths[name] = tmp / f"{name}.csv"
        paths[name].write_text("\n".join(text) + "\n")
    return tmp, paths


@pytest.fixture(scope="module")
def fleet_run(streams):
    tmp, paths = streams
    out = tmp / "fleet"
    args = ["monitor", CONFIG, "--out", str(out), "--no-plot"]
    for name in ("healthy_1", "nan", "leak_2", "gap", "healthy_3", "stuck", "wild"):
        args += ["--data", str(paths[name])]
    rc = cli.main(args)
    return rc, out


def test_fleet_estimates_equal_single_runs(streams, fleet_run, capsys):
    """Each good stream's estimates.csv from the fleet run equals that of its own single-stream
    run (the same filter, vmapped over the streams), to 1e-9 of each value's magnitude plus its
    reported std (an estimate near zero, e.g. the gas mass rate, is compared on its std)."""
    tmp, paths = streams
    rc, out = fleet_run
    assert rc == 1  # two streams (nan, wild) could not be monitored: a failed run
    for name in GOOD[:2]:  # two single runs suffice: the third is in the fleet only
        single = tmp / f"single_{name}"
        assert cli.main(["monitor", CONFIG, "--data", str(paths[name]), "--out", str(single)]) == 0
        a, b = _read(single / "estimates.csv"), _read(out / name / "estimates.csv")
        assert a.dtype.names == b.dtype.names and len(a) == len(b) == 201
        for col in a.dtype.names:
            if col.endswith("_std") or col == "nis":
                scale = np.abs(a[col])
            else:
                scale = np.abs(a[col]) + (np.abs(a[col + "_std"]) if col != "t" else 0.0)
            assert np.all(np.abs(a[col] - b[col]) <= 1e-9 * scale + 1e-300), (name, col)
        s1 = json.loads((single / "monitor.json").read_text())
        s2 = json.loads((out / name / "monitor.json").read_text())
        assert s1["not_estimable"] == s2["not_estimable"] and s1["noise"] == s2["noise"]
        assert json.loads((single / "alarms.json").read_text()) == json.loads(
            (out / name / "alarms.json").read_text()
        )
    capsys.readouterr()


def test_bad_streams_flagged_in_their_own_files(fleet_run):
    rc, out = fleet_run
    fleet = json.loads((out / "fleet.json").read_text())["streams"]
    assert [n for n, s in fleet.items() if s["status"] == "ok"] == [
        "healthy_1",
        "leak_2",
        "gap",
        "healthy_3",
        "stuck",
    ]
    # NaN: the file is refused with the one-line reason (file, row, column) in its folder
    nan = json.loads((out / "nan" / "monitor.json").read_text())
    assert "row 31" in nan["error"] and "'p_hyd'" in nan["error"] and "not finite" in nan["error"]
    assert not (out / "nan" / "estimates.csv").exists()
    assert fleet["nan"]["status"] == "refused"
    # a divergence: that stream stops at the sample, its estimates end before it
    wild = json.loads((out / "wild" / "monitor.json").read_text())
    assert wild["stopped"]["t"] == pytest.approx(2.0) and "not finite" in wild["stopped"]["error"]
    assert wild["samples"] == 100 and len(_read(out / "wild" / "estimates.csv")) == 100
    assert fleet["wild"]["status"] == "stopped"
    # a gap: monitored across it (one long prediction), the hole named by row and length
    gap = json.loads((out / "gap" / "monitor.json").read_text())
    (g,) = gap["data_flags"]["gaps"]
    assert g["interval"] == pytest.approx(1.02) and g["interval"] > GAP_FACTOR * 0.02
    assert g["row"] == 52 and gap["samples"] == 151 and fleet["gap"]["suspect_data"]
    # a stuck position sensor: flagged with where and how long
    stuck = json.loads((out / "stuck" / "monitor.json").read_text())
    s = stuck["data_flags"]["stuck"]
    assert list(s) == ["x"] and s["x"]["samples"] == 61 >= STUCK_SAMPLES and s["x"]["row"] == 121
    for name in GOOD:
        assert not fleet[name]["suspect_data"]
        good = json.loads((out / name / "monitor.json").read_text())
        assert good["data_flags"] == {"gaps": [], "stuck": {}} and good["stopped"] is None
        assert good["samples"] == 201
