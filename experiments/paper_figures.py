"""The paper's Figures 6-9, simulated from the shipped configs (0.032 Hz sinusoidal flow).

Fig. 6: gas pressure and Fig. 7: fluid pressure of the 100 mm accumulator; Fig. 8: piston
position of the 140 mm one; Fig. 9: pV chart of the 60 mm one. The paper's curves are
measurements of its rigs; ours use the illustrative parameters of `configs/` (the paper does not
publish its values), so the shapes, not the numbers, are what compares.

    python experiments/paper_figures.py [OUT_DIR]        (default runs/paper_figures)

Results: experiments/results/paper_figures.json (steps and extremes of each run).
"""

import sys
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import equinox as eqx  # noqa: E402

import jaxacc  # noqa: E402
from jaxacc.io import plots  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def run(name):
    cfg = jaxacc.load_config(ROOT / "configs" / f"{name}.toml")
    sol = eqx.filter_jit(jaxacc.simulate)(cfg.model, cfg.params, cfg.settings)
    if int(sol.status) != 0:
        raise SystemExit(f"{name}: {jaxacc.Status(int(sol.status)).message}")
    return cfg, sol


def main(out=ROOT / "runs" / "paper_figures"):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _, s100 = run("piston_100mm")
    _, s140 = run("piston_140mm")
    _, s060 = run("piston_060mm")

    fig, axes = plots.figure(2, 2, figsize=(12, 8))
    ax = axes[0, 0]
    ax.plot(s100.ts, s100.outputs["p_gas"] / 1e6)
    ax.set(title="Fig. 6: gas pressure, 100 mm", xlabel="t [s]", ylabel="p_gas [MPa]")
    ax = axes[0, 1]
    ax.plot(s100.ts, s100.states["p_hyd"] / 1e6, color="C1")
    ax.set(title="Fig. 7: fluid pressure, 100 mm", xlabel="t [s]", ylabel="p_hyd [MPa]")
    ax = axes[1, 0]
    ax.plot(s140.ts, s140.states["x"] * 1e3, color="C2")
    ax.set(title="Fig. 8: piston position, 140 mm", xlabel="t [s]", ylabel="x [mm]")
    ax = axes[1, 1]
    ax.plot(s060.outputs["V_gas"] * 1e3, s060.outputs["p_gas"] / 1e6, color="C3")
    ax.set(title="Fig. 9: pV chart, 60 mm", xlabel="V_gas [L]", ylabel="p_gas [MPa]")
    for a in axes.flat:
        a.grid(alpha=0.3)
    fig.suptitle("Simulated counterparts of the paper's Figures 6-9 (illustrative parameters)")
    path = plots.save(fig, out / "paper_figures_6_9.png", dpi=110)
    print(f"wrote {path}")
    figures = {
        name: dict(
            steps=int(s.steps),
            p_gas_max_mpa=float(s.outputs["p_gas"].max()) / 1e6,
            p_gas_min_mpa=float(s.outputs["p_gas"].min()) / 1e6,
            x_max_mm=float(s.states["x"].max()) * 1e3,
        )
        for name, s in (("piston_100mm", s100), ("piston_140mm", s140), ("piston_060mm", s060))
    }
    write_results("paper_figures", dict(out=str(out)), MACHINE, figures)


if __name__ == "__main__":
    main(*sys.argv[1:2])
