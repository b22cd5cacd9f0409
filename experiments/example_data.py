"""The example data shipped in `examples/data/` (docs/measurement-csv.md), so that `fit` and
`monitor` can be tried with one command each.

- `rig_sine.csv`, `rig_valve.csv`: the `80mm_4` identification case of `fitting.cases.CASES`
  on the virtual rig (`jaxacc.studies.rig`): configs/piston_080mm.toml with the case's true
  friction and tau, a 0.032 Hz flow sine over 50 s and a 6 -> 13 MPa valve opening over 40 s,
  10 kPa / 20 um sensors at 100 Hz, seed 0. `examples/start_080mm.toml` is the config with the
  case's starting values (the fit's start).
- `monitor_leak.csv`: a monitoring stream of configs/piston_100mm.toml (`jaxacc.monitor.
  scenarios.monitor_scenario`, kind "leak"): 10 % of the gas lost in 240 s, the duty-cycle
  flow, p_hyd and x at 20 Hz, seed 0.

    python experiments/example_data.py
"""

import argparse
import dataclasses

from common import ROOT, begin, write_results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "examples" / "data"))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    machine = begin()

    from pathlib import Path

    import numpy as np

    from fitting import cases
    from jaxacc.io.config import load
    from jaxacc.io.toml_text import dumps_toml
    from jaxacc.monitor.scenarios import MONITOR_SENSORS, monitor_scenario
    from jaxacc.studies import rig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    case = cases.CASES["80mm_4"]
    cfg = load(ROOT / "configs" / case.config)
    written = {}
    for (name, cols), file in zip(
        cases.case_columns(cfg, case, args.seed), ("rig_sine.csv", "rig_valve.csv"), strict=True
    ):
        written[file] = dict(rows=len(cols["t"]), columns=list(cols), run=name)
        rig.write_csv(out / file, cols)
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in cfg.raw.items()}
    for key, value in case.start.items():
        table, name = key.split(".")
        raw[table][name] = float(value)
    header = (
        "# configs/piston_080mm.toml with the starting values of the 80mm_4 identification case\n"
        "# (written by experiments/example_data.py): fit it to examples/data/rig_*.csv.\n"
    )
    (out.parent / "start_080mm.toml").write_text(header + dumps_toml(raw))
    nominal = load(ROOT / "configs" / "piston_100mm.toml")
    sensors = dataclasses.replace(MONITOR_SENSORS, rate=20.0)
    cols, truth = monitor_scenario(
        nominal, "leak", 240.0, args.seed, sensors, leak_fraction=0.10, leak_time=240.0
    )
    rig.write_csv(out / "monitor_leak.csv", cols)
    written["monitor_leak.csv"] = dict(
        rows=len(cols["t"]),
        columns=list(cols),
        precharge_equivalent_start=float(truth["precharge_equivalent"][0]),
        precharge_equivalent_end=float(truth["precharge_equivalent"][-1]),
    )
    figures = dict(files=written, truth_80mm_4=case.truth, start_80mm_4=case.start)
    write_results("example_data", args, machine, figures)
    print(np.round(figures["files"]["monitor_leak.csv"]["precharge_equivalent_end"]))


if __name__ == "__main__":
    main()
