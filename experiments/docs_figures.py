"""The figures and result tables of the documentation site, made by the commands the pages show.

Runs, exactly as `docs/getting-started.md`, `docs/simulate.md`, `docs/sweep.md` and
`docs/montecarlo.md` print them (through `jaxacc.apps.cli.main`, so nothing differs from the shell):

    jaxacc simulate configs/piston_100mm.toml --out runs/docs/piston_100mm
    jaxacc simulate configs/piston_100mm_wall_leak.toml --out runs/docs/piston_100mm_wall_leak
    jaxacc sweep configs/piston_100mm.toml --set geometry.piston_diameter=0.08,0.1,0.125
        --set gas.precharge_pressure=4e6,5e6 --out runs/docs/sweep
    jaxacc montecarlo configs/piston_100mm.toml --samples 128 --seed 1 --out runs/docs/montecarlo

then copies the PNGs the pages show to `docs/img/` and writes small Markdown tables of the
results to `docs/snippets/` (pulled into the pages by `pymdownx.snippets`), so every figure and
number on those pages comes from a run and changes with the code. Measured: 956 s from a cold
compilation cache on two cores shared with other jobs (load average ~11; simulate 136 + 193 s,
sweep 216 s, montecarlo 406 s), mostly compilation. `--only simulate|sweep|montecarlo` runs one
part; `--reuse` keeps the outputs of an earlier run and only copies figures and remakes tables.

    python experiments/docs_figures.py [--only PART] [--reuse]

Results: experiments/results/docs_figures.json (the commands with their seconds and exit codes,
the files written; the numbers themselves are in docs/snippets/).
"""

import argparse
import csv
import json
import shutil
import sys
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

ROOT = Path(__file__).resolve().parents[1]
IMG = ROOT / "docs" / "img"
SNIPPETS = ROOT / "docs" / "snippets"
RUNS = Path("runs") / "docs"  # relative to the repository root, as the pages show it
RECORD = dict(commands=[], written=[])  # what this run did, for the results file

SIMULATE = {
    "piston_100mm": "configs/piston_100mm.toml",
    "piston_100mm_wall_leak": "configs/piston_100mm_wall_leak.toml",
}
SWEEP = [
    "sweep",
    "configs/piston_100mm.toml",
    "--set",
    "geometry.piston_diameter=0.08,0.1,0.125",
    "--set",
    "gas.precharge_pressure=4e6,5e6",
    "--out",
    str(RUNS / "sweep"),
]
SWEEP_FIGURES = ("p_gas_max", "stroke_fraction", "energy_stored", "cycle_efficiency")
MONTECARLO = [
    "montecarlo",
    "configs/piston_100mm.toml",
    "--samples",
    "128",
    "--seed",
    "1",
    "--out",
    str(RUNS / "montecarlo"),
]


REUSE = False  # --reuse: keep the outputs of an earlier run, only copy figures and remake tables


def _jaxacc(argv):
    """`jaxacc ARGV` in this process; stops the script on a non-zero exit."""
    from jaxacc.apps import cli

    out = Path(argv[argv.index("--out") + 1])
    if REUSE and out.is_dir():
        print(f"$ jaxacc {' '.join(argv)}  (reused {out})", flush=True)
        return
    print("$ jaxacc " + " ".join(argv), flush=True)
    start = time.perf_counter()
    rc = cli.main(argv)
    seconds = time.perf_counter() - start
    print(f"  ({seconds:.1f} s, exit {rc})", flush=True)
    RECORD["commands"].append(dict(command="jaxacc " + " ".join(argv), seconds=seconds, exit=rc))
    if rc != 0:
        sys.exit(f"docs_figures: `jaxacc {' '.join(argv)}` exited {rc}")


def _copy(src, name):
    IMG.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, IMG / name)
    print(f"  -> docs/img/{name}")
    RECORD["written"].append(f"docs/img/{name}")


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _write_snippet(name, text):
    SNIPPETS.mkdir(parents=True, exist_ok=True)
    (SNIPPETS / name).write_text(text)
    print(f"  -> docs/snippets/{name}")
    RECORD["written"].append(f"docs/snippets/{name}")


def _num(cell, fmt):
    """A CSV number formatted, or a dash for an empty cell (a value the run could not give)."""
    return format(float(cell), fmt) if cell else "—"


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def simulate():
    for stem, config in SIMULATE.items():
        out = RUNS / stem
        _jaxacc(["simulate", config, "--out", str(out)])
        for png in ("timeseries", "pv_chart", "friction"):
            _copy(out / f"{png}.png", f"{stem}_{png}.png")
        s = json.loads((out / "summary.json").read_text())
        rows = [
            (
                "p_gas_min .. p_gas_max",
                f"{s['p_gas_min'] / 1e6:.3f} .. {s['p_gas_max'] / 1e6:.3f} MPa",
            ),
            (
                "p_hyd_min .. p_hyd_max",
                f"{s['p_hyd_min'] / 1e6:.3f} .. {s['p_hyd_max'] / 1e6:.3f} MPa",
            ),
            ("T_gas_min .. T_gas_max", f"{s['T_gas_min']:.2f} .. {s['T_gas_max']:.2f} K"),
            ("x_min .. x_max", f"{s['x_min'] * 1e3:.2f} .. {s['x_max'] * 1e3:.2f} mm"),
            ("energy_in", f"{s['energy_in']:.2f} J"),
            ("heat_out", f"{s['heat_out']:.2f} J"),
            ("friction_work", f"{s['friction_work']:.2f} J"),
            ("energy_balance_residual", f"{s['energy_balance_residual']:.2e} J"),
            ("steps (rejected)", f"{s['steps']} ({s['rejected_steps']})"),
            ("status", s["status"]),
        ]
        for key in ("wall_heat_out", "gas_lost"):
            if key in s:
                unit = "kg" if key == "gas_lost" else "J"
                rows.append((key, f"{s[key]:.3g} {unit}"))
        _write_snippet(f"{stem}_summary.md", _table(("summary.json", "value"), rows))
        head = (out / "trajectory.csv").read_text().splitlines()[:4]
        _write_snippet(f"{stem}_trajectory_head.txt", "\n".join(head) + "\n")


def sweep():
    _jaxacc(SWEEP)
    out = RUNS / "sweep"
    for name in SWEEP_FIGURES:
        _copy(out / f"sweep_{name}.png", f"sweep_{name}.png")
    rows = []
    for r in _read_csv(out / "sweep.csv"):
        rows.append(
            (
                f"{float(r['geometry.piston_diameter']) * 1e3:g} mm",
                f"{float(r['gas.precharge_pressure']) / 1e6:g} MPa",
                f"{float(r['p_gas_max']) / 1e6:.3f}",
                f"{float(r['stroke_fraction']):.3f}",
                f"{float(r['energy_stored']) / 1e3:.2f}",
                f"{float(r['friction_loss_per_cycle']):.1f}",
                f"{float(r['heat_loss_per_cycle']):.1f}",
                f"{float(r['cycle_efficiency']):.4f}",
            )
        )
    header = (
        "D",
        "precharge",
        "p_gas_max [MPa]",
        "stroke fraction",
        "energy stored [kJ]",
        "friction / cycle [J]",
        "heat / cycle [J]",
        "efficiency",
    )
    n = sum(r["cause"] == "ok" for r in _read_csv(out / "sweep.csv"))
    text = f"{n} of {len(rows)} cases ok.\n\n" + _table(header, rows)
    _write_snippet("sweep_table.md", text)


def montecarlo():
    _jaxacc(MONTECARLO)
    out = RUNS / "montecarlo"
    for name in ("bands", "metrics"):
        _copy(out / f"{name}.png", f"montecarlo_{name}.png")
    samples = _read_csv(out / "samples.csv")
    ok = [r for r in samples if r["cause"] == "ok"]
    rows = []
    for r in _read_csv(out / "sensitivity.csv"):
        if r["metric"] in ("p_gas_max", "T_gas_max", "cycle_efficiency"):
            rows.append(
                (
                    r["metric"],
                    r["key"],
                    _num(r["nominal"], ".4g"),
                    _num(r["derivative"], ".4g") if not r["cause"] else r["cause"],
                    _num(r["elasticity"], ".3f"),
                    _num(r["spearman"], ".3f"),
                )
            )
    header = ("metric", "key", "nominal", "d metric / d key", "elasticity", "Spearman")
    text = f"{len(ok)} of {len(samples)} samples ok.\n\n" + _table(header, rows)
    _write_snippet("montecarlo_sensitivity.md", text)
    bands = _read_csv(out / "bands.csv")
    picks = [b for b in bands if float(b["t"]) in (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 62.5)]
    brow = [
        (
            b["t"],
            f"{float(b['p_gas_q05']) / 1e6:.3f}",
            f"{float(b['p_gas_q50']) / 1e6:.3f}",
            f"{float(b['p_gas_q95']) / 1e6:.3f}",
            f"{float(b['T_gas_q05']):.2f}",
            f"{float(b['T_gas_q50']):.2f}",
            f"{float(b['T_gas_q95']):.2f}",
        )
        for b in picks
    ]
    header = ("t [s]", "p_gas 5 %", "50 %", "95 % [MPa]", "T_gas 5 %", "50 %", "95 % [K]")
    _write_snippet("montecarlo_bands.md", _table(header, brow))


PARTS = dict(simulate=simulate, sweep=sweep, montecarlo=montecarlo)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=tuple(PARTS), action="append")
    ap.add_argument(
        "--reuse", action="store_true", help="keep existing runs/docs/* outputs (no new runs)"
    )
    args = ap.parse_args()
    global REUSE
    REUSE = args.reuse
    import os

    os.chdir(ROOT)
    start = time.perf_counter()
    for name in args.only or PARTS:
        PARTS[name]()
    total = time.perf_counter() - start
    print(f"done in {total:.0f} s")
    write_results("docs_figures", args, MACHINE, dict(seconds=total, **RECORD))


if __name__ == "__main__":
    main()
