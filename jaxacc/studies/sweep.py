"""`jaxacc sweep`: the design metrics over a cartesian product of parameter values.

`--set KEY=V1,V2,...` (repeatable) names any numeric dotted key (`geometry.piston_diameter`,
`gas.precharge_pressure`, `input.amplitude`, ...). Writes into DIR (docs/sweep.md):

- `sweep.csv`: one row per case, the swept keys, then the metrics of `metrics` (definitions
  there), `steps`, `status` (code of `solve.Status`) and `cause` ("ok" or why it failed); a
  failed case's metric cells are empty, never NaN (`report.write_cases`).

Validation (docs/errors.md): a `--set` value outside its key's schema bounds is a typo and a
one-line error, as in a config file. A case whose combination of values breaks a rule between
keys (`io.schema.RULES`, e.g. a dead volume larger than the gas volume) is not simulated: status
`invalid` (6), cause "invalid: <the rule's message>", excluded from the plots. When every case is
invalid the sweep is a one-line error and writes nothing.
- `sweep_<metric>.png`: each metric against each swept key (one line per combination of the
  other keys; `plots.sweep`).
- `checkpoint/`: the finished chunks (`checkpoint.Checkpoint`), for `--resume`.

The cases run in chunks in this process or as Dask tasks (`--workers`, `--scheduler`;
`cluster.chunk_results`); the files are the same bits in every mode.
"""

import contextlib
import math
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..io import plots as P
from ..io import report
from ..io.outputs import Outputs
from ..io.outputs import clear as clear_outputs
from ..io.plausibility import member_warnings
from ..io.schema import MAX_CASES, bound_errors, member_errors
from ..solve import Status
from ..solve import metrics as M
from .batch import cartesian
from .checkpoint import Checkpoint, OutLock
from .cluster import Job, check_options, chunk_results
from .sketch import tracked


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
        items = vals.split(",")
        if vals.strip() and not all(v.strip() for v in items):
            raise ConfigError(f"--set {key}: empty item in {vals!r} (a doubled or trailing comma?)")
        try:
            values = [float(v) for v in items if v.strip()]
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
    n = math.prod(len(v) for v in out.values())
    if n > MAX_CASES:
        sizes = " x ".join(str(len(v)) for v in out.values())
        raise ConfigError(
            f"--set: {sizes} = {n:.3g} cases; at most {MAX_CASES:.0e} per sweep (split the "
            "sweep or use fewer values)"
        )
    return out


def _check_bounds(keys, rows):
    for reason in bound_errors(keys, rows):
        if reason:
            raise ConfigError("--set " + reason)


def run(
    cfg,
    values,
    out="runs/sweep",
    chunk=64,
    block=8,
    progress=True,
    plots=True,
    resume=False,
    workers=None,
    scheduler=None,
    client=None,
    announce=None,
    units=None,
):
    """Simulate the cartesian product of `values` (`{key: [v, ...]}`), write the files; returns
    `{written, n_ok, n_failed, result}`. Each finished chunk is appended to `DIR/checkpoint/`;
    `resume=True` goes on from there. `workers`, `scheduler`, `client`: run the chunks on Dask
    (`cluster.chunk_results`); the files are the same. `announce`: called before the first
    compile (`chunk_results`); `units`: of sweep.csv (`report.write_cases`)."""
    if chunk < 1:
        raise ConfigError(f"--chunk must be >= 1, got {chunk}")
    keys, rows = cartesian(values)
    _check_bounds(keys, rows)
    block = max(1, min(block, len(rows)))
    invalid = member_errors(cfg.params, keys, rows)  # the config's rules, per case
    if (invalid != "").all():
        raise ConfigError(f"--set: every case breaks a config rule, e.g. {invalid[0]}")
    check_options(workers, scheduler)  # before the folder: a bad address leaves nothing
    out = Path(out)
    with OutLock(out):
        # the tracked trajectories are dropped, but asking for them makes this the same compiled
        # program as montecarlo's (one compile serves both commands in a session)
        # (not sent back from Dask workers)
        job = Job(
            cfg.model,
            cfg.params,
            cfg.settings,
            keys,
            block,
            min(chunk, len(rows)),
            tracked(cfg.model),
            return_trajectories=False,
        )
        fingerprint = dict(command="sweep", raw=cfg.raw, values=values, block=block)
        ck = Checkpoint(out / "checkpoint", fingerprint, resume)
        if not resume:
            clear_outputs(out)  # starting over: the old results go with the old checkpoint
        names = M.names(cfg.model)
        mat = np.zeros((len(rows), len(names)))
        status = np.zeros(len(rows), np.int64)
        steps = np.zeros(len(rows), np.int64)

        def take(lo, hi, rec):
            mat[lo:hi], status[lo:hi], steps[lo:hi] = rec["metrics"], rec["status"], rec["steps"]

        done = 0
        for lo, hi, path in ck.finished():
            take(lo, hi, ck.read(path))
            done = hi
        results = chunk_results(
            job,
            rows,
            done,
            workers=workers,
            scheduler=scheduler,
            client=client,
            progress=progress,
            announce=announce,
            desc="sweep",
            unit="case",
        )
        with contextlib.closing(results):
            for lo, hi, r in results:
                r.pop("traj", None)
                rec = dict(
                    metrics=np.stack([r["metrics"][m] for m in names], axis=1),
                    status=np.asarray(r["status"], np.int64),
                    steps=np.asarray(r["steps"], np.int64),
                )
                take(lo, hi, rec)
                ck.write(lo, hi, rec)
        ok = status == Status.OK
        reasons = [f"invalid: {r}" if r else "" for r in invalid]
        warned = member_warnings(cfg.model, cfg.params, keys, rows, mat, ok, names, invalid)
        with Outputs(out) as stage:  # all files or none (an interrupted run leaves none)
            with stage.writing("sweep.csv") as p:
                written = [
                    report.write_cases(
                        p, keys, rows, mat, steps, status, reasons, names=names, units=units
                    )
                ]
            if warned[0] or warned[1]:
                with stage.writing("warnings.json") as p:
                    written.append(report.write_member_warnings(p, *warned, "case"))
            if plots and ok.any():
                with stage.writing("the plots"):
                    written += P.sweep(stage.dir, keys, rows, mat, ok, names, M.design(cfg.model))
        written = stage.final(written)
    return dict(
        written=written,
        n_ok=int(ok.sum()),
        n_failed=int((~ok).sum()),
        result=dict(keys=keys, rows=rows, metrics=mat, status=status),
        warnings=warned,
    )
