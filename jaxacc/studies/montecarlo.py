"""`jaxacc montecarlo`: parameter uncertainty -> spread of pressures, temperatures and metrics.

Writes into DIR (docs/montecarlo.md):

- `samples.csv`: `sample`, the sampled keys, the design metrics (`metrics`), `steps`, `status`
  (code of `solve.Status`) and `cause` ("ok" or why it failed). A failed sample's metric cells
  are empty, never NaN. A draw that breaks a config bound or rule (`io.schema.member_errors`: the
  checks of a config file, e.g. a dead volume drawn above the gas volume) is not simulated:
  status `invalid` (6), cause "invalid draw: <the rule's message>", excluded from bands and
  sensitivities.
- `bands.csv`: `t` and the 5/50/95 % quantiles over the successful samples of `p_gas`,
  `p_hyd`, `x`, `T_gas` (a gas spring: `p_gas`, `x`, `T_gas`; `sketch.tracked`) at each saved
  time (`p_gas_q05`, ...), and `n_samples`, how many samples the quantiles hold
  (`sketch.QuantileSketch`). A gas spring's metrics are its own (`metrics.GAS_SPRING_NAMES`).
- `sensitivity.csv`: local derivatives, elasticities and rank correlations (`sensitivity`).
- `bands.png`, `metrics.png` (`plots`).

Scale: samples run in chunks (`batch.Batch`), in this process or as Dask tasks
(`cluster.chunk_results`, `workers=` / `scheduler=`), so memory is bounded by the chunk, and the
bands come from a `QuantileSketch`, so no trajectory is kept. Chunks are taken in row order;
sums of integer counts do not depend on the order or grouping of chunks, and `batch` makes every
sample's trajectory independent of the chunk size, so the outputs are byte-identical whatever
`--chunk`, the mode or the number of workers is. After each chunk its results (metrics, and the
sketch bins of its trajectories) are appended to `DIR/checkpoint/` (`checkpoint.Checkpoint`), so
a run resumed with `--resume` gives the same files as one that was never interrupted.
"""

import contextlib
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..io import plots, report
from ..io.outputs import Outputs
from ..io.outputs import clear as clear_outputs
from ..io.plausibility import member_warnings
from ..io.schema import MAX_CASES, member_errors
from ..solve import Status
from ..solve import metrics as M
from . import sampling, sensitivity
from .checkpoint import Checkpoint, OutLock
from .cluster import Job, check_options, chunk_results, uses_dask
from .sensitivity import local_sensitivities as local_sensitivities
from .sensitivity import spearman as spearman
from .sensitivity import start_sensitivities
from .sketch import BINS as BINS
from .sketch import PILOT, QUANTILES, tracked
from .sketch import QuantileSketch as QuantileSketch

OK = Status.OK
INVALID = Status.INVALID  # a draw that breaks a config bound or rule (not simulated)
MAX_SEED = 2**63 - 1


class _State:
    """Everything a run has accumulated: per-sample results up to row `done`, and either the
    sketch or (before the grid is fixed) the buffered trajectories of successful samples."""

    def __init__(self, n, names, tracked):
        self.names, self.tracked = names, tracked  # metric columns, trajectories of the bands
        self.done = 0
        self.metrics = np.zeros((n, len(names)))
        self.status = np.zeros(n, np.int64)
        self.steps = np.zeros(n, np.int64)
        self.sketch = None
        self.buffer = {k: [] for k in tracked}
        self.buffer_idx = []
        self.pilot = PILOT

    def absorb(self, lo, hi, res, ok):
        """Take the results of rows lo:hi (`ok` marks successful rows); returns the record of
        the chunk that the checkpoint keeps (`replay` of it restores the same state)."""
        rec = dict(
            metrics=np.stack([res["metrics"][k] for k in self.names], axis=1),
            status=np.asarray(res["status"], np.int64),  # OK exactly where `ok`
            steps=np.asarray(res["steps"], np.int64),
            ok=np.asarray(ok, bool),
        )
        traj = {k: res["traj"][k][ok] for k in self.tracked}
        if self.sketch is not None:
            rec.update(zip(("bins", "mins", "maxs"), self.sketch.binned(traj), strict=True))
        else:
            rec.update({f"traj_{k}": traj[k] for k in self.tracked})
        self.replay(lo, hi, rec)
        return rec

    def replay(self, lo, hi, rec):
        """Apply the record of rows lo:hi (from `absorb` or a checkpoint file)."""
        self.metrics[lo:hi] = rec["metrics"]
        self.status[lo:hi] = rec["status"]
        self.steps[lo:hi] = rec["steps"]
        if "bins" in rec:
            self.sketch.add_binned(rec["bins"], rec["mins"], rec["maxs"])
        else:
            for k in self.tracked:
                self.buffer[k].append(rec[f"traj_{k}"])
            self.buffer_idx.extend(np.arange(lo, hi)[rec["ok"]])
        self.done = hi
        self._maybe_fix_grid(len(self.status))

    def _maybe_fix_grid(self, n):
        while self.sketch is None and (self.done >= self.pilot or self.done >= n):
            idx = np.asarray(self.buffer_idx, np.int64)
            use = idx < self.pilot
            if use.any() or self.done >= n:
                if not len(idx):
                    return  # no successful sample at all
                if not use.any():
                    use = np.ones_like(idx, bool)
                buf = {k: np.concatenate(self.buffer[k]) for k in self.tracked}
                pilot = {k: v[use] for k, v in buf.items()}
                self.sketch = QuantileSketch.from_pilot(pilot, self.tracked)
                self.sketch.add(buf)
                self.buffer, self.buffer_idx = {k: [] for k in self.tracked}, []
            else:
                self.pilot *= 2


def run(
    cfg,
    n,
    seed=0,
    out="runs/montecarlo",
    chunk=256,
    block=16,
    resume=False,
    progress=True,
    max_chunks=None,
    sensitivity=True,
    plots=True,
    workers=None,
    scheduler=None,
    client=None,
    announce=None,
    units=None,
):
    """Run the Monte Carlo study and write its files; returns `{written, n_ok, n_failed,
    complete}`. `max_chunks` stops after that many chunks with the checkpoint kept (for
    wall-time-limited jobs; finish with `resume=True`). `workers`, `scheduler`, `client`: run
    the chunks on Dask (`cluster.chunk_results`); the files are the same. `announce`: called
    before the first compile (`chunk_results`); `units`: of samples.csv (`report.write_cases`)."""
    if not cfg.uncertainty:
        raise ConfigError(f"{cfg.path or 'config'}: [uncertainty] is empty: nothing to sample")
    if not 1 <= n <= MAX_CASES:
        raise ConfigError(f"--samples must be in [1, {MAX_CASES:.0e}], got {n}")
    if not -MAX_SEED - 1 <= seed <= MAX_SEED:
        raise ConfigError(f"--seed must be an integer in [-2**63, 2**63 - 1], got {seed}")
    if chunk < 1:
        raise ConfigError(f"--chunk must be >= 1, got {chunk}")
    # everything that can refuse the run does so before a file or folder is created
    keys, rows = sampling.sample(cfg.params, cfg.uncertainty, n, seed)
    bad = member_errors(cfg.params, keys, rows)  # the config's bounds and rules, per draw
    bad = np.where(bad != "", np.array(["invalid draw: "], object) + bad, bad)
    check_options(workers, scheduler)  # before the folder: a bad address leaves nothing
    out = Path(out)
    with OutLock(out):
        job = Job(cfg.model, cfg.params, cfg.settings, keys, block, chunk, tracked(cfg.model))
        fingerprint = dict(command="montecarlo", raw=cfg.raw, n=n, seed=seed, block=block)
        ck = Checkpoint(out / "checkpoint", fingerprint, resume)
        if not resume:
            clear_outputs(out)  # starting over: the old results go with the old checkpoint
        state = _State(n, M.names(cfg.model), tracked(cfg.model))
        # the sensitivities: traced first, compiled and computed while the samples are solved
        # (a run that ends early waits for a compile or run begun at exit:
        # `compiled.prepare`); on Dask traced once the first chunk is back, while the workers
        # solve (their trace is no use to the workers); not for a run cut by `max_chunks` or
        # without a valid draw
        sensitivities = sensitivity and max_chunks is None and (bad == "").any()
        dask = uses_dask(workers, scheduler, client)
        started = None
        if sensitivities and not dask:
            started = start_sensitivities(cfg, keys, announce)
        for lo, hi, path in ck.finished():
            state.replay(lo, hi, ck.read(path))
        # invalid draws are simulated with the nominal values by the batch (kept in it so that
        # the blocks stay the same) and come back with status INVALID (`Batch.run_chunk`)
        results = chunk_results(
            job,
            rows,
            state.done,
            workers=workers,
            scheduler=scheduler,
            client=client,
            progress=progress,
            announce=announce,
            desc="montecarlo",
            unit="sample",
        )
        with contextlib.closing(results):
            for ran, (lo, hi, res) in enumerate(results, 1):
                ok = res["status"] == OK  # INVALID for invalid draws, non-finite: see batch
                ck.write(lo, hi, state.absorb(lo, hi, res, ok))
                if sensitivities and dask and ran == 1:
                    started = start_sensitivities(cfg, keys)
                if max_chunks is not None and ran >= max_chunks and hi < n:
                    return dict(written=[], n_ok=None, n_failed=None, complete=False)
        with Outputs(out) as stage:  # all files or none (an interrupted run leaves none)
            res = _write(cfg, stage, keys, rows, bad, state, sensitivity, plots, units, started)
        return res | dict(written=stage.final(res["written"]))


def _write(
    cfg, stage, keys, rows, bad, state, with_sensitivity, with_plots, units=None, started=None
):
    """The files of the run, staged in `stage` (`io.outputs.Outputs`); `started`: the
    sensitivities begun in the background (`start_sensitivities`), if any."""
    ok = state.status == OK
    out = stage.dir
    with stage.writing("samples.csv") as p:
        written = [
            report.write_cases(
                p,
                keys,
                rows,
                state.metrics,
                state.steps,
                state.status,
                reasons=bad,
                index="sample",
                names=state.names,
                units=units,
            )
        ]
    warned = member_warnings(cfg.model, cfg.params, keys, rows, state.metrics, ok, state.names, bad)
    if warned[0] or warned[1]:
        with stage.writing("warnings.json") as p:
            written.append(report.write_member_warnings(p, *warned, "sample"))
    sk = state.sketch
    ts = np.asarray(cfg.settings.ts)
    q = sk.quantiles() if sk is not None and sk.n > 0 else None
    if q is not None:
        cols = {"t": ts}
        for v, name in enumerate(state.tracked):
            for j, qq in enumerate(QUANTILES):
                cols[f"{name}_q{round(qq * 100):02d}"] = q[j, v]
        cols["n_samples"] = np.full(len(ts), sk.n)
        with stage.writing("bands.csv") as p:
            np.savetxt(
                p,
                np.column_stack(list(cols.values())),
                delimiter=",",
                header=",".join(cols),
                comments="",
                fmt="%.10g",
            )
        written.append(p)
    if with_plots and ok.any():
        with stage.writing("the plots"):
            if q is not None:
                written.append(plots.bands(out / "bands.png", ts, state.tracked, q, sk.n))
            design = M.design(cfg.model)
            written.append(
                plots.histograms(out / "metrics.png", state.metrics[ok], state.names, design)
            )
    # last: the plots are drawn while the sensitivities may still compile or run
    if with_sensitivity and ok.any():
        with stage.writing("sensitivity.csv") as p:
            written.append(sensitivity.write(p, cfg, keys, rows[ok], state.metrics[ok], started))
    return dict(
        written=written,
        n_ok=int(ok.sum()),
        n_failed=int((~ok).sum()),
        complete=True,
        warnings=warned,
    )
