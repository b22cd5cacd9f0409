"""Example fit.png of a deliberate misfit, for docs/fit-diagnostics.md.

Virtual-rig data of the 100 mm accumulator (BWR gas, the truth of tests/test_fit_diagnostics.py:
F_C 150 N, F_S 200 N, F_v 400 N s/m, tau 2 s; a 0.5 Hz flow sine over 2 s and a 1 MPa
line-pressure step over 4 s, 250 Hz, the rig's sensor noise) fitted with `gas.model = "ideal"`
from a start 3-5 % off: the ideal gas cannot reproduce the pressure level, the fit reports a
reduced chi-square far above 1.5, non-white residuals and the warnings, and fit.png shows the
structured residuals. `--good` fits the right (BWR) model instead, for comparison.

    python experiments/fit_diagnostics_example.py [--good] [--out runs/fit_example] [--resume]

(the misfit's Levenberg-Marquardt run creeps: 14 iterations, the default, stop it well before
convergence at a loss that no longer changes the picture).

Writes docs/img/fit-misfit.png (or docs/img/fit-good.png), prints the report's numbers and
records them in experiments/results/fit_diagnostics_example.json (fit_diagnostics_good.json with
`--good`).
"""

import argparse
import shutil
import time
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

ROOT = Path(__file__).resolve().parents[1]
TRUTH = {
    "friction.coulomb": 150.0,
    "friction.static": 200.0,
    "friction.viscous": 400.0,
    "gas.thermal_time_constant": 2.0,
}
START = {
    "friction.coulomb": 145.0,
    "friction.static": 206.0,
    "friction.viscous": 380.0,
    "gas.thermal_time_constant": 2.1,
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--good", action="store_true", help="fit the right (BWR) gas model")
    ap.add_argument("--out", default="runs/fit_example")
    ap.add_argument("--iterations", type=int, default=14, help="Levenberg-Marquardt iterations")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/fit/checkpoint.json")
    args = ap.parse_args(argv)

    import dataclasses

    import jaxacc
    from fitting.report import dumps_toml, fitted_config, run_fit
    from jaxacc.physics import parameters as P
    from jaxacc.studies import rig

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = jaxacc.load_config(ROOT / "configs" / "piston_100mm.toml")
    truth = dataclasses.replace(cfg, params=P.set_many(cfg.params, TRUTH))
    paths = []
    for run, duration in {"sine": 2.0, "step": 4.0}.items():
        cols = rig.add_noise(rig.truth(truth, run, duration, frequency=0.5), run, seed=0)
        paths.append(rig.write_csv(out / f"{run}.csv", cols))
    raw = fitted_config(cfg, START)
    if not args.good:
        raw["gas"]["model"] = "ideal"
    config = out / "start.toml"
    config.write_text(dumps_toml(raw))
    start = time.perf_counter()
    rep, written = run_fit(
        config,
        paths,
        [",".join(START)],
        out=out / "fit",
        resume=args.resume,
        iterations=args.iterations,
        progress=False,
    )
    wall = time.perf_counter() - start
    name = "fit-good.png" if args.good else "fit-misfit.png"
    img = ROOT / "docs" / "img" / name
    img.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(written[2], img)
    print(f"gas model fitted: {'bwr' if args.good else 'ideal'} (data: bwr), {wall:.0f} s")
    print(f"reduced chi-square {rep['reduced_chi_square']:.4g}, {rep['iterations']} iterations")
    print(f"loss history: {', '.join(f'{x:.4g}' for x in rep['loss_history'])}")
    for f, chans in rep["chi_square"].items():
        print(f"  {Path(f).name}: " + ", ".join(f"{c} {v:.3g}" for c, v in chans.items()))
    for k, v in rep["parameters"].items():
        print(f"  {k} = {v['value']:.6g} +- {v['std']:.3g} (truth {TRUTH[k]:g})")
    for w in rep["warnings"]:
        print(f"  warning: {w}")
    print(f"wrote {img}")
    keep = ("reduced_chi_square", "iterations", "loss_history", "chi_square", "parameters")
    figures = dict(
        seconds=wall, gas_model="bwr" if args.good else "ideal", **{k: rep[k] for k in keep}
    )
    figures["warnings"] = rep["warnings"]
    name = "fit_diagnostics_good" if args.good else "fit_diagnostics_example"
    write_results(name, args, MACHINE, figures)


if __name__ == "__main__":
    main()
