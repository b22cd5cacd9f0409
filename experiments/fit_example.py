"""The identification example of the README and docs/fit.md, run as a user runs it.

Writes the virtual-rig measurements of the `80mm_4` case of `fitting.cases.CASES` (80 mm, a 0.032 Hz
flow sine over 50 s and a 6 -> 13 MPa valve opening; 10 kPa / 20 um sensors at 100 Hz, seed 0)
as measurement CSVs, and a config with the case's starting values (F_C -50 %, F_S +60 %, F_v
-50 %, tau +100 % of the truth), then calls `jaxacc fit` on them. Copies fit.png to
`docs/img/fit-80mm.png` and the report to `docs/snippets/fit-80mm-report.json`, and prints the
recovered values against the truth.

    python experiments/fit_example.py [--out runs/fit_example]

Results: experiments/results/fit_example.json (the report's figures, the wall time).
"""

import argparse
import json
import shutil
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

from fitting import cases  # noqa: E402
from fitting.report import dumps_toml, fitted_config  # noqa: E402
from jaxacc.apps import cli  # noqa: E402
from jaxacc.io.config import load  # noqa: E402
from jaxacc.studies import rig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CASE = "80mm_4"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "runs" / "fit_example"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    case = cases.CASES[CASE]
    cfg = load(ROOT / "configs" / case.config)
    data = [
        rig.write_csv(out / f"{name}.csv", cols) for name, cols in cases.case_columns(cfg, case)
    ]
    start = out / "start.toml"
    start.write_text(dumps_toml(fitted_config(cfg, case.start)))
    t0 = time.perf_counter()
    argv = ["fit", str(start), *(f"--data={p}" for p in data), "--free", ",".join(case.start)]
    code = cli.main([*argv, "--out", str(out / "fit")])
    wall = time.perf_counter() - t0
    print(f"jaxacc fit: exit {code}, {wall:.1f} s wall")
    rep = json.loads((out / "fit" / "report.json").read_text())
    for key, truth in case.truth.items():
        p = rep["parameters"][key]
        err = p["value"] / truth - 1
        within = abs(p["value"] - truth) / p["std"] if p["std"] else float("nan")
        print(
            f"{key}: truth {truth:g}, start {p['initial']:g}, fitted {p['value']:.6g} "
            f"({err:+.2%}), std {p['std']:.3g} ({within:.1f} std from the truth)"
        )
    print(f"reduced chi-square {rep['reduced_chi_square']:.4f}, warnings {rep['warnings']}")
    (ROOT / "docs" / "img").mkdir(parents=True, exist_ok=True)
    shutil.copy(out / "fit" / "fit.png", ROOT / "docs" / "img" / "fit-80mm.png")
    short = {k: rep[k] for k in ("parameters", "loss", "reduced_chi_square", "iterations")}
    short.update(chi_square=rep["chi_square"], warnings=rep["warnings"])
    short["minima"] = rep.get("minima")
    snippet = ROOT / "docs" / "snippets" / "fit-80mm-report.json"
    snippet.parent.mkdir(parents=True, exist_ok=True)
    snippet.write_text(json.dumps(short, indent=2) + "\n")
    print(f"wrote {snippet} and docs/img/fit-80mm.png")
    write_results("fit_example", args, MACHINE, dict(exit=code, seconds=wall, **short))
    return code


if __name__ == "__main__":
    raise SystemExit(main())
