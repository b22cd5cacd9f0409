"""What `jaxacc fit` writes (SPEC section 4): fitted.toml, report.json, fit.png; and `run_fit`,
the whole command (load, fit, uncertainty, write) that `jaxacc.cli` delegates to.

`fitted.toml` is the input config with the fitted values in place, written by `dumps_toml`, a
small TOML writer for the shape of a jaxacc config (tables of scalars, and the inline tables of
`[uncertainty]`); the standard library reads TOML but does not write it.
"""

import json
import math
import re
from pathlib import Path

import numpy as np

from jaxacc.report import write_json

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k):
    return k if _BARE.match(k) else json.dumps(k)


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError("TOML config values must be finite")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(raw):
    """TOML text of a config dict: top-level scalars first, then one `[table]` per dict of
    scalars (dict values inside a table become inline tables)."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for name, table in raw.items():
        if isinstance(table, dict):
            if lines:
                lines.append("")
            lines.append(f"[{_key(name)}]")
            lines += [f"{_key(k)} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def fitted_config(cfg, values):
    """`cfg.raw` with `{dotted key: value}` in place; a relative `input.path` is made absolute
    (the fitted file lives elsewhere)."""
    raw = {k: (dict(v) if isinstance(v, dict) else v) for k, v in cfg.raw.items()}
    for key, value in values.items():
        table, name = key.split(".")
        raw.setdefault(table, {})[name] = float(value)
    inp = raw.get("input", {})
    if isinstance(inp.get("path"), str) and cfg.path is not None:
        inp["path"] = str((Path(cfg.path).parent / inp["path"]).resolve())
    return raw


def report_dict(free, result, std, corr, warnings_):
    return {
        "parameters": {
            k: {"initial": free.initial[k], "value": float(result["values"][k]), "std": float(s)}
            for k, s in zip(free.keys, std, strict=True)
        },
        "loss": float(result["loss"]),
        "iterations": int(result["iterations"]),
        "converged": bool(result["converged"]),
        "correlation": {"keys": free.keys, "matrix": np.round(np.asarray(corr), 6).tolist()},
        "warnings": list(warnings_),
        "loss_history": [float(x) for x in result["history"]],
    }


def plot_fit(path, problem, u, history):
    """fit.png: measured (dots) against fitted (line) per experiment and channel, and the loss
    history."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sims = problem.simulated(u)
    panels = [(e, c) for e in problem.experiments for c in e.channels]
    fig, axes = plt.subplots(len(panels) + 1, 1, figsize=(9, 2.2 * (len(panels) + 1)))
    axes = np.atleast_1d(axes)
    unit = {"x": ("mm", 1e3), "p_gas": ("MPa", 1e-6), "p_hyd": ("MPa", 1e-6)}
    for ax, (e, c) in zip(axes[:-1], panels, strict=True):
        name, f = unit[c]
        i = problem.experiments.index(e)
        ax.plot(e.t, e.data[c] * f, ".", ms=1.5, color="grey", label="measured")
        ax.plot(e.t, sims[i][c] * f, "-", lw=1.0, color="C0", label="fitted")
        ax.set_ylabel(f"{c} [{name}]")
        ax.set_title(Path(e.name).name, fontsize=8)
        ax.legend(fontsize=7, loc="best")
    axes[-2].set_xlabel("t [s]")
    axes[-1].semilogy(np.arange(1, len(history) + 1), history, "o-")
    axes[-1].set_xlabel("iteration")
    axes[-1].set_ylabel("loss")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def run_fit(
    config,
    data,
    free,
    out=None,
    resume=False,
    iterations=30,
    adam_steps=0,
    progress=True,
    starts=16,
):
    """The `jaxacc fit` command; returns the report dict and the paths written."""
    import sys
    import warnings

    from jaxacc.config import load

    from .data import load_experiment
    from .loss import Problem
    from .multistart import fit_global
    from .uncertainty import IdentifiabilityWarning, check_correlations, covariance

    cfg = load(config)
    keys = [k.strip() for k in ",".join(free).split(",") if k.strip()]
    experiments = [load_experiment(cfg, p) for p in data]
    problem = Problem(experiments, keys)
    out = Path(out or Path("runs") / f"fit_{Path(config).stem}")
    out.mkdir(parents=True, exist_ok=True)
    result = fit_global(  # fitting.multistart; starts=0 or resume: the local fit alone
        problem,
        starts=starts,
        iterations=iterations,
        adam_steps=adam_steps,
        out_dir=out,
        resume=resume,
        progress=progress,
        log=lambda m: print(f"jaxacc: {m}", file=sys.stderr),
    )
    _, std, corr, problems = covariance(result["J"], result["r"], problem.dx_du(result["u"]))
    n = len(problem.free)  # marginal over the nuisance initial positions
    std, corr = std[:n], corr[:n, :n]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", IdentifiabilityWarning)
        msgs = check_correlations(problem.free.keys, corr, problems)
    for w in caught:
        print(f"jaxacc: warning: {w.message}")
    rep = report_dict(problem.free, result, std, corr, msgs)
    paths = [out / "fitted.toml", out / "report.json", out / "fit.png"]
    paths[0].write_text(dumps_toml(fitted_config(cfg, result["values"])))
    write_json(paths[1], _finite_or_null(rep))
    plot_fit(paths[2], problem, result["u"], result["history"])
    return rep, paths


def _finite_or_null(obj):
    """`obj` with every non-finite float replaced by None (valid JSON: an undetermined
    parameter's std is written as null)."""
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
