"""What the extensions of docs/model.md, extensions change: BWR against span2000, with and without
the wall.

Two inputs on the 100 mm accumulator (configs/piston_100mm.toml): the paper's 0.032 Hz flow cycle
(62.5 s, two periods) and a line-pressure step 6 -> 15 MPa at t = 1 s through the orifice, held
for 60 s. Three models each: the paper's BWR gas (cv_model "ideal"), the Span et al. (2000)
reference EOS, and span2000 with the wall node of configs/piston_100mm_wall_leak.toml (steel wall,
C_w = 4900 J/K, G_a = 1.5 W/K). Writes `extensions_compare.png` (inputs side by side; gas
pressure, gas temperature and, for the walled model, the wall temperature; piston position) into
the output folder and prints
the peak gas pressure and temperature of each run, their differences from BWR, and the final gas
temperature and piston position (after the step, the fluid volume stored as the gas cools).

    python experiments/extensions_compare.py [OUT_DIR]      (default runs/extensions)

Results: experiments/results/extensions_compare.json.
"""

import argparse
import copy
import tomllib
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

import jaxacc  # noqa: E402
from jaxacc.io import config as C  # noqa: E402
from jaxacc.io import plots, report  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "configs" / "piston_100mm.toml"
EXTENDED = ROOT / "configs" / "piston_100mm_wall_leak.toml"
STEP = {"kind": "pressure_step", "initial": 6.0e6, "final": 15.0e6, "time": 1.0}
STEP_DURATION = 60.0  # [s]


def variants():
    """{label: raw config} for the two inputs x three models."""
    base = tomllib.loads(BASE.read_text())
    wall = tomllib.loads(EXTENDED.read_text())["wall"]
    out = {}
    for case in ("cycle", "step"):
        raw = copy.deepcopy(base)
        if case == "step":
            raw["input"] = dict(STEP)
            raw.pop("initial", None)  # start in balance with the line pressure
            raw["simulation"]["duration"] = STEP_DURATION
        for model in ("bwr", "span2000", "span2000 + wall"):
            r = copy.deepcopy(raw)
            r["gas"]["model"] = model.split()[0]
            if "wall" in model:
                r["wall"] = dict(wall)
            out[(case, model)] = r
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", nargs="?", default="runs/extensions", help="output folder")
    args = ap.parse_args()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    sim = eqx.filter_jit(jaxacc.simulate)
    results = {}
    for (case, model), raw in variants().items():
        cfg = C.from_dict(raw, BASE.parent)
        sol = sim(cfg.model, cfg.params, cfg.settings)
        jax.block_until_ready(sol.ts)
        if int(sol.status) != 0:
            raise SystemExit(f"{case}/{model}: {jaxacc.Status(int(sol.status)).message}")
        results[(case, model)] = report.columns(cfg.model, sol)

    print(
        f"{'input':6s} {'model':16s} {'p_gas max [MPa]':>16s} {'dp vs BWR':>10s} "
        f"{'T_gas max [K]':>14s} {'dT vs BWR':>10s} {'T_gas end [K]':>14s} {'x end [mm]':>11s}"
    )
    figures = {}
    for (case, model), c in results.items():
        ref = results[(case, "bwr")]
        p, T = c["p_gas"].max(), c["T_gas"].max()
        dp = (p / ref["p_gas"].max() - 1.0) * 100
        dT = T - ref["T_gas"].max()
        print(
            f"{case:6s} {model:16s} {p / 1e6:16.4f} {dp:+9.3f}% {T:14.3f} {dT:+9.3f}K "
            f"{c['T_gas'][-1]:14.3f} {c['x'][-1] * 1e3:11.3f}"
        )
        figures[f"{case}, {model}"] = dict(
            p_gas_max_mpa=p / 1e6,
            dp_vs_bwr_percent=dp,
            T_gas_max_k=T,
            dT_vs_bwr_k=dT,
            T_gas_end_k=c["T_gas"][-1],
            x_end_mm=c["x"][-1] * 1e3,
        )

    fig, axes = plots.figure(3, 2, figsize=(12, 9), sharex="col")
    for j, case in enumerate(("cycle", "step")):
        for (c_, model), c in results.items():
            if c_ != case:
                continue
            ls = {"bwr": "-", "span2000": "--", "span2000 + wall": ":"}[model]
            axes[0, j].plot(c["t"], c["p_gas"] / 1e6, ls=ls, label=model)
            axes[1, j].plot(c["t"], c["T_gas"] - 273.15, ls=ls, label=f"T_gas, {model}")
            axes[2, j].plot(c["t"], c["x"] * 1e3, ls=ls, label=model)
            if "T_wall" in c:
                axes[1, j].plot(c["t"], c["T_wall"] - 273.15, ls="-.", label="T_wall")
        title = "0.032 Hz flow cycle" if case == "cycle" else "line pressure step 6 -> 15 MPa"
        axes[0, j].set_title(title)
        axes[0, j].set_ylabel("gas pressure [MPa]")
        axes[1, j].set_ylabel("temperature [°C]")
        axes[2, j].set_ylabel("piston position [mm]")
        axes[2, j].set_xlabel("t [s]")
        axes[0, j].legend()
        axes[1, j].legend(fontsize=8)
    fig.suptitle("100 mm accumulator: BWR vs span2000, with and without the wall node")
    path = plots.save(fig, out_dir / "extensions_compare.png", dpi=110)
    print(f"wrote {path}")
    write_results("extensions_compare", args, MACHINE, figures)


if __name__ == "__main__":
    main()
