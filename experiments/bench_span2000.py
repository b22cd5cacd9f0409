"""Cost of a simulation with the span2000 equation of state against BWR.

One config (default configs/piston_100mm.toml: 62.5 s of the 0.032 Hz cycle), solved in the same
process with `gas.model = "bwr"` and `"span2000"`. Each model is compiled and run once first
(compile time reported apart), then solved `--repeats` times; prints the machine, the solver steps
and the min and median wall time per solve, and the span2000 / BWR ratio.

    python experiments/bench_span2000.py [--config FILE] [--repeats N]

Results: experiments/results/bench_span2000.json.
"""

import argparse
import statistics
import time
import tomllib
from pathlib import Path

from common import begin, write_results

MACHINE = begin()

import equinox as eqx  # noqa: E402
import jax  # noqa: E402

import jaxacc  # noqa: E402
from jaxacc.io import config as C  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def timed(f, *args):
    t0 = time.perf_counter()
    out = f(*args)
    jax.block_until_ready(out.ts)
    return time.perf_counter() - t0, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "piston_100mm.toml"))
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    path = Path(args.config)
    raw = tomllib.loads(path.read_text())
    figures = {}
    print(f"config: {path}, duration {raw['simulation']['duration']} s, repeats {args.repeats}")
    sim = eqx.filter_jit(jaxacc.simulate)
    medians, minima = {}, {}
    for model in ("bwr", "span2000"):
        raw["gas"]["model"] = model
        cfg = C.from_dict(raw, path.parent)
        first, sol = timed(sim, cfg.model, cfg.params, cfg.settings)
        times = [timed(sim, cfg.model, cfg.params, cfg.settings)[0] for _ in range(args.repeats)]
        medians[model] = statistics.median(times)
        minima[model] = min(times)
        figures[model] = dict(
            compile_and_first_s=first,
            steps=int(sol.steps),
            rejected_steps=int(sol.rejected_steps),
            min_ms=min(times) * 1e3,
            median_ms=medians[model] * 1e3,
            median_us_per_step=medians[model] / int(sol.steps) * 1e6,
        )
        print(
            f"{model:9s} compile+first {first:7.2f} s | steps {int(sol.steps):5d} "
            f"rejected {int(sol.rejected_steps):4d} | per solve min {min(times) * 1e3:8.1f} ms "
            f"median {medians[model] * 1e3:8.1f} ms | per step "
            f"{medians[model] / int(sol.steps) * 1e6:6.1f} us"
        )
    print(
        f"span2000 / bwr: min {minima['span2000'] / minima['bwr']:.2f}, "
        f"median {medians['span2000'] / medians['bwr']:.2f}"
    )
    figures["ratio_min"] = minima["span2000"] / minima["bwr"]
    figures["ratio_median"] = medians["span2000"] / medians["bwr"]
    write_results("bench_span2000", args, MACHINE, figures)


if __name__ == "__main__":
    main()
