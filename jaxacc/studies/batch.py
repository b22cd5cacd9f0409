"""Batched simulation: many parameter sets in one compiled call, in chunks, over all devices.

A batch is a matrix `rows[n, K]` of values for `K` dotted keys (`friction.coulomb`,
`geometry.piston_diameter`, `input.amplitude`, ... any key of `parameters.keys`); member `i`
simulates `parameters.set_many(params, dict(zip(keys, rows[i])))`. Derived quantities (area,
stroke, gas mass) are computed from the leaves inside the traced function, so a diameter sweep
needs no special case, and inputs are swept the same way through their leaves.

Layout of the computation (why it looks the way it does):

- Members are grouped in fixed *blocks* of `block` consecutive rows; one compiled call
  simulates one block. How a block runs its members depends on the device (`vectorize`):
  on a CPU, `"map"` (the default there) runs them one after the other (`jax.lax.map`), each
  solver loop compiled into one kernel (`setup.enable_small_loop_kernels`): a member then
  costs what one simulation costs, ~8 ms on the 100 mm flow sine at rtol 1e-5, and its result
  does not depend on the other rows at all. `"vmap"` (the default on GPUs) vectorises the
  block; diffrax's and optimistix's loops then run until every member of the vmap is done,
  so a member's last bits depend on which other members share its vmap (measured: ~3e-6
  relative in `p_hyd`, one step more or less, at rtol 1e-6), and fixing the blocks by row
  index makes every result a function of (row values, row index, block) only. On the CPU
  vmap was 1.7x slower per member than the map (15 against 8.7 ms, block 16): under vmap
  diffrax's saving becomes a scatter, which XLA does not compile into the loop's kernel.
  Either way the chunk size and the number of devices or threads do not change a single bit.
- A *chunk* is a group of blocks dispatched together, round-robin over the local devices
  (`jax.device_put` of each block to its device), from a pool of threads (`threads`, default
  one per CPU core on a CPU, one per device otherwise: JAX releases the GIL while a program
  runs, and one CPU device runs one program per calling thread), then gathered. The
  compiled program is the same whatever the chunk size or device count, so neither changes the
  results, and each shape compiles once. Each row carries every scalar leaf
  (`parameters.keys`; the keys not varied keep their config values), so which keys a sweep or
  a study varies does not change the program either. Memory is bounded by the chunk, not by
  `n`. The last block is padded with copies of the last row; padding is dropped from the
  results.
  (`jax.shard_map` over a `("batch",)` mesh was the first design: with the installed
  jax/equinox, equinox's closure conversion inside optimistix's root find rejects the
  manual-axis shardings that shard_map gives its tracers. For this embarrassingly parallel work
  one program per block and device is equivalent and needs no collective.)
- Only scalars (design metrics, status, step counts) leave the device unless trajectories are
  asked for (`trajectories=("p_gas", ...)`, each `[n, n_t]`), which the Monte Carlo bands need
  chunk by chunk.

The same code runs on CPU, GPU or several of either: it uses `jax.local_devices()` (force
several CPU devices for testing with `XLA_FLAGS=--xla_force_host_platform_device_count=2`).
Past one process, `jaxacc.studies.cluster` sends chunks as tasks to Dask workers, each running
`Batch.run_chunk` on its own devices; the chunk layout, and so every bit, is the same.
"""

import itertools
import math
import os
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError
from ..io.schema import member_errors
from ..physics import parameters
from ..solve import Status, shared_simulate
from ..solve import metrics as M
from ..solve.compiled import filter_cached
from .sketch import TRACKED as TRACKED  # the trajectories the Monte Carlo bands follow


def cartesian(values):
    """`{key: [v1, v2, ...]}` -> `(keys, rows[n, K])`, the cartesian product in key order (the
    last key varies fastest)."""
    keys = tuple(values)
    rows = np.array(list(itertools.product(*(values[k] for k in keys))), float)
    return keys, rows.reshape(-1, len(keys))


def member(model, settings, keys, trajectories=()):
    """`f(params, row) -> {status, steps, metrics: {...}, traj: {...}}` for one row (the model
    with the energy bookkeeping its metrics read, `metrics.with_bookkeeping`)."""
    model = M.with_bookkeeping(model)

    def f(params, row):
        p = parameters.set_many(params, {k: row[i] for i, k in enumerate(keys)})
        sol = shared_simulate(model, settings)(p)
        metrics = M.design_metrics(model, p, sol)
        out = dict(steps=sol.steps, metrics=metrics)
        finite = jnp.all(jnp.stack([jnp.isfinite(v) for v in metrics.values()]))
        if trajectories:
            out["traj"] = {n: sol.series(n) for n in trajectories}
            finite &= jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in out["traj"].values()]))
        # a solve that reports success but yields a non-finite metric or trajectory is a failure
        out["status"] = jnp.where((sol.status == Status.OK) & ~finite, Status.NONFINITE, sol.status)
        return out

    return f


VECTORIZE = ("map", "vmap")


def _block(model, settings, keys, trajectories, vectorize, params, rows, go):
    """One block `rows[block, K]` for one (model, settings, keys, trajectories, vectorize),
    all static: compiled by `filter_cached` (like `eqx.filter_jit`, the arrays inside `model`
    and `params` are traced), so a process compiles each shape once, for every `Batch` of an
    equal model (the rows always carry every key of `parameters.keys`, whichever keys are
    swept), and a later process loads the traced program from disk.
    With "map", a row whose `go` is False (padding, an invalid row) is not simulated: its
    results are NaN (zero for the integer status and steps, which `Batch.run_chunk` sets)."""
    f = member(model, settings, keys, trajectories)
    if vectorize == "map":
        # traced once: its jaxpr serves the output shapes and the cond (tracing the solve
        # again for `jax.eval_shape` would double the compile's tracing time)
        f = eqx.filter_closure_convert(f, params, rows[0])
        skipped = jax.tree.map(
            lambda a: jnp.full(
                a.shape, jnp.nan if jnp.issubdtype(a.dtype, jnp.floating) else 0, a.dtype
            ),
            f.out_struct,
        )

        def one(row_go):
            row, go_ = row_go
            return jax.lax.cond(go_, lambda: f(params, row), lambda: skipped)

        return jax.lax.map(one, (rows, go))
    return jax.vmap(f, in_axes=(None, 0))(params, rows)


class Batch:
    """A compiled batched runner for one (model, settings, keys) and a fixed chunk layout.

    `block`: rows per compiled call (with `vectorize="vmap"` results depend on it at the
    solver-tolerance level, see the module docstring; they never depend on `chunk`, on the
    number of devices or on `threads`). `chunk`: rows per group of calls, rounded up to a
    multiple of `block`. `trajectories`: names among `TRACKED` (or any state or output) to
    return per member, `[n, n_t]`. `vectorize`: "map" or "vmap" (default: "map" when every
    device is a CPU, else "vmap"). `threads`: blocks run at once (default: CPU cores on a
    CPU, else the number of devices).
    """

    def __init__(
        self,
        model,
        params,
        settings,
        keys,
        *,
        block=16,
        chunk=256,
        trajectories=(),
        devices=None,
        vectorize=None,
        threads=None,
    ):
        for k in keys:
            parameters.get(params, k)  # ConfigError naming a bad key
        for name, v in (
            ("chunk", chunk),
            ("block", block),
            ("threads", 1 if threads is None else threads),
        ):
            if v < 1:
                raise ConfigError(f"{name} must be >= 1, got {v}")
        self.model, self.params, self.settings = model, params, settings
        self.keys = tuple(keys)
        self.block = int(block)
        self.devices = list(devices if devices is not None else jax.local_devices())
        cpu = all(d.platform == "cpu" for d in self.devices)
        self.vectorize = vectorize or ("map" if cpu else "vmap")
        if self.vectorize not in VECTORIZE:
            raise ConfigError(f"vectorize must be one of {VECTORIZE}, got {self.vectorize!r}")
        self.threads = int(threads or ((os.cpu_count() or 1) if cpu else len(self.devices)))
        self._compiled = False  # the first block runs alone: one compile, not one per thread
        self.chunk = self.block * max(1, math.ceil(chunk / self.block))
        self.trajectories = tuple(trajectories)
        # every member sets every scalar leaf from its row: one compiled program per model,
        # whichever keys a sweep or a study varies
        self._all = tuple(parameters.keys(params))
        self._nominal = np.array([float(parameters.get(params, k)) for k in self._all])
        self._cols = [self._all.index(k) for k in self.keys]
        self._params = [jax.device_put(params, d) for d in self.devices]

    def invalid(self, rows):
        """Per row, why its parameter set breaks a config rule (`io.schema.member_errors`: the
        same schema bounds and rules as a config file), or "". Such rows are not simulated:
        `run_chunk` gives them `Status.INVALID` (NaN metrics with "map"; with "vmap" the
        nominal values run in their place)."""
        return member_errors(self.params, self.keys, rows)

    def padded(self, rows):
        """`rows` padded to whole blocks with copies of the last row (padding is part of the
        run's definition, so it is the same whatever the chunk size)."""
        rows = np.asarray(rows, float).reshape(-1, len(self.keys))
        extra = -len(rows) % self.block
        return np.concatenate([rows, np.repeat(rows[-1:], extra, axis=0)]) if extra else rows

    def run_chunk(self, part):
        """Simulate the rows `part` of one chunk -> host dict over those rows.

        `part` is `rows[lo : lo + chunk]` (at most) of a run's rows for `lo` on a block
        boundary, so its blocks are the run's. It is padded here to whole blocks (`padded`:
        only the last chunk of a run is short of a whole block, and the copies of its last row
        are those of the whole run); the padding is not simulated with "map" and is dropped
        from the results."""
        real = len(part)
        if not 0 < real <= self.chunk:
            raise ValueError(f"a chunk holds 1 to {self.chunk} rows, got {real}")
        part = self.padded(part)
        bad = self.invalid(part) != ""
        go = ~bad & (np.arange(len(part)) < real)
        part = np.where(bad[:, None], self._nominal[self._cols], part)
        full = np.tile(self._nominal, (len(part), 1))
        full[:, self._cols] = part
        blocks = full.reshape(-1, self.block, len(self._all))
        go_blocks = go.reshape(-1, self.block)
        n_dev = len(self.devices)

        def run(i):
            out = filter_cached(
                "batch",
                _block,
                self.model,
                self.settings,
                self._all,
                self.trajectories,
                self.vectorize,
                self._params[i % n_dev],
                jax.device_put(blocks[i], self.devices[i % n_dev]),
                jax.device_put(go_blocks[i], self.devices[i % n_dev]),
            )
            return jax.tree.map(np.asarray, out)

        outs = [] if self._compiled else [run(0)]
        self._compiled = True
        with ThreadPoolExecutor(max(1, min(self.threads, len(blocks) - len(outs)))) as pool:
            outs += list(pool.map(run, range(len(outs), len(blocks))))
        res = jax.tree.map(lambda *a: np.concatenate(a), *outs)
        res["status"] = np.where(bad, int(Status.INVALID), res["status"])
        res["steps"] = np.where(bad, 0, res["steps"])  # not simulated
        return jax.tree.map(lambda a: a[:real], res)

    def chunks(self, rows, start=0):
        """Yield `(lo, hi, result)` for the chunks of `rows` from row `start` on (a block
        boundary); `result` covers rows `lo:hi`."""
        if start % self.block:
            raise ValueError("a run resumes on a block boundary")
        rows = np.asarray(rows, float).reshape(-1, len(self.keys))
        for lo in range(start, len(rows), self.chunk):
            hi = min(lo + self.chunk, len(rows))
            yield lo, hi, self.run_chunk(rows[lo:hi])

    def run(self, rows, progress=False, desc="simulations"):
        """Simulate every row; returns `{status [n], steps [n], metrics {name: [n]}, traj}`."""
        from tqdm import tqdm

        parts = []
        with tqdm(
            total=len(rows), unit="sim", desc=desc, disable=not progress, smoothing=0.1
        ) as bar:
            for lo, hi, res in self.chunks(rows):
                parts.append(res)
                bar.update(hi - lo)
        return jax.tree.map(lambda *a: np.concatenate(a), *parts)
