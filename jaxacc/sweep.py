"""`jaxacc sweep`: the design metrics over a cartesian product of parameter values.

`--set KEY=V1,V2,...` (repeatable) names any numeric dotted key (`geometry.piston_diameter`,
`gas.precharge_pressure`, `input.amplitude`, ...). Writes into DIR (SPEC section 4):

- `sweep.csv`: one row per case, the swept keys, then the metrics of `metrics` (definitions
  there), `steps`, `status` (code of `solve.Status`) and `cause` ("ok" or why it failed); a
  failed case's metric cells are empty, never NaN.

Validation (docs/errors.md): a `--set` value outside its key's schema bounds is a typo and a
one-line error, as in a config file. A case whose combination of values breaks a rule between
keys (`config.RULES`, e.g. a dead volume larger than the gas volume) is not simulated: status
`invalid` (6), cause "invalid: <the rule's message>", excluded from the plots. When every case is
invalid the sweep is a one-line error and writes nothing.
- `sweep_<metric>.png`: each metric against each swept key (one line per combination of the
  other keys).
"""

import csv
import math
from pathlib import Path

import numpy as np

from . import metrics as M
from .batch import TRACKED, Batch, cartesian
from .config import bound_errors
from .errors import ConfigError
from .solve import Status


def parse_sets(items, cfg):
    """`["KEY=V1,V2", ...]` -> `{key: [floats]}` for the config `cfg`; a bad item (or a key that
    has no effect in `cfg`) is a one-line ConfigError naming the key."""
    out = {}
    for item in items:
        key, sep, vals = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected KEY=V1,V2,...")
        cfg.require_active(key, "--set")
        try:
            values = [float(v) for v in vals.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(
                f"--set {key}: {vals!r} is not a comma-separated list of numbers"
            ) from None
        if not values:
            raise ConfigError(f"--set {key}: no values given")
        if not all(math.isfinite(v) for v in values):
            raise ConfigError(f"--set {key}: values must be finite")
        if key in out:
            raise ConfigError(f"--set {key}: given twice")
        out[key] = values
    if not out:
        raise ConfigError("sweep: give at least one --set KEY=V1,V2,...")
    return out


def _check_bounds(keys, rows):
    for reason in bound_errors(keys, rows):
        if reason:
            raise ConfigError("--set " + reason)


def run(cfg, values, out="runs/sweep", chunk=64, block=8, progress=True, plots=True):
    """Simulate the cartesian product of `values` (`{key: [v, ...]}`), write the files; returns
    `{written, n_ok, n_failed, result}`."""
    keys, rows = cartesian(values)
    _check_bounds(keys, rows)
    block = max(1, min(block, len(rows)))
    # the tracked trajectories are dropped, but asking for them makes this the same compiled
    # program as montecarlo's (one compile serves both commands in a session)
    eng = Batch(
        cfg.model,
        cfg.params,
        cfg.settings,
        keys,
        block=block,
        chunk=min(chunk, len(rows)),
        trajectories=TRACKED,
    )
    invalid = eng.invalid(rows)
    if (invalid != "").all():
        raise ConfigError(f"--set: every case breaks a config rule, e.g. {invalid[0]}")
    parts = []
    from tqdm import tqdm

    with tqdm(total=len(rows), unit="case", desc="sweep", disable=not progress) as bar:
        for lo, hi, r in eng.chunks(rows):
            r.pop("traj")
            parts.append(r)
            bar.update(hi - lo)
    res = {k: np.concatenate([r[k] for r in parts]) for k in ("status", "steps")}
    res["metrics"] = {m: np.concatenate([r["metrics"][m] for r in parts]) for m in M.NAMES}
    mat = np.stack([res["metrics"][k] for k in M.NAMES], axis=1)
    status = np.asarray(res["status"])
    ok = status == Status.OK
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    p = out / "sweep.csv"
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*keys, *M.NAMES, "steps", "status", "cause"])
        for i in range(len(rows)):
            mvals = [f"{v:.10g}" for v in mat[i]] if ok[i] else [""] * len(M.NAMES)
            w.writerow(
                [
                    *(f"{v:.10g}" for v in rows[i]),
                    *mvals,
                    int(res["steps"][i]),
                    int(status[i]),
                    _cause(status[i], invalid[i]),
                ]
            )
    written = [p]
    if plots and ok.any():
        written += _plots(out, keys, rows, mat, ok)
    return dict(
        written=written,
        n_ok=int(ok.sum()),
        n_failed=int((~ok).sum()),
        result=dict(keys=keys, rows=rows, metrics=mat, status=status),
    )


def _cause(code, invalid):
    """The `cause` cell: "ok", "invalid: <rule>" or the status message."""
    if invalid:
        return f"invalid: {invalid}"
    return "ok" if code == Status.OK else Status(int(code)).message


def _plots(out, keys, rows, mat, ok):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for name in M.DESIGN:
        m = M.NAMES.index(name)
        fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 4), squeeze=False)
        for j, (ax, key) in enumerate(zip(axes[0], keys, strict=True)):
            others = [i for i in range(len(keys)) if i != j]
            groups = {tuple(r[others]) for r in rows}
            for g in sorted(groups):
                sel = ok & np.all(rows[:, others] == np.array(g), axis=1) if others else ok
                order = np.argsort(rows[sel, j])
                label = ", ".join(f"{keys[i]}={v:g}" for i, v in zip(others, g, strict=True))
                ax.plot(rows[sel, j][order], mat[sel, m][order], "o-", label=label or None)
            ax.set_xlabel(key)
            ax.set_ylabel(f"{name} [{M.UNITS[name]}]")
            if others and len(groups) <= 8:
                ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / f"sweep_{name}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        written.append(p)
    return written
