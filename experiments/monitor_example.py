"""The monitor example of docs/measurement-csv.md, run as the page shows it, against its truth.

    jaxacc monitor configs/piston_100mm.toml --data examples/data/monitor_leak.csv
        --out runs/monitor_example

then rebuilds the stream's true trajectory (`jaxacc.monitor.scenarios.monitor_scenario`, the
call of experiments/example_data.py: leak, 240 s, seed 0, 20 Hz, 10 % in 240 s) and compares the
estimated gas temperature with the true one. Why the run ends with the gas at ~259 K at 293 K
ambient: t = 240 s is 2 s after the 8 s discharge of the 12th duty cycle; the gas expands nearly
adiabatically (tau = 10 s) and has had 2 s to warm back up.

    python experiments/monitor_example.py

Results: experiments/results/monitor_example.json.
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
from jaxacc.io.config import load  # noqa: E402
from jaxacc.monitor.scenarios import MONITOR_SENSORS, monitor_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/monitor_example")
    args = ap.parse_args(argv)
    data = ROOT / "examples" / "data" / "monitor_leak.csv"
    t0 = time.perf_counter()
    cfg_path = ROOT / "configs" / "piston_100mm.toml"
    code = cli.main(["monitor", str(cfg_path), "--data", str(data), "--out", args.out])
    wall = time.perf_counter() - t0
    out = Path(args.out)
    summary = json.loads((out / "monitor.json").read_text())
    alarms = json.loads((out / "alarms.json").read_text())
    est = np.genfromtxt(out / "estimates.csv", delimiter=",", names=True)
    nominal = load(cfg_path)
    sensors = dataclasses.replace(MONITOR_SENSORS, rate=20.0)
    _, truth = monitor_scenario(
        nominal, "leak", 240.0, 0, sensors, leak_fraction=0.10, leak_time=240.0
    )
    t, temp = truth["t"], truth["T_gas"]
    last = t >= 220.0
    err = np.abs(est["T_gas"] - temp)[t > 20.0]
    at = {f"{s:g}": float(temp[np.argmin(np.abs(t - s))]) for s in (228.0, 230.0, 238.0, 240.0)}
    figures = dict(
        exit_code=code,
        wall_time=wall,
        final_precharge_equivalent=summary["final"]["precharge_equivalent"],
        final_precharge_equivalent_std=summary["final"]["precharge_equivalent_std"],
        true_precharge_equivalent_end=float(truth["precharge_equivalent"][-1]),
        alarms=[dict(kind=a["kind"], t=a["t"]) for a in alarms],
        ambient_temperature=float(nominal.params.ambient.temperature),
        thermal_time_constant=float(nominal.params.gas.thermal_time_constant),
        T_gas_estimate_end=float(est["T_gas"][-1]),
        T_gas_estimate_std_end=float(est["T_gas_std"][-1]),
        T_gas_true_end=float(temp[-1]),
        T_gas_true_at=at,
        T_gas_true_last_cycle_range=[float(temp[last].min()), float(temp[last].max())],
        T_gas_abs_error_after_20s=dict(max=float(err.max()), median=float(np.median(err))),
    )
    write_results("monitor_example", args, MACHINE, figures)
    print(json.dumps(figures, indent=1))


if __name__ == "__main__":
    main()
