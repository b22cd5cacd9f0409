"""Chunks of a batch in this process or as Dask tasks: `sweep` and `montecarlo` run through here.

`chunk_results(job, rows, start)` yields `(lo, hi, result)` for the chunks of `rows` from row
`start` on, always in row order, whichever way they were computed:

- in this process (the default): `Batch.chunks`;
- `workers=N`: on a `distributed.LocalCluster` of N single-threaded worker processes;
- `scheduler="tcp://host:8786"`: on an existing Dask cluster (`dask scheduler` / `dask worker`,
  dask-jobqueue on SLURM or PBS, dask-kubernetes; see docs/cluster.md), or `client=` an open
  `distributed.Client`.

One chunk is one task, `run_chunk(job bytes, rows of the chunk)`: a pure function of its
arguments, so a chunk lost with its worker is simply computed again elsewhere (Dask reschedules
it) and gives the same bits. The chunk layout is that of `Batch` in every mode, and `Batch` makes
every member's result a function of (row, row index, block) only, so the files a command writes
do not depend on the mode, the number of workers or workers lost on the way. Each worker
process unpickles a job once and keeps its `Batch` (`functools.lru_cache` keyed by the job's
bytes), so it traces and compiles once (the persistent compilation cache of `JAXACC_CACHE_DIR`,
shared by the workers of one host, saves the XLA compile after the first).

At most `2 x threads + 1` chunks are in flight: results come back as they finish (the progress
bar counts them), are held until every earlier chunk is back, and memory stays bounded by that
window. When the run cannot go on (scheduler gone, no worker for `NO_WORKER_TIMEOUT` seconds, a
chunk that killed every worker it ran on) it raises `ClusterError` with one line; the caller's
checkpoint then holds every chunk handed back so far.
"""

import dataclasses
import functools
import logging
import pickle
import socket
import struct
import time

import numpy as np

from ..errors import ClusterError, ConfigError
from ..solve.compiled import compiling
from .batch import Batch

NO_WORKER_TIMEOUT = 120.0  # [s] without any worker before a Dask run gives up
HANDSHAKE_TIMEOUT = 20.0  # [s] for a tcp:// address to send the first bytes of a Dask handshake


@dataclasses.dataclass(frozen=True)
class Job:
    """Everything a worker needs to run chunks of one batch (`Batch`'s arguments)."""

    model: object
    params: object
    settings: object
    keys: tuple
    block: int
    chunk: int
    trajectories: tuple = ()
    return_trajectories: bool = True  # False: computed (same program) but not sent back

    def batch(self, threads=None):
        """The `Batch` of this job; `threads` as `Batch`'s (a Dask worker uses 1: the worker
        process is the unit of parallelism, `--nthreads 1`)."""
        return Batch(
            self.model,
            self.params,
            self.settings,
            self.keys,
            block=self.block,
            chunk=self.chunk,
            trajectories=self.trajectories,
            threads=threads,
        )


@functools.lru_cache(maxsize=4)
def _worker_batch(blob):
    """`(Batch, return_trajectories)` of a pickled `Job`, built once per worker process.

    A worker process runs jaxacc tasks only, so it makes the settings the `jaxacc` command makes
    (`setup.configure_process`: float64, the compilation cache, the XLA flags of single-kernel
    loops and the faster-compiling emitter when JAX has not started yet; `EQX_ON_ERROR` comes
    with the environment a LocalCluster's workers inherit, or the one a cluster's job script
    sets)."""
    from ..setup import configure_process

    configure_process()
    job = pickle.loads(blob)
    return job.batch(threads=1), job.return_trajectories


def run_chunk(blob, part):
    """The task: simulate the rows `part` of one chunk (`Batch.run_chunk`) of the pickled job."""
    batch, trajectories = _worker_batch(blob)
    res = batch.run_chunk(part)
    if not trajectories:
        res.pop("traj", None)
    return res


def uses_dask(workers=None, scheduler=None, client=None):
    """Whether these options run the chunks on Dask (`chunk_results`), not in this process."""
    return workers is not None or scheduler is not None or client is not None


def chunk_results(
    job,
    rows,
    start=0,
    *,
    workers=None,
    scheduler=None,
    client=None,
    progress=False,
    desc="simulations",
    unit="sim",
    no_worker_timeout=None,
    announce=None,
):
    """Yield `(lo, hi, result)` for the chunks of `rows` from `start` on, in row order (see the
    module docstring); the progress bar starts at `start` of `len(rows)`. `announce(message)`,
    if given, is called once before the first chunk, whose compile may take minutes."""
    from tqdm import tqdm

    if workers is not None and scheduler is not None:
        raise ConfigError("give --workers or --scheduler, not both")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if no_worker_timeout is None:
        no_worker_timeout = NO_WORKER_TIMEOUT
    eng = job.batch()
    job = dataclasses.replace(job, chunk=eng.chunk)  # rounded up to whole blocks
    n = len(rows)
    if announce is not None and start < n:
        announce(compiling(f"the batched solve ({desc})"))
    with tqdm(
        total=n, initial=start, unit=unit, desc=desc, disable=not progress, smoothing=0.1
    ) as bar:
        if not uses_dask(workers, scheduler, client):
            for lo, hi, res in eng.chunks(rows, start=start):
                bar.update(hi - lo)
                yield lo, hi, res
            return
        parts = [(lo, min(lo + eng.chunk, n)) for lo in range(start, n, eng.chunk)]
        with _client(workers, scheduler, client) as c:
            yield from _on_dask(c, job, np.asarray(rows, float), parts, bar, no_worker_timeout)


def check_options(workers, scheduler, timeout=None):
    """Refuse bad cluster options before a run writes anything: `--workers` and `--scheduler`
    together, `--workers < 1`, an address that does not parse (ConfigError, exit 2), and a
    `tcp://` address where nothing listens or something that is not a Dask scheduler does
    (`ClusterError`, exit 1): `distributed.Client` would wait forever on, e.g., an HTTP server."""
    if workers is not None and scheduler is not None:
        raise ConfigError("give --workers or --scheduler, not both")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if scheduler is not None:
        _probe(scheduler, HANDSHAKE_TIMEOUT if timeout is None else timeout)


def _probe(address, timeout):
    """Parse `address`; for tcp://, connect and read the first Dask frame header (a Dask server
    writes its handshake as soon as it accepts: 8 bytes of message length, 8 of frame count)."""
    from distributed.comm import parse_address, parse_host_port
    from distributed.comm.registry import backends

    bad = f"--scheduler {address!r}: not a Dask scheduler address (e.g. tcp://host:8786)"
    try:
        scheme, loc = parse_address(address)
        if scheme not in backends:
            raise ValueError(f"unknown protocol {scheme!r}")
        if scheme != "tcp":
            return  # tls://, inproc://, ucx://: left to distributed
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{bad}: {e}") from None
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host, port), timeout=timeout) as s:
            head = b""
            while len(head) < 16 and time.monotonic() < deadline:
                s.settimeout(max(deadline - time.monotonic(), 0.01))
                try:
                    got = s.recv(16 - len(head))
                except TimeoutError:
                    break
                if not got:
                    break
                head += got
    except OSError as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {e}") from None
    if len(head) == 16:
        length, frames = struct.unpack("<QQ", head)
        if 16 <= length <= 1 << 20 and 1 <= frames <= 64:
            return
    said = f"it sent {head[:16]!r}" if head else f"it sent nothing within {timeout:g} s"
    raise ClusterError(
        f"not a Dask scheduler at {address}: the port answers TCP but {said} "
        "(no Dask handshake; is it the dashboard or another service?)"
    )


class _client:
    """Context manager: the given client, or one on a new LocalCluster / at `scheduler`."""

    def __init__(self, workers, scheduler, client):
        self.workers, self.scheduler, self.client = workers, scheduler, client
        self.own = []

    def __enter__(self):
        import distributed

        if self.client is not None:
            return self.client
        try:
            if self.workers is not None:
                cluster = distributed.LocalCluster(
                    n_workers=self.workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
                self.own.append(cluster)
                c = distributed.Client(cluster)
            else:
                _probe(self.scheduler, HANDSHAKE_TIMEOUT)  # Client would hang on a non-Dask port
                c = distributed.Client(self.scheduler, timeout=30)
        except (OSError, TimeoutError) as e:
            self.__exit__()
            where = self.scheduler or "a local cluster"
            raise ClusterError(f"cannot start or reach {where}: {_one_line(e)}") from None
        self.own.insert(0, c)
        return c

    def __exit__(self, *exc):
        for thing in self.own:
            try:
                thing.close()
            except Exception:  # noqa: BLE001 - closing a broken cluster must not mask the cause
                pass
        self.own = []
        return False


def _one_line(e):
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _on_dask(client, job, rows, parts, bar, no_worker_timeout):
    import distributed
    from distributed.scheduler import KilledWorker

    blob = pickle.dumps(job)
    pending = {}  # future -> index into parts
    ready = {}  # index -> result, back but not yet yielded
    nxt = 0  # next index to yield
    submitted = 0
    last_worker_seen = time.monotonic()

    def threads():
        try:
            return sum(client.nthreads().values())
        except Exception as e:  # noqa: BLE001 - any failure to ask means the scheduler is gone
            raise ClusterError(f"lost the Dask scheduler: {_one_line(e)}") from None

    try:
        while nxt < len(parts):
            n_threads = threads()
            now = time.monotonic()
            if n_threads:
                last_worker_seen = now
            elif now - last_worker_seen > no_worker_timeout:
                raise ClusterError(
                    f"no Dask worker for {no_worker_timeout:g} s (the chunks finished before "
                    "are checkpointed: rerun with --resume)"
                )
            window = 2 * max(n_threads, 1) + 1
            while submitted < len(parts) and submitted < nxt + window:
                lo, hi = parts[submitted]
                # a key of its own per run: results of another run are never taken for these
                f = client.submit(run_chunk, blob, rows[lo:hi], pure=False)
                pending[f] = submitted
                submitted += 1
            try:
                done, _ = distributed.wait(
                    list(pending), timeout=2.0, return_when="FIRST_COMPLETED"
                )
            except TimeoutError:
                done = ()  # nothing finished: look at the cluster again
            except distributed.client.FuturesCancelledError as e:
                raise ClusterError(f"lost the Dask scheduler: {_one_line(e)}") from None
            for f in done:
                i = pending.pop(f)
                lo, hi = parts[i]
                try:
                    res = f.result()
                except KilledWorker:
                    raise ClusterError(
                        f"chunk of rows {lo}:{hi} was running on every worker that died "
                        f"({distributed.config.get('distributed.scheduler.allowed-failures')} "
                        "allowed); resume with --resume"
                    ) from None
                except (distributed.client.FutureCancelledError, OSError) as e:
                    raise ClusterError(f"lost the Dask scheduler: {_one_line(e)}") from None
                ready[i] = res
                bar.update(hi - lo)
            while nxt in ready:
                lo, hi = parts[nxt]
                res = ready.pop(nxt)
                nxt += 1
                yield lo, hi, res
    finally:
        for f in pending:
            f.cancel()
