"""`jaxacc montecarlo`: parameter uncertainty -> spread of pressures, temperatures and metrics.

Writes into DIR (SPEC section 4):

- `samples.csv`: `sample`, the sampled keys, the design metrics (`metrics`), `steps`, `status`
  (code of `solve.Status`) and `cause` ("ok" or why it failed). A failed sample's metric cells
  are empty, never NaN. A draw that breaks a config bound or rule (`config.member_errors`: the
  checks of a config file, e.g. a dead volume drawn above the gas volume) is not simulated:
  status `invalid` (6), cause "invalid draw: <the rule's message>", excluded from bands and
  sensitivities.
- `bands.csv`: `t` and the 5/50/95 % quantiles over the successful samples of `p_gas`,
  `p_hyd`, `x`, `T_gas` at each saved time (`p_gas_q05`, ...), and `n_samples`, how many
  samples the quantiles hold.
- `sensitivity.csv`: per (metric, key): the nominal value of the key, the local derivative
  d metric / d key at the nominal point (forward-mode autodiff through the solver,
  `jax.jacfwd` with `diffrax.ForwardMode`), the elasticity (derivative x key / metric, the %
  change of the metric per % change of the key) and Spearman's rank correlation between key and
  metric over the successful samples (global, includes nonlinearity and interactions).
- `bands.png`, `metrics.png`.

Scale: samples run in chunks (`batch.Batch`), so memory is bounded by the chunk, and the bands
come from a `QuantileSketch` (fixed-grid histograms per time sample, summed over chunks), so no
trajectory is kept. Sums of integer counts do not depend on the order or grouping of chunks, and
`batch` makes every sample's trajectory independent of the chunk size, so the outputs are
byte-identical whatever `--chunk` is, and a run resumed with `--resume` from its checkpoint
(`DIR/checkpoint/state.npz`, rewritten atomically after each chunk) gives the same files as one
that was never interrupted.
"""

import csv
import hashlib
import json
import os
from pathlib import Path

import numpy as np

from . import metrics as M
from . import parameters, sampling
from .batch import TRACKED, Batch
from .errors import ConfigError
from .solve import Status

OK = Status.OK
QUANTILES = (0.05, 0.50, 0.95)
INVALID = Status.INVALID  # a draw that breaks a config bound or rule (not simulated)
MAX_SEED = 2**63 - 1
PILOT = 64  # samples whose range fixes the sketch grid
BINS = 256  # bins per time sample inside the grid


class QuantileSketch:
    """Quantiles over samples at each time, from fixed-grid histograms (no samples kept).

    Per tracked variable and time sample, the grid spans the range of the pilot samples (the
    successful ones among the first `PILOT` indices) widened by half that range on each side, in
    `BINS` equal bins, plus one bin below and one above bounded by the exact running minimum and
    maximum. The estimate follows numpy's default (linear) quantile: with n samples,
    h = (n - 1) q, it interpolates between the order statistics of rank floor(h) and
    floor(h) + 1, each taken as the midpoint of the bin that holds it (the extreme ranks as the
    exact min/max). Accepted error: at most half a bin width, (2 x pilot range) / (2 BINS) =
    pilot range / 256, where both order statistics fall inside the grid; up to half the outer
    bin's width otherwise. `tests/test_montecarlo.py` checks this bound against `np.quantile`.
    """

    def __init__(self, lo, hi, n_t, names=TRACKED):
        self.names = tuple(names)
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)  # [V, n_t]
        self.counts = np.zeros((len(self.names), n_t, BINS + 2), np.int32)
        self.mins = np.full((len(self.names), n_t), np.inf)
        self.maxs = np.full((len(self.names), n_t), -np.inf)
        self.n = 0

    @classmethod
    def from_pilot(cls, traj, names=TRACKED):
        """Grid from pilot trajectories `{name: [m, n_t]}` (m >= 1)."""
        stack = np.stack([traj[k] for k in names])  # [V, m, n_t]
        a, b = stack.min(axis=1), stack.max(axis=1)
        span = np.maximum(b - a, 1e-9 * np.maximum(np.abs(b), 1.0))
        return cls(a - 0.5 * span, b + 0.5 * span, stack.shape[2], names)

    @property
    def width(self):
        return (self.hi - self.lo) / BINS

    def add(self, traj):
        """Count trajectories `{name: [m, n_t]}` (successful samples only)."""
        stack = np.stack([traj[k] for k in self.names])  # [V, m, n_t]
        m = stack.shape[1]
        if m == 0:
            return
        idx = np.floor((stack - self.lo[:, None]) / self.width[:, None]).astype(np.int64) + 1
        idx = np.clip(idx, 0, BINS + 1)
        V, n_t = self.lo.shape
        flat = (np.arange(V)[:, None, None] * n_t + np.arange(n_t)[None, None, :]) * (BINS + 2)
        self.counts += (
            np.bincount((flat + idx).ravel(), minlength=self.counts.size)
            .reshape(self.counts.shape)
            .astype(np.int32)
        )
        self.mins = np.minimum(self.mins, stack.min(axis=1))
        self.maxs = np.maximum(self.maxs, stack.max(axis=1))
        self.n += m

    def _rank_value(self, r):
        """Estimate of the order statistic of rank r (0-based), [V, n_t]."""
        cum = np.cumsum(self.counts, axis=2)
        b = (cum <= r).sum(axis=2)  # bin holding rank r
        w = self.width
        mid = self.lo + (b - 0.5) * w
        below = 0.5 * (self.mins + self.lo)
        above = 0.5 * (self.hi + self.maxs)
        v = np.where(b == 0, below, np.where(b == BINS + 1, above, mid))
        v = np.clip(v, self.mins, self.maxs)
        if r == 0:
            v = self.mins
        if r == self.n - 1:
            v = self.maxs
        return v

    def quantiles(self, qs=QUANTILES):
        """`[len(qs), V, n_t]`; needs n >= 1."""
        out = []
        for q in qs:
            h = (self.n - 1) * q
            k = int(np.floor(h))
            frac = h - k
            lo = self._rank_value(k)
            hi = self._rank_value(min(k + 1, self.n - 1))
            out.append(lo + frac * (hi - lo))
        return np.stack(out)

    def state(self):
        return dict(
            lo=self.lo,
            hi=self.hi,
            counts=self.counts,
            mins=self.mins,
            maxs=self.maxs,
            n=np.int64(self.n),
        )

    @classmethod
    def from_state(cls, st, names=TRACKED):
        s = cls(st["lo"], st["hi"], st["lo"].shape[1], names)
        s.counts, s.mins, s.maxs, s.n = st["counts"], st["mins"], st["maxs"], int(st["n"])
        return s


def _fingerprint(cfg, n, seed, block):
    text = json.dumps(dict(raw=cfg.raw, n=n, seed=seed, block=block), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class _State:
    """Everything a run has accumulated: per-sample results up to row `done`, and either the
    sketch or (before the grid is fixed) the buffered trajectories of successful samples."""

    def __init__(self, n, n_metrics):
        self.done = 0
        self.metrics = np.zeros((n, n_metrics))
        self.status = np.zeros(n, np.int64)
        self.steps = np.zeros(n, np.int64)
        self.sketch = None
        self.buffer = {k: [] for k in TRACKED}
        self.buffer_idx = []
        self.pilot = PILOT

    def save(self, path, fingerprint):
        tmp = path.with_suffix(".tmp.npz")
        extra = {}
        if self.sketch is not None:
            extra = {f"sketch_{k}": v for k, v in self.sketch.state().items()}
        else:
            for k in TRACKED:
                extra[f"buf_{k}"] = (
                    np.concatenate(self.buffer[k]) if self.buffer_idx else np.zeros((0, 0))
                )
            extra["buf_idx"] = np.asarray(self.buffer_idx, np.int64)
        np.savez(
            tmp,
            fingerprint=fingerprint,
            done=self.done,
            metrics=self.metrics,
            status=self.status,
            steps=self.steps,
            pilot=self.pilot,
            **extra,
        )
        os.replace(tmp, path)

    @classmethod
    def load(cls, path, n, n_metrics):
        z = np.load(path, allow_pickle=False)
        s = cls(n, n_metrics)
        s.done, s.pilot = int(z["done"]), int(z["pilot"])
        s.metrics, s.status, s.steps = z["metrics"], z["status"], z["steps"]
        if "sketch_lo" in z:
            s.sketch = QuantileSketch.from_state(
                {k: z[f"sketch_{k}"] for k in ("lo", "hi", "counts", "mins", "maxs", "n")}
            )
        elif len(z["buf_idx"]):
            s.buffer = {k: [z[f"buf_{k}"]] for k in TRACKED}
            s.buffer_idx = list(z["buf_idx"])
        return s, str(z["fingerprint"])

    def absorb(self, lo, hi, res, ok):
        """Take the results of rows lo:hi (`ok` marks successful rows)."""
        self.metrics[lo:hi] = np.stack([res["metrics"][k] for k in M.NAMES], axis=1)
        self.status[lo:hi] = res["status"]  # OK exactly where `ok`
        self.steps[lo:hi] = res["steps"]
        traj = {k: res["traj"][k][ok] for k in TRACKED}
        if self.sketch is not None:
            self.sketch.add(traj)
        else:
            for k in TRACKED:
                self.buffer[k].append(traj[k])
            self.buffer_idx.extend(np.arange(lo, hi)[ok])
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
                buf = {k: np.concatenate(self.buffer[k]) for k in TRACKED}
                self.sketch = QuantileSketch.from_pilot({k: v[use] for k, v in buf.items()})
                self.sketch.add(buf)
                self.buffer, self.buffer_idx = {k: [] for k in TRACKED}, []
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
):
    """Run the Monte Carlo study and write its files; returns `{written, n_ok, n_failed,
    complete}`. `max_chunks` stops after that many chunks with the checkpoint kept (for
    wall-time-limited jobs; finish with `resume=True`)."""
    from tqdm import tqdm

    if not cfg.uncertainty:
        raise ConfigError(f"{cfg.path or 'config'}: [uncertainty] is empty: nothing to sample")
    if n < 1:
        raise ConfigError(f"--samples must be >= 1, got {n}")
    if not -MAX_SEED - 1 <= seed <= MAX_SEED:
        raise ConfigError(f"--seed must be an integer in [-2**63, 2**63 - 1], got {seed}")
    if chunk < 1:
        raise ConfigError(f"--chunk must be >= 1, got {chunk}")
    # everything that can refuse the run does so before a file or folder is created
    eng = Batch(
        cfg.model,
        cfg.params,
        cfg.settings,
        tuple(cfg.uncertainty),
        block=block,
        chunk=chunk,
        trajectories=TRACKED,
    )
    keys, rows = sampling.sample(cfg.params, cfg.uncertainty, n, seed)
    bad = eng.invalid(rows)
    bad = np.where(bad != "", np.array(["invalid draw: "], object) + bad, bad)
    out = Path(out)
    ckdir = out / "checkpoint"
    ckdir.mkdir(parents=True, exist_ok=True)
    ck = ckdir / "state.npz"
    fp = _fingerprint(cfg, n, seed, block)
    state = _State(n, len(M.NAMES))
    if resume and ck.exists():
        state, old = _State.load(ck, n, len(M.NAMES))
        if old != fp:
            raise ConfigError(
                f"{ck}: checkpoint of a different run (config, --samples, --seed "
                "or block differ); remove it or drop --resume"
            )
    # invalid draws are simulated with the nominal values by the batch (kept in it so that the
    # blocks stay the same) and come back with status INVALID
    ran = 0
    with tqdm(
        total=n,
        initial=state.done,
        unit="sample",
        desc="montecarlo",
        disable=not progress,
        smoothing=0.1,
    ) as bar:
        for lo, hi, res in eng.chunks(rows, start=state.done):
            ok = res["status"] == OK  # INVALID for invalid draws, non-finite results: see batch
            state.absorb(lo, hi, res, ok)
            state.save(ck, fp)
            bar.update(hi - lo)
            ran += 1
            if max_chunks is not None and ran >= max_chunks and hi < n:
                return dict(written=[], n_ok=None, n_failed=None, complete=False)
    return _write(cfg, out, keys, rows, bad, state, sensitivity, plots)


def _cause(code, bad):
    if bad:
        return bad
    return "ok" if code == OK else Status(int(code)).message


def _fmt(v):
    return f"{v:.10g}"


def _write(cfg, out, keys, rows, bad, state, sensitivity, plots):
    written = []
    ok = state.status == OK
    p = out / "samples.csv"
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sample", *keys, *M.NAMES, "steps", "status", "cause"])
        for i in range(len(rows)):
            mvals = [_fmt(v) for v in state.metrics[i]] if ok[i] else [""] * len(M.NAMES)
            w.writerow(
                [
                    i,
                    *(_fmt(v) for v in rows[i]),
                    *mvals,
                    int(state.steps[i]),
                    int(state.status[i]),
                    _cause(state.status[i], bad[i]),
                ]
            )
    written.append(p)
    sk = state.sketch
    if sk is not None and sk.n > 0:
        q = sk.quantiles()
        ts = np.asarray(cfg.settings.ts)
        cols = {"t": ts}
        for v, name in enumerate(TRACKED):
            for j, qq in enumerate(QUANTILES):
                cols[f"{name}_q{round(qq * 100):02d}"] = q[j, v]
        cols["n_samples"] = np.full(len(ts), sk.n)
        p = out / "bands.csv"
        np.savetxt(
            p,
            np.column_stack(list(cols.values())),
            delimiter=",",
            header=",".join(cols),
            comments="",
            fmt="%.10g",
        )
        written.append(p)
    if sensitivity and ok.any():
        written.append(_sensitivity(cfg, out, keys, rows[ok], state.metrics[ok]))
    if plots and ok.any():
        written += _plots(cfg, out, keys, state, ok)
    return dict(written=written, n_ok=int(ok.sum()), n_failed=int((~ok).sum()), complete=True)


def local_sensitivities(cfg, keys):
    """`{metric: [d metric / d key for key in keys]}` at the nominal point, by forward-mode
    autodiff through the solver (`jax.jacfwd`, `diffrax.ForwardMode`)."""
    import diffrax
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from .solve import simulate

    x0 = jnp.array([parameters.get(cfg.params, k) for k in keys])

    def f(x):  # metrics, and (metrics, status) as aux: value and Jacobian in one pass
        p = parameters.set_many(cfg.params, dict(zip(keys, x, strict=True)))
        sol = simulate(cfg.model, p, cfg.settings, adjoint=diffrax.ForwardMode())
        metrics = M.design_metrics(cfg.model, p, sol)
        return metrics, (metrics, sol.status)

    jac, (val, status) = eqx.filter_jit(jax.jacfwd(f, has_aux=True))(x0)
    return (
        np.asarray(x0),
        {k: np.asarray(v) for k, v in val.items()},
        {k: np.asarray(v) for k, v in jac.items()},
        int(status),
    )


def spearman(a, b):
    """Spearman's rank correlation of two samples (0 when either is constant)."""
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    sa, sb = ra.std(), rb.std()
    if len(a) < 2 or sa == 0 or sb == 0:
        return 0.0
    return float(np.mean((ra - ra.mean()) * (rb - rb.mean())) / (sa * sb))


def _sensitivity(cfg, out, keys, rows_ok, metrics_ok):
    x0, val, jac, status = local_sensitivities(cfg, keys)
    # Cells that cannot be computed stay empty, with the cause in the last column (never NaN,
    # never a made-up 0).
    nominal_cause = "" if status == OK else f"nominal run failed: {Status(status).message}"
    p = out / "sensitivity.csv"
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "key", "nominal", "derivative", "elasticity", "spearman", "cause"])
        for m, name in enumerate(M.NAMES):
            for j, key in enumerate(keys):
                d, v = float(jac[name][j]), float(val[name])
                cause = nominal_cause or ("" if np.isfinite(d) else "derivative not finite")
                deriv = "" if cause else _fmt(d)
                el = "" if cause or v == 0 else _fmt(d * x0[j] / v)
                rho = spearman(rows_ok[:, j], metrics_ok[:, m])
                w.writerow([name, key, _fmt(x0[j]), deriv, el, _fmt(rho), cause])
    return p


def _plots(cfg, out, keys, state, ok):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    sk = state.sketch
    if sk is not None and sk.n > 0:
        q = sk.quantiles()
        ts = np.asarray(cfg.settings.ts)
        scale = dict(p_gas=(1e-6, "MPa"), p_hyd=(1e-6, "MPa"), x=(1e3, "mm"), T_gas=(1.0, "K"))
        fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
        for v, (ax, name) in enumerate(zip(axes, TRACKED, strict=True)):
            s, unit = scale[name]
            ax.fill_between(ts, q[0, v] * s, q[2, v] * s, alpha=0.3, label="5-95 %")
            ax.plot(ts, q[1, v] * s, label="median")
            ax.set_ylabel(f"{name} [{unit}]")
        axes[0].legend()
        axes[0].set_title(f"{sk.n} samples")
        axes[-1].set_xlabel("t [s]")
        fig.tight_layout()
        p = out / "bands.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)
    fig, axes = plt.subplots(3, 4, figsize=(14, 9))
    for ax, name in zip(axes.ravel(), M.DESIGN, strict=True):
        ax.hist(state.metrics[ok, M.NAMES.index(name)], bins=30)
        ax.set_title(f"{name} [{M.UNITS[name]}]", fontsize=9)
    fig.tight_layout()
    p = out / "metrics.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)
    return written
