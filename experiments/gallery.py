"""The gallery of docs/gallery.md: four short cases, each run by the one command the page shows.

    jaxacc simulate examples/gallery/pressure_step.toml --out runs/gallery/pressure_step
    jaxacc simulate examples/gallery/vertical.toml --out runs/gallery/vertical
    jaxacc simulate examples/gallery/end_stop.toml --out runs/gallery/end_stop
    jaxacc monitor configs/piston_100mm.toml --data examples/data/fleet/unit_a.csv
        --data examples/data/fleet/unit_b.csv --out runs/gallery/fleet

(through `jaxacc.apps.cli.main`, so nothing differs from the shell). The vertical case is also
run mounted horizontally (the same config with `geometry.inclination = 0`), to show the
weight's share m_p g / A of the oil pressure. The fleet's two streams (90 s of the duty-cycle
flow at 20 Hz, `jaxacc.monitor.scenarios.monitor_scenario`: unit_a healthy, unit_b losing 25 %
of its gas in 90 s) are written to examples/data/fleet/ first. The figures go to
docs/img/gallery-*.png.

    python experiments/gallery.py

Results: experiments/results/gallery.json (per case: the command, its exit code and seconds,
and the numbers the page quotes).
"""

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from common import begin, write_results

MACHINE = begin()

from jaxacc.apps import cli  # noqa: E402
from jaxacc.io import plots  # noqa: E402
from jaxacc.io.config import load  # noqa: E402
from jaxacc.monitor.scenarios import MONITOR_SENSORS, monitor_scenario  # noqa: E402
from jaxacc.studies.rig import write_csv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
GALLERY = Path("examples") / "gallery"  # relative to the repository root, as the page shows it
FLEET = Path("examples") / "data" / "fleet"
RUNS = Path("runs") / "gallery"
G = 9.80665


def _jaxacc(argv):
    """Run one command as the shell would; returns (exit code, seconds)."""
    print("$ jaxacc " + " ".join(argv), flush=True)
    t0 = time.perf_counter()
    code = cli.main(argv)
    return code, time.perf_counter() - t0


def _trajectory(folder):
    return np.genfromtxt(ROOT / folder / "trajectory.csv", delimiter=",", names=True)


def _simulate(name, config=None):
    config = config or GALLERY / f"{name}.toml"
    argv = ["simulate", str(config), "--out", str(RUNS / name)]
    code, wall = _jaxacc(argv)
    summary = json.loads((ROOT / RUNS / name / "summary.json").read_text())
    return dict(command="jaxacc " + " ".join(argv), exit_code=code, seconds=wall), summary


def pressure_step():
    run, summary = _simulate("pressure_step")
    c = _trajectory(RUNS / "pressure_step")
    fig, (ax, bx) = plots.figure(2, 1, figsize=(8, 6), sharex=True)
    for key, style in (("p_line", ":"), ("p_hyd", "--"), ("p_gas", "-")):
        ax.plot(c["t"], plots.scaled(key, c[key])[0], style, label=plots.QUANTITIES[key][0])
    ax.set_ylabel("pressure [MPa]")
    ax.legend(fontsize=8)
    bx.plot(c["t"], plots.scaled("x", c["x"])[0])
    bx.set_ylabel(plots.label("x"))
    bx.set_xlabel(plots.label("t"))
    fig.suptitle("line pressure step 5.5 -> 12 MPa at 0.5 s through the orifice")
    plots.save(fig, IMG / "gallery-pressure-step.png", dpi=90)
    i95 = int(np.argmax(c["p_gas"] >= c["p_gas"][0] + 0.95 * (c["p_gas"][-1] - c["p_gas"][0])))
    run.update(
        p_gas_end=float(c["p_gas"][-1]),
        T_gas_max=summary["T_gas_max"],
        x_end=float(c["x"][-1]),
        T_gas_end=float(c["T_gas"][-1]),
        time_to_95_percent=float(c["t"][i95] - 0.5),
        x_at_1_2_s=float(c["x"][np.argmin(np.abs(c["t"] - 1.2))]),
    )
    return run


def vertical():
    run, _ = _simulate("vertical")
    cfg = load(ROOT / GALLERY / "vertical.toml")
    text = (ROOT / GALLERY / "vertical.toml").read_text()
    flat = ROOT / RUNS / "horizontal.toml"
    flat.parent.mkdir(parents=True, exist_ok=True)
    flat.write_text(text.replace("inclination = 1.5707963267948966", "inclination = 0.0"))
    horizontal, _ = _simulate("horizontal", flat.relative_to(ROOT))
    up, flat_c = _trajectory(RUNS / "vertical"), _trajectory(RUNS / "horizontal")
    geo = cfg.params.geometry
    weight = float(geo.piston_mass) * G / float(geo.area)  # [Pa]
    dp_up, dp_flat = up["p_hyd"] - up["p_gas"], flat_c["p_hyd"] - flat_c["p_gas"]
    shift = dp_up - dp_flat
    fig, ax = plots.figure(figsize=(8, 4.5))
    ax.plot(up["t"], dp_up * 1e-3, label="vertical, gas end up")
    ax.plot(flat_c["t"], dp_flat * 1e-3, "--", label="horizontal")
    ax.plot(up["t"], shift * 1e-3, "k", lw=0.8, label="difference")
    ax.axhline(weight * 1e-3, color="k", ls=":", lw=0.8, label=f"m_p g / A = {weight:.0f} Pa")
    ax.set_ylabel("oil minus gas pressure p_hyd - p_gas [kPa]")
    ax.set_xlabel(plots.label("t"))
    ax.legend(fontsize=8)
    ax.set_title("the piston's weight in the pressure balance (friction: the rest)", fontsize=9)
    plots.save(fig, IMG / "gallery-vertical.png", dpi=90)
    run.update(
        horizontal=horizontal,
        weight_pressure=weight,
        shift_median=float(np.median(shift)),
        shift_range=[float(shift.min()), float(shift.max())],
    )
    return run


def end_stop():
    run, summary = _simulate("end_stop")
    c = _trajectory(RUNS / "end_stop")
    fig, (ax, bx) = plots.figure(2, 1, figsize=(8, 6), sharex=True)
    for key, style in (("p_line", ":"), ("p_hyd", "--"), ("p_gas", "-")):
        ax.plot(c["t"], plots.scaled(key, c[key])[0], style, label=plots.QUANTITIES[key][0])
    ax.set_ylabel("pressure [MPa]")
    ax.legend(fontsize=8)
    bx.plot(c["t"], plots.scaled("x", c["x"])[0])
    bx.axhline(0.0, color="grey", lw=0.8, label="oil-side stop (x = 0)")
    bx.set_ylabel(plots.label("x"))
    bx.set_xlabel(plots.label("t"))
    bx.legend(fontsize=8)
    fig.suptitle("line pressure drops below the precharge: the piston lands on its stop")
    plots.save(fig, IMG / "gallery-end-stop.png", dpi=90)
    hit = int(np.argmax(c["x"] <= 0.0))
    run.update(
        hit_time=float(c["t"][hit]) if c["x"][hit] <= 0 else None,
        impact_velocity=float(c["v"][max(hit - 1, 0)]),
        penetration=float(-c["x"].min()),
        stop_work=summary.get("stop_work"),
        p_gas_end=float(c["p_gas"][-1]),
        p_hyd_end=float(c["p_hyd"][-1]),
    )
    return run


def fleet():
    nominal = load(ROOT / "configs" / "piston_100mm.toml")
    sensors = dataclasses.replace(MONITOR_SENSORS, rate=20.0)
    (ROOT / FLEET).mkdir(parents=True, exist_ok=True)
    streams = {"unit_a": ("healthy", {}), "unit_b": ("leak", dict(leak_fraction=0.25))}
    truths = {}
    for name, (kind, kw) in streams.items():
        cols, truth = monitor_scenario(nominal, kind, 90.0, 0, sensors, leak_time=90.0, **kw)
        write_csv(ROOT / FLEET / f"{name}.csv", cols)
        truths[name] = truth
    argv = ["monitor", "configs/piston_100mm.toml"]
    argv += [a for n in streams for a in ("--data", str(FLEET / f"{n}.csv"))]
    argv += ["--out", str(RUNS / "fleet")]
    code, wall = _jaxacc(argv)
    fig, ax = plots.figure(figsize=(8, 4.5))
    out = {}
    threshold = None
    for name in streams:
        folder = ROOT / RUNS / "fleet" / name
        est = np.genfromtxt(folder / "estimates.csv", delimiter=",", names=True)
        alarms = json.loads((folder / "alarms.json").read_text())
        threshold = json.loads((folder / "monitor.json").read_text())["alarm_threshold"]
        v, s = est["precharge_equivalent"], est["precharge_equivalent_std"]
        lo, hi = plots.positive_band(v, s)
        (line,) = ax.plot(est["t"], v * 1e-6, label=name)
        ax.fill_between(est["t"], lo * 1e-6, hi * 1e-6, color=line.get_color(), alpha=0.25, lw=0)
        for a in alarms:
            ax.axvline(a["t"], color="r", lw=1.0)
            ax.annotate(f"{name}: {a['kind']}", (a["t"], v[0] * 1e-6), color="r", fontsize=8)
        true_p = truths[name]["precharge_equivalent"]
        below = np.nonzero(true_p < threshold)[0]
        out[name] = dict(
            alarms=[dict(kind=a["kind"], t=a["t"]) for a in alarms],
            precharge_equivalent_end=float(v[-1]),
            precharge_equivalent_std_end=float(s[-1]),
            true_precharge_equivalent_end=float(true_p[-1]),
            # when the true precharge equivalent fell below the alarm threshold (None: never)
            true_below_threshold_at=float(truths[name]["t"][below[0]]) if below.size else None,
        )
    ax.axhline(threshold * 1e-6, color="k", ls="--", lw=0.8, label="alarm threshold (95 %)")
    ax.set_ylabel(plots.label("precharge_equivalent"))
    ax.set_xlabel(plots.label("t"))
    ax.legend(fontsize=8)
    ax.set_title("two accumulators, one losing gas (bands: +-3 std, log space)", fontsize=9)
    plots.save(fig, IMG / "gallery-fleet.png", dpi=90)
    return dict(command="jaxacc " + " ".join(argv), exit_code=code, seconds=wall, streams=out)


CASES = dict(pressure_step=pressure_step, vertical=vertical, end_stop=end_stop, fleet=fleet)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=sorted(CASES), action="append")
    args = ap.parse_args(argv)
    import os

    os.chdir(ROOT)  # the commands name paths relative to the repository root, as the page
    figures = {}
    for name in args.only or CASES:
        figures[name] = CASES[name]()
        print(json.dumps(figures[name], indent=1, default=str), flush=True)
    figures["all_exit_zero"] = all(f["exit_code"] == 0 for f in figures.values())
    write_results("gallery", args, MACHINE, figures)


if __name__ == "__main__":
    main()
